"""Depth facet: robust patch depth for a target, and a plane through the board's depth.

Depth is along the optical axis on the RGB grid, 0 = none. A patch with too little valid depth
gives no z (None) rather than a number made of a few stray pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MAD_K = 3.0  # inlier band in robust sigmas (1.4826 * MAD)


@dataclass(slots=True)
class PatchDepth:
    z_mm: float | None
    valid_frac: float


def robust_mean(vals: np.ndarray, passes: int = 2) -> float:
    """Mean after clipping at MAD_K sigmas around the median, twice (sigma from the clipped set).

    The median is taken by a partial sort of a subsample: patches hold up to thousands of pixels
    and this runs per target per frame."""
    sub = vals[:: max(1, vals.size // 256)]
    centre = float(np.partition(sub, sub.size // 2)[sub.size // 2])
    keep = vals
    for _ in range(passes):
        sig = float(keep.std())
        if sig <= 0.0:
            break
        keep = vals[np.abs(vals - centre) <= MAD_K * sig]
        if keep.size == 0:
            return centre
        centre = float(keep.mean())
    return centre


def patch_depth(depth_mm: np.ndarray, u_px: float, v_px: float, half_px: int, min_valid_frac: float) -> PatchDepth:
    h, w = depth_mm.shape
    iu, iv = int(round(u_px)), int(round(v_px))
    x0, x1 = max(iu - half_px, 0), min(iu + half_px + 1, w)
    y0, y1 = max(iv - half_px, 0), min(iv + half_px + 1, h)
    full = (2 * half_px + 1) ** 2
    if x1 <= x0 or y1 <= y0:
        return PatchDepth(None, 0.0)
    win = depth_mm[y0:y1, x0:x1]
    vals = win[win > 0]
    frac = vals.size / full
    if frac < min_valid_frac or vals.size < 3:
        return PatchDepth(None, frac)
    return PatchDepth(robust_mean(vals), frac)


@dataclass(slots=True)
class Plane:
    """n . P = d in the camera frame, |n| = 1, n pointing away from the camera (n_z > 0)."""

    n: np.ndarray
    d_mm: float
    rms_mm: float
    count: int


def fit_plane_inverse_depth(xn: np.ndarray, yn: np.ndarray, z_mm: np.ndarray, min_count: int = 30) -> Plane | None:
    """Plane through points on rays (xn, yn, 1) at depth z: n.(xn, yn, 1) z = d is linear in 1/z.

    Two passes: least squares, then again on the points within MAD_K robust sigmas (in z).
    """
    if z_mm.size < min_count:
        return None
    a = np.column_stack([xn, yn, np.ones_like(xn)])
    inv = 1.0 / z_mm
    keep = np.ones(z_mm.size, bool)
    p = None
    for _ in range(2):
        p, *_ = np.linalg.lstsq(a[keep], inv[keep], rcond=None)
        zfit = 1.0 / (a @ p)
        res = z_mm - zfit
        sig = 1.4826 * float(np.median(np.abs(res[keep] - np.median(res[keep]))))
        if sig <= 0:
            break
        keep = np.abs(res) <= MAD_K * sig
        if keep.sum() < min_count:
            return None
    assert p is not None
    norm = float(np.linalg.norm(p))
    n = p / norm
    rms = float(np.sqrt(np.mean((z_mm[keep] - 1.0 / (a[keep] @ p)) ** 2)))
    return Plane(n, 1.0 / norm, rms, int(keep.sum()))
