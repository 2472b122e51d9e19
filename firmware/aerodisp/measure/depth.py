"""Depth facet: robust patch depth for a target, and a plane through the board's depth.

Depth is along the optical axis on the RGB grid, 0 = none. A patch with too little valid depth
gives no z (None) rather than a number made of a few stray pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from aerodisp.measure import kernels

MAD_K = 3.0  # inlier band in robust sigmas (1.4826 * MAD)
SAMPLES_PER_SIDE = 12  # a patch is sampled on a grid of 12-23 points a side (all its pixels when smaller)


@dataclass(slots=True)
class PatchDepth:
    z_mm: float | None
    valid_frac: float


def patch_depth(depth_mm: np.ndarray, u_px: float, v_px: float, half_px: int, min_valid_frac: float,
                max_side: int = 10**6) -> PatchDepth:
    """Robust mean depth of the (2 half_px + 1)^2 patch centred on (u, v); None when too little is valid."""
    return patch_depths(depth_mm, [(u_px, v_px)], half_px, min_valid_frac, max_side)[0]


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
    a = np.empty((z_mm.size, 3))
    a[:, 0], a[:, 1], a[:, 2] = xn, yn, 1.0
    return fit_plane_rays(a, z_mm, min_count)


def fit_plane_rays(a: np.ndarray, z_mm: np.ndarray, min_count: int = 30) -> Plane | None:
    """`fit_plane_inverse_depth` with the rays given as the rows (xn, yn, 1) of `a` (a caller with a
    fixed set of rays keeps that array instead of building it every frame); z <= 0 is no depth.
    Two passes (kernels.fit_plane): least squares, then again on the points within MAD_K robust
    sigmas (in z)."""
    ok, p, rms, count = kernels.fit_plane(np.ascontiguousarray(a, np.float64), np.ascontiguousarray(z_mm, np.float64),
                                          int(min_count), MAD_K)
    if not ok:
        return None
    norm = math.sqrt(float(p @ p))
    return Plane(p / norm, 1.0 / norm, float(rms), int(count))


def patch_depths(depth_mm: np.ndarray, centres: list[tuple[float, float]], half_px: int | list[int],
                 min_valid_frac: float, max_side: int = SAMPLES_PER_SIDE) -> list[PatchDepth]:
    """`patch_depth` for several patches at once (one half size for all, or one each), sampled on a
    grid of `max_side` to 2 `max_side` points a side: stereo depth is correlated over several pixels
    (the matching window), so in a large patch the pixels between carry little extra information
    (on the Table 3.4 scenario, strides 3, 4 and 5 give z RMSE 0.655, 0.643, 0.636 mm), and the
    cost stays bounded whatever the patch's size.

    Robust mean per patch (kernels.patch_depths): the mean of the values within MAD_K robust
    sigmas (1.4826 MAD) of the median, which holds with a third of the patch on another surface.
    Samples off the image or with no depth (0) are invalid; the valid fraction is over the patch's
    whole sample grid."""
    n = len(centres)
    z, frac, count = np.empty(n), np.empty(n), np.empty(n, np.int64)
    kernels.patch_depths(depth_mm, *kernels.windows(centres, half_px), int(max_side), MAD_K, z, frac, count)
    out = []
    for f, n_v, zi in zip(frac.tolist(), count.tolist(), z.tolist(), strict=True):
        ok = f >= min_valid_frac and n_v >= 3 and math.isfinite(zi)
        out.append(PatchDepth(zi if ok else None, f))
    return out
