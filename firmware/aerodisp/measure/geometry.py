"""Board geometry: which blob is which reference dot, the board pose, and ROI points in the board frame.

Conventions: image points here are undistorted normalized coordinates (x/z, y/z, y down); the
pose (R, t) maps board points to the camera frame, P_cam = R @ P_board + t. The board frame is
right-handed with z towards the camera, so seen by the camera its (x, y) layout maps to the
image with a negative determinant (image y points down): the test for a mirrored layout.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from aerodisp.measure.depth import Plane

PERMS = np.array(list(itertools.permutations(range(4))), dtype=np.intp)
IDENTIFY_TOL = 0.04  # similarity-fit residual relative to the layout's spread; perspective stays below


class MirroredLayoutError(ValueError):
    """The reference dots only match the layout mirrored: targets.toml's board is seen from -z."""


@dataclass(slots=True)
class DotMatch:
    order: np.ndarray  # order[i] = index of the image point that is board dot i
    residual: float  # relative similarity-fit residual
    angle_rad: float  # in-image rotation of the board's x axis
    scale: float  # image units per board mm
    ambiguous: bool  # another assignment fits almost as well (symmetric layout)


def identify_dots(img_xy: np.ndarray, board_xy: np.ndarray, prev_angle_rad: float | None = None,
                  scale_hint: float | None = None) -> DotMatch | None:
    """Assign 4 of the image points to the board's dots by the layout alone (robust to rotation).

    Every 4-subset and ordering is scored by the residual of a similarity fit (rotation, scale,
    shift: the view is close to fronto-parallel), in complex numbers: seen from +z, with the
    image's y pointing down, image = a conj(board) + b; seen from -z (a mirrored file), image =
    a board + b. A tie between orderings (a symmetric layout) is broken by the previous angle.
    """
    img_xy = np.asarray(img_xy, dtype=np.float64)
    if len(img_xy) < 4:
        return None
    zb = board_xy[:, 0] - 1j * board_xy[:, 1]  # conj(board): the +z view
    zb = zb - zb.mean()
    zm = np.conj(zb)  # the mirrored view
    nb = float((np.abs(zb) ** 2).sum())
    cands: list[tuple[float, np.ndarray, complex]] = []
    best_mirror = math.inf
    for subset in itertools.combinations(range(len(img_xy)), 4):
        pts = img_xy[list(subset)]
        w = (pts[:, 0] + 1j * pts[:, 1])[PERMS]  # (24, 4)
        w = w - w.mean(1, keepdims=True)
        spread = math.sqrt(float((np.abs(w[0]) ** 2).sum()) / 4)
        if spread <= 0:
            continue
        a = (w * np.conj(zb)).sum(1) / nb
        res = np.sqrt((np.abs(w - a[:, None] * zb) ** 2).sum(1) / 4) / spread
        am = (w * np.conj(zm)).sum(1) / nb
        res_m = np.sqrt((np.abs(w - am[:, None] * zm) ** 2).sum(1) / 4) / spread
        if scale_hint is not None:
            res = np.where(np.abs(np.log(np.abs(a) / scale_hint)) > math.log(1.5), np.inf, res)
        best_mirror = min(best_mirror, float(res_m.min()))
        for p in np.flatnonzero(res <= IDENTIFY_TOL):
            cands.append((float(res[p]), np.array(subset)[PERMS[p]], complex(a[p])))
    if not cands:
        if best_mirror < IDENTIFY_TOL:
            raise MirroredLayoutError("the dots seen match this layout only mirrored: the camera sees the board "
                                      "from -z (list the dots so that z = x cross y points to the camera)")
        return None
    cands.sort(key=lambda c: c[0])
    best = cands[0]
    tie_tol = max(2.0 * best[0], 0.3 * IDENTIFY_TOL)
    same_set = [c for c in cands[1:] if c[0] <= tie_tol and set(c[1].tolist()) == set(best[1].tolist())]
    chosen = best
    if same_set and prev_angle_rad is not None:
        chosen = min([best, *same_set],
                     key=lambda c: abs(math.remainder(math.atan2(c[2].imag, c[2].real) - prev_angle_rad, 2 * math.pi)))
    a = chosen[2]
    return DotMatch(chosen[1], chosen[0], math.atan2(a.imag, a.real), abs(a), bool(same_set))


@dataclass(slots=True)
class Pose:
    R: np.ndarray  # board -> camera rotation
    t: np.ndarray  # board origin in the camera frame, mm

    @property
    def cam_pos_board_mm(self) -> np.ndarray:
        return -self.R.T @ self.t

    def to_board(self, p_cam: np.ndarray) -> np.ndarray:
        return (np.asarray(p_cam) - self.t) @ self.R

    def to_cam(self, p_board: np.ndarray) -> np.ndarray:
        return np.asarray(p_board) @ self.R.T + self.t

    def ray_at_height(self, xn: float, yn: float, z_board_mm: float) -> np.ndarray | None:
        """Where the ray through normalized (xn, yn) meets the plane z_board = z_board_mm."""
        c = self.cam_pos_board_mm
        d = self.R.T @ np.array([xn, yn, 1.0])
        if abs(d[2]) < 1e-9:
            return None
        s = (z_board_mm - c[2]) / d[2]
        return c + s * d if s > 0 else None


def board_xyz(board_xy: np.ndarray) -> np.ndarray:
    return np.column_stack([board_xy, np.zeros(len(board_xy))])


def pnp_pose(board_xy: np.ndarray, dots_n: np.ndarray, prev: Pose | None = None) -> tuple[Pose, float]:
    """IPPE on the 4 coplanar dots (normalized coordinates, so K = I); returns (pose, rms residual).

    IPPE gives two solutions that differ in tilt; take the one nearer the previous pose's normal
    when their residuals are alike (nearly fronto-parallel views make them so).
    """
    obj = board_xyz(board_xy)
    n, rvecs, tvecs, errs = cv2.solvePnPGeneric(obj, dots_n.reshape(-1, 1, 2), np.eye(3), None,
                                                flags=cv2.SOLVEPNP_IPPE)
    sols = []
    for i in range(n):
        r, _ = cv2.Rodrigues(rvecs[i])
        sols.append((float(np.asarray(errs).ravel()[i]), Pose(r, tvecs[i].ravel())))
    sols.sort(key=lambda s: s[0])
    err, pose = sols[0]
    if prev is not None and len(sols) > 1 and sols[1][0] < 3 * sols[0][0] + 1e-6:
        pose = max((s[1] for s in sols), key=lambda p: float(p.R[:, 2] @ prev.R[:, 2]))
    return pose, err


def homography_pose(board_xy: np.ndarray, dots_n: np.ndarray) -> Pose:
    """A quick pose from the plane homography of the 4 dots (normalized coordinates): H ~ [r1 r2 t].

    Not as exact as IPPE (no refinement), but a tenth of its cost: it is the guide that the depth
    plane and the dots' rays then correct (pose_on_plane keeps only its rough heading and where it
    puts the board in the image)."""
    h = cv2.getPerspectiveTransform(np.asarray(board_xy, np.float32), np.asarray(dots_n, np.float32))
    # Columns h1, h2, h3 in Python floats: on 3-vectors numpy's per-call cost is all there is.
    (a0, b0, c0), (a1, b1, c1), (a2, b2, c2) = h.tolist()
    n1, n2 = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2), math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
    sign = 1.0 if c2 > 0 else -1.0  # the board is in front of the camera
    lam = sign * 2.0 / (n1 + n2)
    s1, s2 = sign / n1, sign / n2
    x0, x1, x2 = a0 * s1, a1 * s1, a2 * s1
    y0, y1, y2 = b0 * s2, b1 * s2, b2 * s2
    d = y0 * x0 + y1 * x1 + y2 * x2
    y0, y1, y2 = y0 - d * x0, y1 - d * x1, y2 - d * x2
    ny = math.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
    y0, y1, y2 = y0 / ny, y1 / ny, y2 / ny
    r = np.array([[x0, y0, x1 * y2 - x2 * y1], [x1, y1, x2 * y0 - x0 * y2], [x2, y2, x0 * y1 - x1 * y0]])
    return Pose(r, np.array([c0 * lam, c1 * lam, c2 * lam]))


def pose_on_plane(plane: Plane, dots_n: np.ndarray, board_xy: np.ndarray, guide: Pose) -> Pose:
    """The board pose with its plane taken from the board's depth and its in-plane position and
    heading from the dots' rays cut with that plane (rigid 2D fit, no scale)."""
    # Python floats throughout: 3-vectors and four points, where numpy's per-call cost would dominate.
    n0, n1, n2 = plane.n.tolist()
    z0, z1, z2 = -n0, -n1, -n2  # board z points towards the camera
    g0, g1, g2 = guide.R[:, 0].tolist()
    gz = g0 * z0 + g1 * z1 + g2 * z2
    x0, x1, x2 = g0 - gz * z0, g1 - gz * z1, g2 - gz * z2
    nx = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    x0, x1, x2 = x0 / nx, x1 / nx, x2 / nx
    y0, y1, y2 = z1 * x2 - z2 * x1, z2 * x0 - z0 * x2, z0 * x1 - z1 * x0
    # The dots' rays cut with the plane, in the plane's (ex, ey, ez) axes; then a rigid 2D fit.
    qx, qy, qz = [], [], []
    for u, v in np.asarray(dots_n, dtype=np.float64).tolist():
        sc = plane.d_mm / (u * n0 + v * n1 + n2)
        p0, p1, p2 = u * sc, v * sc, sc
        qx.append(p0 * x0 + p1 * x1 + p2 * x2)
        qy.append(p0 * y0 + p1 * y1 + p2 * y2)
        qz.append(p0 * z0 + p1 * z1 + p2 * z2)
    bx, by = np.asarray(board_xy, dtype=np.float64).T.tolist()
    k = len(qx)
    qmx, qmy, bmx, bmy = sum(qx) / k, sum(qy) / k, sum(bx) / k, sum(by) / k
    cross = dot = 0.0
    for i in range(k):
        ux, uy, vx, vy = bx[i] - bmx, by[i] - bmy, qx[i] - qmx, qy[i] - qmy
        cross += ux * vy - uy * vx
        dot += ux * vx + uy * vy
    phi = math.atan2(cross, dot)
    c, s = math.cos(phi), math.sin(phi)
    off_x, off_y = qmx - (c * bmx - s * bmy), qmy - (s * bmx + c * bmy)
    e0, e1, e2 = c * x0 + s * y0, c * x1 + s * y1, c * x2 + s * y2
    f0, f1, f2 = z1 * e2 - z2 * e1, z2 * e0 - z0 * e2, z0 * e1 - z1 * e0
    off_z = sum(qz) / k
    r = np.array([[e0, f0, z0], [e1, f1, z1], [e2, f2, z2]])
    t = np.array([off_x * x0 + off_y * y0 + off_z * z0, off_x * x1 + off_y * y1 + off_z * z1,
                  off_x * x2 + off_y * y2 + off_z * z2])
    return Pose(r, t)


def reprojection_rms(pose: Pose, board_xy: np.ndarray, dots_n: np.ndarray) -> float:
    """RMS distance, in normalized units, between the dots seen and the dots the pose predicts."""
    (r00, r01, _), (r10, r11, _), (r20, r21, _) = pose.R.tolist()
    t0, t1, t2 = pose.t.tolist()
    sq = 0.0
    for (bx, by), (u, v) in zip(np.asarray(board_xy, dtype=np.float64).tolist(),
                                np.asarray(dots_n, dtype=np.float64).tolist(), strict=True):
        z = r20 * bx + r21 * by + t2  # board z = 0
        eu, ev = (r00 * bx + r01 * by + t0) / z - u, (r10 * bx + r11 * by + t1) / z - v
        sq += eu * eu + ev * ev
    return math.sqrt(sq / len(dots_n))


def project_board(pose: Pose, pts_board: np.ndarray) -> np.ndarray:
    """Board points -> normalized undistorted coordinates."""
    pc = pose.to_cam(pts_board)
    return pc[:, :2] / pc[:, 2:3]


def project_px(cam, pts_cam: np.ndarray) -> np.ndarray:
    """(N, 3) camera-frame points -> (N, 2) distorted pixels: CameraModel.project's Brown-Conrady
    model written out in numpy (a third of cv2.projectPoints' cost for a few hundred points)."""
    x = pts_cam[:, 0] / pts_cam[:, 2]
    y = pts_cam[:, 1] / pts_cam[:, 2]
    k1, k2, p1, p2, k3 = cam.dist
    r2 = x * x + y * y
    rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xy = x * y
    xd = x * rad + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x * x)
    yd = y * rad + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * xy
    return np.column_stack([cam.fx * xd + cam.cx, cam.fy * yd + cam.cy])
