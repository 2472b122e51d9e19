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

import math
from dataclasses import dataclass

import cv2
import numpy as np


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

    def mask(self, bgr: np.ndarray) -> np.ndarray:
        hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
        (lo1, hi1), (lo2, hi2) = self.bounds
        return cv2.bitwise_or(cv2.inRange(hsv, lo1, hi1), cv2.inRange(hsv, lo2, hi2))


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


def redness(bgr: np.ndarray) -> np.ndarray:
    """R - max(G, B) as float32 (negative on white and grey)."""
    b = bgr[..., 0]
    g = bgr[..., 1]
    r = bgr[..., 2]
    return r.astype(np.float32) - np.maximum(g, b)


_KERNELS: dict[int, np.ndarray] = {}


def _disc_kernel(r: int) -> np.ndarray:
    k = _KERNELS.get(r)
    if k is None:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        _KERNELS[r] = k
    return k


def measure_disc(bgr: np.ndarray, u_px: float, v_px: float, half_px: int, cp: ColourPass,
                 min_area_px: float = 4.0, grow_px: int = 2) -> DiscFix | None:
    """Sub-pixel centre of the red disc nearest to (u_px, v_px) inside a (2*half_px+1)^2 window.

    Returns None when no colour-passed component of at least `min_area_px` pixels is there.
    """
    h, w = bgr.shape[:2]
    x0 = max(int(u_px) - half_px, 0)
    y0 = max(int(v_px) - half_px, 0)
    x1 = min(int(u_px) + half_px + 1, w)
    y1 = min(int(v_px) + half_px + 1, h)
    if x1 - x0 < 3 or y1 - y0 < 3:
        return None
    win = bgr[y0:y1, x0:x1]
    mask = cp.mask(win)
    n, labels, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if n < 2:
        return None
    areas = stats[1:, cv2.CC_STAT_AREA]
    ok = areas >= min_area_px
    if not ok.any():
        return None
    # The component nearest the prediction, not the biggest: a neighbour may share the window.
    d2 = (cents[1:, 0] + x0 - u_px) ** 2 + (cents[1:, 1] + y0 - v_px) ** 2
    d2 = np.where(ok, d2, np.inf)
    k = int(np.argmin(d2)) + 1
    comp = (labels == k).astype(np.uint8)
    grown = cv2.dilate(comp, _disc_kernel(grow_px))
    red = redness(win)
    n_out = red.size - int(cv2.countNonZero(grown))
    # Background redness: the mean outside the grown disc (means, not medians: this is the hot path).
    bg = (float(red.sum()) - float((red * grown).sum())) / n_out if n_out >= 8 else 0.0
    wgt = (red - bg) * grown
    m = cv2.moments(wgt, binaryImage=False)
    m00 = m["m00"]
    if m00 <= 0:
        return None
    cu = m["m10"] / m00
    cv_ = m["m01"] / m00
    contrast = float(cv2.mean(red, mask=comp)[0]) - bg
    if contrast <= 1.0:
        return None
    area = m00 / contrast
    mu20, mu02, mu11 = m["mu20"] / m00, m["mu02"] / m00, m["mu11"] / m00
    tr, det = mu20 + mu02, mu20 * mu02 - mu11 * mu11
    disc = math.sqrt(max(tr * tr / 4 - det, 0.0))
    l1, l2 = tr / 2 + disc, max(tr / 2 - disc, 0.0)
    shape = math.sqrt(l2 / l1) if l1 > 0 else 0.0
    sx, sy, sw, sh = stats[k, 0], stats[k, 1], stats[k, 2], stats[k, 3]
    touches = (sx + x0 <= 0 or sy + y0 <= 0 or sx + x0 + sw >= w or sy + y0 + sh >= h
               or sx == 0 or sy == 0 or sx + sw >= x1 - x0 or sy + sh >= y1 - y0)
    return DiscFix(cu + x0, cv_ + y0, area, math.sqrt(max(area, 0.0) / math.pi), shape, contrast, bool(touches))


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
