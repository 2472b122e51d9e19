"""The report's method (Guo & Perry), kept as a selectable baseline: `--method dlt`.

Per frame a DLT homography A_i maps the 4 reference dots' undistorted pixels to their board mm
(Eq. 2); it is smoothed A*_i = eta A_i + (1 - eta) A*_(i-1) (Eq. 4) and applied to the tracked
points only (Eq. 3; the report warps whole images, which gives the same coordinates).
Drift removal is Eq. 1: the ROI's displacement minus the reference's apparent displacement, both
through A*. z is the ROI patch depth change minus the board's, sign flipped so z points to the
camera. It cannot remove the UAV's rotation, and A is only exact on the board's plane.
"""

from __future__ import annotations

import cv2
import numpy as np


class DltBaseline:
    def __init__(self, board_xy: np.ndarray, eta: float):
        self.board_xy = np.asarray(board_xy, dtype=np.float64)
        self.eta = eta
        self.a_smooth: np.ndarray | None = None

    def update(self, dots_px: np.ndarray) -> np.ndarray:
        """dots_px: (4, 2) undistorted pixels in board-dot order. Returns the smoothed A*."""
        a = cv2.getPerspectiveTransform(np.asarray(dots_px, np.float32), self.board_xy.astype(np.float32))
        a = a / a[2, 2]
        self.a_smooth = a if self.a_smooth is None else self.eta * a + (1.0 - self.eta) * self.a_smooth
        return self.a_smooth

    def to_board(self, px: np.ndarray) -> np.ndarray:
        """(N, 2) undistorted pixels -> (N, 2) board-plane mm through A*."""
        assert self.a_smooth is not None
        p = np.column_stack([np.asarray(px, np.float64), np.ones(len(px))]) @ self.a_smooth.T
        return p[:, :2] / p[:, 2:3]


def full_frame_chain(bgr: np.ndarray, camera_k: np.ndarray, camera_d: np.ndarray, a_px_to_mm: np.ndarray,
                     out_size: tuple[int, int], lo_hi: tuple, depth_mm: np.ndarray | None,
                     patches: list[tuple[int, int, int]]) -> tuple[list[tuple[float, float]], list[float]]:
    """The report's per-frame chain as it ran offline, for the speed comparison: undistort the whole
    image, warp it with the DLT, colour-pass and contours over the full frame, centroid of each
    contour, then depth patches. Returns (centres in the warped image, patch depths)."""
    und = cv2.undistort(bgr, camera_k, camera_d)
    warped = cv2.warpPerspective(und, a_px_to_mm, out_size)
    hsv = cv2.cvtColor(warped, cv2.COLOR_BGR2HSV)
    (lo1, hi1), (lo2, hi2) = lo_hi
    mask = cv2.bitwise_or(cv2.inRange(hsv, lo1, hi1), cv2.inRange(hsv, lo2, hi2))
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    centres = []
    for c in contours:
        m = cv2.moments(c)
        if m["m00"] > 0:
            centres.append((m["m10"] / m["m00"], m["m01"] / m["m00"]))
    depths = []
    if depth_mm is not None:
        for u, v, h in patches:
            win = depth_mm[max(v - h, 0):v + h + 1, max(u - h, 0):u + h + 1]
            vals = win[win > 0]
            depths.append(float(vals.mean()) if vals.size else 0.0)
    return centres, depths
