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
import threading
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

    def mask_hsv(self, bgr: np.ndarray) -> np.ndarray:
        """The colour pass through OpenCV's HSV conversion (reference; slow on this hot path)."""
        hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
        (lo1, hi1), (lo2, hi2) = self.bounds
        return cv2.bitwise_or(cv2.inRange(hsv, lo1, hi1), cv2.inRange(hsv, lo2, hi2))

    def mask(self, bgr: np.ndarray) -> np.ndarray:
        return self.mask_channels(*cv2.split(bgr))[0]

    def mask_channels(self, b: np.ndarray, g: np.ndarray, r: np.ndarray,
                      work: Workspace | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The same HSV test evaluated from its definition on integer channels, and the redness.

        Hue within +-h of red means R is the maximum (V = R) and 60 |G - B| / (R - min) <= h;
        S >= s_min means 255 (R - min) >= s_min R; V >= v_min means R >= v_min. Red wraps at hue 0,
        which |G - B| covers on both sides. No conversion to HSV, no division: S and the hue test
        are two thresholds on R - min, so one comparison with their maximum does both.
        Returns (mask 0/255, redness R - max(G, B) >= 0), in `work`'s buffers when given (OpenCV
        allocating its outputs costs more than the arithmetic on windows this small).
        """
        wk = work or Workspace()
        shape = r.shape
        mx_gb = cv2.max(g, b, dst=wk.get("mx", shape))
        mn_gb = cv2.min(g, b, dst=wk.get("mn", shape))
        red = cv2.subtract(r, mx_gb, dst=wk.get("red", shape))
        chroma = cv2.subtract(r, mn_gb, dst=wk.get("chroma", shape))
        thr = cv2.multiply(r, 1.0, scale=self.sat_min / 255.0, dst=wk.get("t1", shape))
        dgb = cv2.subtract(mx_gb, mn_gb, dst=wk.get("t2", shape))  # |G - B|
        thr_h = cv2.multiply(dgb, 1.0, scale=60.0 / max(self.hue_red_max_deg, 1e-3), dst=dgb)
        thr = cv2.max(thr, thr_h, dst=thr)
        ok = cv2.compare(chroma, thr, cv2.CMP_GE, dst=wk.get("ok", shape))
        if self.val_min > 0:
            ok = cv2.bitwise_and(ok, cv2.compare(r, float(self.val_min), cv2.CMP_GE, dst=thr), dst=ok)
        if not _r_max_implied(self.hue_red_max_deg, self.sat_min, self.val_min):
            ok = cv2.bitwise_and(ok, cv2.compare(r, mx_gb, cv2.CMP_GE, dst=thr), dst=ok)
        return ok, red


@functools.cache
def _r_max_implied(hue_red_max_deg: float, sat_min: int, val_min: int) -> bool:
    """Whether R >= max(G, B) follows from the other tests, so need not be evaluated: when the hue
    threshold is at least |G - B| (h <= 60 deg) and the S/V threshold at least 1 wherever V passes,
    R < max(G, B) leaves R - min below one of them. Thresholds rounded as cv2.multiply rounds."""
    levels = np.arange(256, dtype=np.uint8)
    thr_s = cv2.multiply(levels, 1.0, scale=sat_min / 255.0).ravel()[val_min:]
    thr_h = cv2.multiply(levels, 1.0, scale=60.0 / max(hue_red_max_deg, 1e-3)).ravel()
    return bool((thr_h >= levels).all() and thr_s.size and thr_s.min() >= 1)


class Workspace:
    """Named scratch arrays reused from frame to frame: one growing byte buffer per name, viewed at
    the shape needed. Not shared between threads (each measuring thread has its own)."""

    def __init__(self) -> None:
        self._raw: dict[str, np.ndarray] = {}

    def get(self, name: str, shape: tuple[int, ...], dtype: type = np.uint8) -> np.ndarray:
        size = math.prod(shape) * np.dtype(dtype).itemsize
        raw = self._raw.get(name)
        if raw is None or raw.size < size:
            raw = self._raw[name] = np.empty(max(size, 2 * (0 if raw is None else raw.size)), np.uint8)
        return raw[:size].view(dtype).reshape(shape)


_LOCAL = threading.local()


def _workspace() -> Workspace:
    wk = getattr(_LOCAL, "work", None)
    if wk is None:
        wk = _LOCAL.work = Workspace()
    return wk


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


_POWERS: dict[int, np.ndarray] = {}


def _powers(s: int) -> np.ndarray:
    """(s, 3) float32 columns 1, c, c^2 for c = i - (s - 1) / 2: centred, so that float32 sums of
    the second moments do not cancel."""
    pw = _POWERS.get(s)
    if pw is None:
        i = np.arange(s, dtype=np.float32) - np.float32((s - 1) / 2)
        pw = _POWERS[s] = np.stack([np.ones(s, np.float32), i, i * i], 1)
    return pw


def measure_disc(bgr: np.ndarray, u_px: float, v_px: float, half_px: int, cp: ColourPass,
                 min_area_px: float = 4.0, grow_px: int = 2) -> DiscFix | None:
    """Sub-pixel centre of the red disc nearest to (u_px, v_px) inside a (2*half_px+1)^2 window.

    Returns None when no colour-passed component of at least `min_area_px` pixels is there.
    """
    return measure_discs(bgr, [(u_px, v_px)], half_px, cp, min_area_px, grow_px)[0]


def measure_discs(bgr: np.ndarray, centres: list[tuple[float, float]], half_px: int, cp: ColourPass,
                  min_area_px: float = 4.0, grow_px: int = 2) -> list[DiscFix | None]:
    """`measure_disc` for several windows of one size at once.

    The windows are stacked into one small mosaic so that the colour pass, the labelling and the
    moments each run once per frame, not once per target: the per-call overhead of OpenCV and
    numpy, not the pixel count, is what costs in windows this small. A 1-pixel cleared ring keeps
    the windows' components apart; a disc reaching it counts as touching the window edge.
    """
    h, w = bgr.shape[:2]
    n = len(centres)
    s = min(2 * half_px + 1, h, w)
    if n == 0 or s < 5:
        return [None] * n
    x0 = [min(max(int(u) - half_px, 0), w - s) for u, _ in centres]
    y0 = [min(max(int(v) - half_px, 0), h - s) for _, v in centres]
    wk = _workspace()
    mos = wk.get("mos", (n * s, s, 3))
    for i in range(n):
        mos[i * s:(i + 1) * s] = bgr[y0[i]:y0[i] + s, x0[i]:x0[i] + s]
    planes = [wk.get(name, (n * s, s)) for name in ("b", "g", "r")]
    cv2.split(mos, planes)
    mask, red = cp.mask_channels(*planes, work=wk)
    m3 = mask.reshape(n, s, s)
    m3[:, 0, :] = 0
    m3[:, -1, :] = 0
    m3[:, :, 0] = 0
    m3[:, :, -1] = 0
    # Outer contours, not a labelling: cheaper, and a disc's holes (glare) do not matter here.
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    best: list[tuple[float, int, tuple[int, int, int, int]] | None] = [None] * n
    n_cont = [0] * n
    for j, c in enumerate(contours):
        x, y, cw, ch = cv2.boundingRect(c)
        i = int((y + ch // 2) // s)
        n_cont[i] += 1
        if cw * ch < min_area_px:
            continue
        d2 = (x + 0.5 * (cw - 1) + x0[i] - centres[i][0]) ** 2 + (y - i * s + 0.5 * (ch - 1) + y0[i] - centres[i][1]) ** 2
        # The component nearest each prediction, not the biggest: a neighbour may share the window.
        if best[i] is None or d2 < best[i][0]:
            best[i] = (d2, j, (x, y - i * s, cw, ch))
    sel = [i for i in range(n) if best[i] is not None]
    if not sel:
        return [None] * n
    # The window's background needs only its redness total; every other sum is over the chosen disc's
    # grown support, so the rest runs on one crop per disc (a fifth of the window's pixels). A crop
    # is centred on its disc's box and may reach past the window (zeros there): its disc's support
    # never comes within the growth of its edge, so the dilation cannot leak into the next crop.
    red_win = cv2.reduce(red, 1, cv2.REDUCE_SUM, dst=wk.get("rsum", (n * s, 1), np.int32),
                         dtype=cv2.CV_32S).reshape(n, s).sum(1, dtype=np.int64)
    k = len(sel)
    c = max(max(best[i][2][2], best[i][2][3]) for i in sel) + 2 * grow_px + 3
    red_c = wk.get("red_c", (k * c, c))
    # A window holding one contour only: its colour-passed pixels are that disc's (the filled outer
    # contour covers every pixel of its component, holes' islands included), so no drawing is needed.
    single = all(n_cont[i] == 1 for i in sel)
    comp = wk.get("comp", (k * c, c))
    mask_c = comp if single else wk.get("mask_c", (k * c, c))
    red_c.fill(0)
    mask_c.fill(0)
    cx0, cy0, shifted = [], [], []
    for j, i in enumerate(sel):
        bx, by, bw, bh = best[i][2]
        cx, cy = bx + bw // 2 - c // 2, by + bh // 2 - c // 2  # crop origin in window coordinates
        cx0.append(cx)
        cy0.append(cy)
        wx0, wy0, wx1, wy1 = max(cx, 0), max(cy, 0), min(cx + c, s), min(cy + c, s)
        r0 = j * c - cy
        red_c[r0 + wy0:r0 + wy1, wx0 - cx:wx1 - cx] = red[i * s + wy0:i * s + wy1, wx0:wx1]
        mask_c[r0 + wy0:r0 + wy1, wx0 - cx:wx1 - cx] = mask[i * s + wy0:i * s + wy1, wx0:wx1]
        if not single:
            shifted.append(contours[best[i][1]] - np.array([cx, i * s + cy - j * c], np.int32))
    if single:
        comp = cv2.min(comp, 1, dst=comp)
    else:
        comp.fill(0)
        cv2.drawContours(comp, shifted, -1, 1, thickness=cv2.FILLED)
        comp = cv2.min(comp, mask_c, dst=comp)  # 0/1, colour-passed pixels of the chosen discs only
    grown = cv2.dilate(comp, _disc_kernel(grow_px), dst=wk.get("grown", (k * c, c)))
    for j in range(k):
        # The support stops grow_px inside the window's edge, as the window's own ring does.
        lo_x, hi_x = grow_px - cx0[j], s - grow_px - cx0[j]
        lo_y, hi_y = grow_px - cy0[j], s - grow_px - cy0[j]
        if lo_x > 0 or lo_y > 0 or hi_x < c or hi_y < c:
            g = grown[j * c:(j + 1) * c]
            g[:, :max(lo_x, 0)] = 0
            g[:, max(hi_x, 0):] = 0
            g[:max(lo_y, 0)] = 0
            g[max(hi_y, 0):] = 0
    # The moments of the background-subtracted weight are linear, m(red - bg) = m(red) - bg m(1),
    # so one stack of small integer images gives them all: two matrix products with [1, x, x^2]
    # and [1, y, y^2] make every crop's sum of x^q y^p for q, p <= 2 at once. The disc's own
    # redness and pixel count ride along as two more images (integer sums below 2^24: exact).
    kc = k * c
    stack = wk.get("stack", (4 * kc, c), np.float32)  # float32 for the products
    cv2.multiply(red_c, grown, dst=stack[:kc], dtype=cv2.CV_32F)
    np.copyto(stack[kc:2 * kc], grown, casting="unsafe")
    cv2.multiply(red_c, comp, dst=stack[2 * kc:3 * kc], dtype=cv2.CV_32F)
    np.copyto(stack[3 * kc:], comp, casting="unsafe")
    pw = _powers(c)
    # Two plain 2D products (a batched matmul calls BLAS once per crop and is 100x slower).
    rows_m = (stack @ pw).reshape(4, k, c, 3)  # per row: sums of x^q
    mom = (np.ascontiguousarray(np.swapaxes(rows_m, 2, 3)).reshape(-1, c) @ pw).reshape(4, k, 3, 3)
    # [image, crop, q: x power, p: y power], as Python floats: for a dozen crops the scalar maths
    # costs less than numpy's per-call overhead (and gives the same IEEE results).
    m_rg, m_g, m_rc, m_c = mom.astype(np.float64).tolist()
    red_win = red_win.tolist()
    half_c = (c - 1) / 2
    out: list[DiscFix | None] = [None] * n
    edge = grow_px + 1
    for j, i in enumerate(sel):
        (rg00, rg01, rg02), (rg10, rg11, _), (rg20, _, _) = m_rg[j]
        (g00, g01, g02), (g10, g11, _), (g20, _, _) = m_g[j]
        n_out = s * s - g00
        # Background redness: the mean outside the grown disc (means, not medians: the hot path).
        bg = (float(red_win[i]) - rg00) / max(n_out, 1) if n_out >= 8 else 0.0
        m00 = rg00 - bg * g00
        n_c = m_c[j][0][0]
        contrast = (m_rc[j][0][0] / max(n_c, 1) if n_c > 0 else 0.0) - bg
        if not m00 > 0 or not contrast > 1.0:
            continue
        mx = (rg10 - bg * g10) / m00
        my = (rg01 - bg * g01) / m00
        vxx = (rg20 - bg * g20) / m00 - mx * mx
        vyy = (rg02 - bg * g02) / m00 - my * my
        vxy = (rg11 - bg * g11) / m00 - mx * my
        area = m00 / contrast
        tr, det = vxx + vyy, vxx * vyy - vxy * vxy
        disc = math.sqrt(max(tr * tr / 4 - det, 0.0))
        l1, l2 = tr / 2 + disc, max(tr / 2 - disc, 0.0)
        shape = math.sqrt(l2 / l1) if l1 > 0 else 0.0
        sx, sy, sw, sh = best[i][2]
        touches = bool(sx < edge or sy < edge or sx + sw > s - edge or sy + sh > s - edge)
        out[i] = DiscFix(mx + x0[i] + cx0[j] + half_c, my + y0[i] + cy0[j] + half_c, area,
                         math.sqrt(max(area, 0.0) / math.pi), shape, contrast, touches)
    return out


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
