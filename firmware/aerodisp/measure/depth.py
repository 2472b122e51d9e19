"""Depth facet: robust patch depth for a target, and a plane through the board's depth.

Depth is along the optical axis on the RGB grid, 0 = none. A patch with too little valid depth
gives no z (None) rather than a number made of a few stray pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MAD_K = 3.0  # inlier band in robust sigmas (1.4826 * MAD)


@dataclass(slots=True)
class PatchDepth:
    z_mm: float | None
    valid_frac: float


def patch_depth(depth_mm: np.ndarray, u_px: float, v_px: float, half_px: int, min_valid_frac: float,
                stride: int = 1) -> PatchDepth:
    """Robust mean depth of the (2 half_px + 1)^2 patch centred on (u, v); None when too little is valid."""
    return patch_depths(depth_mm, [(u_px, v_px)], half_px, min_valid_frac, stride)[0]


@dataclass(slots=True)
class Plane:
    """n . P = d in the camera frame, |n| = 1, n pointing away from the camera (n_z > 0)."""

    n: np.ndarray
    d_mm: float
    rms_mm: float
    count: int


def _solve3(m: np.ndarray, r: np.ndarray) -> np.ndarray:
    """m x = r for a 3x3 symmetric positive definite m, by Cramer's rule on Python floats
    (np.linalg.solve's dispatch costs more than the arithmetic)."""
    (a, b, c), (_, e, f), (_, _, i) = m.tolist()
    r0, r1, r2 = r.tolist()
    c00, c01, c02 = e * i - f * f, c * f - b * i, b * f - c * e
    det = a * c00 + b * c01 + c * c02
    if not det:
        raise np.linalg.LinAlgError("singular plane normal equations")
    c11, c12, c22 = a * i - c * c, b * c - a * f, a * e - b * b
    return np.array([c00 * r0 + c01 * r1 + c02 * r2, c01 * r0 + c11 * r1 + c12 * r2,
                     c02 * r0 + c12 * r1 + c22 * r2]) / det


def fit_plane_inverse_depth(xn: np.ndarray, yn: np.ndarray, z_mm: np.ndarray, min_count: int = 30) -> Plane | None:
    """Plane through points on rays (xn, yn, 1) at depth z: n.(xn, yn, 1) z = d is linear in 1/z.

    Two passes: least squares, then again on the points within MAD_K robust sigmas (in z).
    """
    if z_mm.size < min_count:
        return None
    a = np.empty((z_mm.size, 3))
    a[:, 0], a[:, 1], a[:, 2] = xn, yn, 1.0
    inv = 1.0 / z_mm
    ak, inv_k, z_k = a, inv, z_mm
    keep = None
    p = np.zeros(3)
    for _ in range(2):
        p = _solve3(ak.T @ ak, inv_k @ ak)  # normal equations: 3x3, well conditioned here
        res = z_mm - 1.0 / (a @ p)
        res_k = res if keep is None else res[keep]
        dev = np.abs(res - float(res_k.sum()) / res_k.size)
        dev_k = dev if keep is None else dev[keep]
        k = dev_k.size // 2
        sig = 1.4826 * float(np.partition(dev_k, k)[k])
        if sig <= 0:
            break
        keep = dev <= MAD_K * sig
        idx = np.flatnonzero(keep)
        ak, inv_k, z_k = a.take(idx, 0), inv.take(idx), z_mm.take(idx)
        if z_k.size < min_count:
            return None
    norm = math.sqrt(float(p @ p))
    n = p / norm
    rms = math.sqrt(float(np.square(z_k - 1.0 / (ak @ p)).sum()) / z_k.size)
    return Plane(n, 1.0 / norm, rms, int(z_k.size))


def _row_median(a: np.ndarray, count: np.ndarray) -> np.ndarray:
    """Median of the first `count` values of each row once sorted (invalid entries are +inf)."""
    if count.size and (count == count[0]).all() and count[0] > 0:
        # As many valid values in every patch: a partial sort is enough.
        lo_k, hi_k = (int(count[0]) - 1) // 2, int(count[0]) // 2
        part = np.partition(a, [lo_k, hi_k], axis=1)
        return 0.5 * (part[:, lo_k].astype(np.float64) + part[:, hi_k])
    srt = np.sort(a, axis=1)
    lo = np.maximum((count - 1) // 2, 0)  # count <= the row length, so count // 2 is inside it
    hi = count // 2
    r = np.arange(a.shape[0])
    med = 0.5 * (srt[r, lo].astype(np.float64) + srt[r, hi])
    return np.where(count > 0, med, np.nan)


def patch_depths(depth_mm: np.ndarray, centres: list[tuple[float, float]], half_px: int | list[int],
                 min_valid_frac: float, stride: int = 3) -> list[PatchDepth]:
    """`patch_depth` for several patches at once (one half size for all, or one each), every
    `stride`-th pixel (stereo depth is correlated over several pixels, so the skipped ones carry
    little extra information).

    Robust mean per patch: the mean of the values within MAD_K robust sigmas (1.4826 MAD) of the
    median, which holds with a third of the patch on another surface. Patches of every size share
    one array (a smaller one padded with invalid entries): numpy's per-call cost, not the few
    hundred values per patch, is what this costs."""
    h, w = depth_mm.shape
    n = len(centres)
    halves = np.full(n, half_px) if isinstance(half_px, int) else np.asarray(half_px)
    sides = (2 * halves) // stride + 1
    k = int(sides.max(initial=1))
    # One gather for every patch: sample j of a patch is at its corner + stride j, anchored at the
    # corner even where the image edge cuts it; samples off the image or past a smaller patch's side
    # are invalid (+inf: they sort last, and no deviation from them passes the band).
    uv = np.rint(np.asarray(centres, np.float64).reshape(n, 2)).astype(np.intp) - halves[:, None]
    steps = np.arange(k) * stride
    cols, rows = uv[:, :1] + steps, uv[:, 1:] + steps
    ext = stride * (k - 1)
    if uv.min(initial=0) >= 0 and uv[:, 0].max(initial=0) + ext < w and uv[:, 1].max(initial=0) + ext < h:
        # The usual case, every patch inside the image: nothing to clip.
        vals = depth_mm.ravel().take(rows[:, :, None] * w + cols[:, None, :]).reshape(n, k * k)
        ok = vals > 0
        if (sides < k).any():
            in_side = steps < sides[:, None] * stride
            ok &= (in_side[:, :, None] & in_side[:, None, :]).reshape(n, k * k)
    else:
        ok_c = (cols >= 0) & (cols < w) & (steps < sides[:, None] * stride)
        ok_r = (rows >= 0) & (rows < h) & (steps < sides[:, None] * stride)
        flat = (np.minimum(np.maximum(rows, 0), h - 1)[:, :, None] * w
                + np.minimum(np.maximum(cols, 0), w - 1)[:, None, :])
        vals = depth_mm.ravel().take(flat).reshape(n, k * k)
        ok = (ok_r[:, :, None] & ok_c[:, None, :]).reshape(n, k * k) & (vals > 0)
    vals = np.where(ok, vals, np.float32(np.inf))
    count = np.count_nonzero(vals < np.inf, axis=1)
    frac = count / np.square(sides.astype(np.float64))
    centre = _row_median(vals, count)
    dev = np.abs(vals - centre[:, None])
    sig = 1.4826 * _row_median(dev, count)
    keep = dev <= MAD_K * np.maximum(sig, 1e-3)[:, None]
    n_k = np.count_nonzero(keep, axis=1)
    centre = np.where(n_k > 0, np.where(keep, vals, 0.0).sum(1, dtype=np.float64) / np.maximum(n_k, 1), centre)
    out = []
    for f, n_v, z in zip(frac.tolist(), count.tolist(), centre.tolist(), strict=True):
        ok = f >= min_valid_frac and n_v >= 3 and math.isfinite(z)
        out.append(PatchDepth(z if ok else None, f))
    return out
