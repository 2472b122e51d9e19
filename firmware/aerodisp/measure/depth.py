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
    return fit_plane_rays(a, z_mm, min_count)


def fit_plane_rays(a: np.ndarray, z_mm: np.ndarray, min_count: int = 30) -> Plane | None:
    """`fit_plane_inverse_depth` with the rays given as the rows (xn, yn, 1) of `a` (a caller with a
    fixed set of rays keeps that array instead of building it every frame)."""
    if z_mm.size < min_count:
        return None
    inv = 1.0 / z_mm
    ak, inv_k, z_k = a, inv, z_mm
    keep = None
    p = np.zeros(3)
    for _ in range(2):
        p = _solve3(ak.T @ ak, inv_k @ ak)  # normal equations: 3x3, well conditioned here
        res = z_mm - 1.0 / (a @ p)
        res_k = res if keep is None else res.take(keep)
        dev = np.abs(res - float(res_k.sum()) / res_k.size)
        dev_k = dev if keep is None else dev.take(keep)
        k = dev_k.size // 2
        sig = 1.4826 * float(np.partition(dev_k, k)[k])
        if sig <= 0:
            break
        keep = np.flatnonzero(dev <= MAD_K * sig)
        ak, inv_k, z_k = a.take(keep, 0), inv.take(keep), z_mm.take(keep)
        if z_k.size < min_count:
            return None
    norm = math.sqrt(float(p @ p))
    n = p / norm
    rms = math.sqrt(float(np.square(z_k - 1.0 / (ak @ p)).sum()) / z_k.size)
    return Plane(n, 1.0 / norm, rms, int(z_k.size))


_OFFSETS: dict[tuple[int, int, int], np.ndarray] = {}
_SIDE_MASKS: dict[tuple[int, int, bytes], np.ndarray] = {}


def _offsets(k: int, stride: int, w: int) -> np.ndarray:
    """Flat offsets of a k x k patch sampled at `stride` from its corner, in an image `w` wide."""
    key = (k, stride, w)
    off = _OFFSETS.get(key)
    if off is None:
        steps = np.arange(k) * stride
        off = _OFFSETS[key] = (steps[:, None] * w + steps[None, :]).ravel()
    return off


def _side_mask(k: int, stride: int, sides: np.ndarray) -> np.ndarray:
    """Which of the k x k samples lie within each patch's own side (smaller patches padded)."""
    key = (k, stride, sides.tobytes())
    m = _SIDE_MASKS.get(key)
    if m is None:
        in_side = np.arange(k) < sides[:, None]
        m = _SIDE_MASKS[key] = (in_side[:, :, None] & in_side[:, None, :]).reshape(sides.size, k * k)
    return m


def patch_depths(depth_mm: np.ndarray, centres: list[tuple[float, float]], half_px: int | list[int],
                 min_valid_frac: float, stride: int = 3) -> list[PatchDepth]:
    """`patch_depth` for several patches at once (one half size for all, or one each), every
    `stride`-th pixel (stereo depth is correlated over several pixels, so the skipped ones carry
    little extra information).

    Robust mean per patch: the mean of the values within MAD_K robust sigmas (1.4826 MAD) of the
    median, which holds with a third of the patch on another surface. Patches of every size share
    one array (a smaller one padded with invalid entries): numpy's per-call cost, not the few
    hundred values per patch, is what this costs, so each row is sorted once and every statistic
    read from the sorted values (the band's sum is over the same values in another order, exact
    in float64 for a few thousand float32 depths)."""
    h, w = depth_mm.shape
    n = len(centres)
    halves = np.full(n, half_px) if isinstance(half_px, int) else np.asarray(half_px)
    sides = (2 * halves) // stride + 1
    k = int(sides.max(initial=1))
    # One gather for every patch: sample j of a patch is at its corner + stride j, anchored at the
    # corner even where the image edge cuts it; samples off the image or past a smaller patch's side
    # are invalid (+inf: they sort last, and no deviation from them passes the band).
    uv = np.rint(np.asarray(centres, np.float64).reshape(n, 2)).astype(np.intp) - halves[:, None]
    ext = stride * (k - 1)
    u_lo, v_lo = uv.min(0, initial=0).tolist()
    u_hi, v_hi = uv.max(0, initial=0).tolist()
    if u_lo >= 0 and v_lo >= 0 and u_hi + ext < w and v_hi + ext < h:
        # The usual case, every patch inside the image: nothing to clip.
        vals = depth_mm.ravel().take((uv[:, 1] * w + uv[:, 0])[:, None] + _offsets(k, stride, w))
        ok = vals > 0
        if sides.min() < k:
            ok &= _side_mask(k, stride, sides)
    else:
        steps = np.arange(k) * stride
        cols, rows = uv[:, :1] + steps, uv[:, 1:] + steps
        ok_c = (cols >= 0) & (cols < w) & (steps < sides[:, None] * stride)
        ok_r = (rows >= 0) & (rows < h) & (steps < sides[:, None] * stride)
        flat = (np.minimum(np.maximum(rows, 0), h - 1)[:, :, None] * w
                + np.minimum(np.maximum(cols, 0), w - 1)[:, None, :])
        vals = depth_mm.ravel().take(flat).reshape(n, k * k)
        ok = (ok_r[:, :, None] & ok_c[:, None, :]).reshape(n, k * k) & (vals > 0)
    np.copyto(vals, np.inf, where=~ok)
    count = np.count_nonzero(ok, axis=1)
    frac = count / np.square(sides.astype(np.float64))
    # Median of the first `count` sorted values (the invalid ones are +inf, last): count <= the row
    # length, so count // 2 is inside it.
    r = np.arange(n)
    lo, hi = np.maximum((count - 1) // 2, 0), count // 2
    srt = np.sort(vals, axis=1)
    centre = np.where(count > 0, 0.5 * (srt[r, lo].astype(np.float64) + srt[r, hi]), np.nan)
    dev = np.abs(srt - centre[:, None])  # +inf where invalid, NaN for an empty patch
    sdev = np.sort(dev, axis=1)
    sig = 1.4826 * (0.5 * (sdev[r, lo] + sdev[r, hi]))
    keep = dev <= MAD_K * np.maximum(sig, 1e-3)[:, None]
    n_k = np.count_nonzero(keep, axis=1)
    mean = np.where(keep, srt, 0.0).sum(1, dtype=np.float64) / np.maximum(n_k, 1)
    centre = np.where(n_k > 0, mean, centre)
    out = []
    for f, n_v, z in zip(frac.tolist(), count.tolist(), centre.tolist(), strict=True):
        ok = f >= min_valid_frac and n_v >= 3 and math.isfinite(z)
        out.append(PatchDepth(z if ok else None, f))
    return out
