"""Red disc detection: an HSV colour-pass filter, then a sub-pixel centre.

The colour pass (red wraps at hue 0) only says which pixels belong to a disc. The centre is the
centroid of the disc's redness R - max(G, B), background-subtracted, over the colour-passed
component grown by a few pixels: redness is linear in the disc's coverage of a pixel, so the
anti-aliased rim and blur tails count with their true weight, and a brightness change scales all
weights alike and leaves the centroid where it was. Everything runs on a small window view of the
frame; the full-frame search (`find_blobs`) is only for acquisition.

The centroid is that of the imaged ellipse, in distorted pixels. For a disc nearly parallel to
the image plane the projected centre of the circle and the ellipse's centroid differ by about
r^2 * tilt / Z on the object (0.002 mm for a 25 mm disc tilted 0.5 deg at 0.75 m); see
tests/unit/test_measure_detect.py, which measures it.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from aerodisp.measure import kernels


@dataclass(frozen=True)
class ColourPass:
    """HSV thresholds of the red colour pass (OpenCV hue is 0..180 for 0..360 deg)."""

    hue_red_max_deg: float = 12.0
    sat_min: int = 90
    val_min: int = 50

    @property
    def bounds(self) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
        h = int(round(self.hue_red_max_deg / 2.0))
        lo1 = np.array([0, self.sat_min, self.val_min], np.uint8)
        hi1 = np.array([h, 255, 255], np.uint8)
        lo2 = np.array([180 - h, self.sat_min, self.val_min], np.uint8)
        hi2 = np.array([180, 255, 255], np.uint8)
        return (lo1, hi1), (lo2, hi2)

    def mask_hsv(self, bgr: np.ndarray) -> np.ndarray:
        """The colour pass through OpenCV's HSV conversion (reference; slow on this hot path)."""
        hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
        (lo1, hi1), (lo2, hi2) = self.bounds
        return cv2.bitwise_or(cv2.inRange(hsv, lo1, hi1), cv2.inRange(hsv, lo2, hi2))

    def mask(self, bgr: np.ndarray) -> np.ndarray:
        """The same test from the HSV definitions on integer channels (kernels.passes), 0/255."""
        out = np.empty(bgr.shape[:2], np.uint8)
        kernels.colour_mask(np.ascontiguousarray(bgr), *self.params, out)
        return out

    @property
    def params(self) -> tuple[int, int, float]:
        """(val_min, sat_min, hue_red_max_deg) as the compiled kernels take them."""
        return int(self.val_min), int(self.sat_min), float(self.hue_red_max_deg)


@dataclass(slots=True)
class DiscFix:
    """One disc measured in one frame: distorted pixel centre and quality figures."""

    u_px: float
    v_px: float
    area_px: float  # redness-weighted area (pixels of full coverage)
    radius_px: float  # equivalent radius from the area
    shape: float  # minor/major axis ratio from the second moments (1 = circle)
    contrast: float  # median redness inside the colour pass, 0..255
    touches_edge: bool


@dataclass(slots=True)
class Blob:
    u_px: float
    v_px: float
    area_px: float


def measure_disc(bgr: np.ndarray, u_px: float, v_px: float, half_px: int, cp: ColourPass,
                 min_area_px: float = 4.0, grow_px: int = 2) -> DiscFix | None:
    """Sub-pixel centre of the red disc nearest to (u_px, v_px) inside a (2*half_px+1)^2 window.

    Returns None when no colour-passed component of at least `min_area_px` pixels is there.
    """
    return measure_discs(bgr, [(u_px, v_px)], half_px, cp, min_area_px, grow_px)[0]


def measure_discs(bgr: np.ndarray, centres: list[tuple[float, float]], half_px: int | list[int], cp: ColourPass,
                  min_area_px: float = 4.0, grow_px: int = 2) -> list[DiscFix | None]:
    """`measure_disc` for several windows (one half size for all, or one each), in one compiled pass
    (kernels.window_discs: the colour pass, the nearest component, its support grown by `grow_px`
    and the redness moments over it, background-subtracted). A 1-pixel cleared ring keeps a disc
    cut by the window apart from the window's edge; a disc reaching it counts as touching the edge.
    """
    n = len(centres)
    if n == 0:
        return []
    out = np.empty((n, kernels.FIX_COLS))
    kernels.window_discs(np.ascontiguousarray(bgr), *kernels.windows(centres, half_px), *cp.params,
                         float(min_area_px), _grow_half_widths(grow_px), out)
    fixes: list[DiscFix | None] = []
    for ok, u, v, area, shape, contrast, touches in out.tolist():
        fixes.append(DiscFix(u, v, area, math.sqrt(max(area, 0.0) / math.pi), shape, contrast, touches > 0)
                     if ok else None)
    return fixes


@functools.cache
def _grow_half_widths(grow_px: int) -> np.ndarray:
    """Half-width of each row of OpenCV's elliptic structuring element of radius grow_px."""
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * grow_px + 1, 2 * grow_px + 1))
    return ((k.sum(1, dtype=np.int32) - 1) // 2).astype(np.int32)


def find_blobs(bgr: np.ndarray, cp: ColourPass, min_area_px: float = 6.0) -> list[Blob]:
    """Full-frame search (acquisition only): every colour-passed component, centre and area."""
    mask = cp.mask(bgr)
    n, _, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
    out = []
    for i in range(1, n):
        a = float(stats[i, cv2.CC_STAT_AREA])
        if a >= min_area_px:
            out.append(Blob(float(cents[i, 0]), float(cents[i, 1]), a))
    return out
