"""The simulated UAV: hover drift and attitude wobble, one trajectory shared by the simulated
camera (what it sees) and the simulated autopilot (what it reports).

Frames (documented in docs/simulator.md):
- NED: the autopilot's local frame (north, east, down), metres, origin at home.
- Board frame B: the reference board's frame, mm. The board lies flat at NED `board_origin_ned_m`
  with x_B = east, y_B = north, z_B = up (so z = x cross y, towards a camera above it).
- Body: FRD (forward, right, down). `q_wxyz` is the body attitude: it rotates body vectors
  into NED (the ATTITUDE_QUATERNION convention).
- Camera: OpenCV optical frame (x right, y down, z forward), fixed to the body by the mount.

Time: `state(t_s)` takes seconds since the rig's epoch. Both processes are given the same
epoch (host monotonic ns) and seed, so they agree without talking to each other.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from aerodisp.config import rng

# Board axes expressed in NED: columns are x_B (east), y_B (north), z_B (up).
R_NED_BOARD = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


@dataclass(frozen=True)
class UavParams:
    hover_ned_m: tuple[float, float, float] = (0.0, 0.0, -0.75)
    board_origin_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    drift_m: float = field(default=0.15, metadata=rng(0.0, 0.5))  # bound per axis
    drift_band_hz: tuple[float, float] = (0.02, 0.25)
    drift_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)  # per NED axis, times drift_m (e.g. z-only cart)
    wobble_deg: float = field(default=0.5, metadata=rng(0.0, 10.0))  # bound per axis
    wobble_band_hz: tuple[float, float] = (0.1, 1.0)
    yaw_deg: float = field(default=0.0, metadata=rng(-180.0, 180.0))
    components: int = field(default=5, metadata=rng(1, 32))

    def __post_init__(self):
        for name in ("drift_band_hz", "wobble_band_hz"):
            lo, hi = getattr(self, name)
            if not 0.0 < lo <= hi:
                raise ValueError(f"{name}: must be 0 < low <= high, got [{lo}, {hi}]")


@dataclass(frozen=True)
class MountParams:
    """Camera on the body: rotation (camera axes in body FRD) and lever arm (body frame, m)."""

    # Nadir camera, image top towards the nose: x_cam = right, y_cam = backward, z_cam = down.
    r_body_cam: tuple[tuple[float, float, float], ...] = ((0.0, -1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0))
    t_body_cam_m: tuple[float, float, float] = (0.08, 0.0, 0.05)

    @property
    def R(self) -> np.ndarray:
        return np.asarray(self.r_body_cam, dtype=np.float64)


@dataclass(slots=True)
class UavState:
    t_s: float
    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    euler_rad: np.ndarray  # roll, pitch, yaw (ZYX, aerospace)
    rates_rad_s: np.ndarray  # body rates approximated by euler rates (small angles)
    q_wxyz: np.ndarray


class _BandSum:
    """Bounded, smooth, band-limited signal per axis: a sum of sines at log-spaced frequencies
    inside the band, random phases, amplitudes summing to the bound (so |s| <= bound always)."""

    def __init__(self, rng_: np.random.Generator, bound: float, band_hz: tuple[float, float], n: int, axes: int):
        lo, hi = band_hz
        self.f = np.geomspace(lo, hi, n)[None, :] * rng_.uniform(0.9, 1.1, (axes, n))
        w = rng_.uniform(0.5, 1.0, (axes, n)) / np.sqrt(self.f / lo)  # more power at low frequency
        self.a = bound * w / w.sum(axis=1, keepdims=True)
        self.ph = rng_.uniform(0, 2 * np.pi, (axes, n))

    def value(self, t: float) -> np.ndarray:
        return (self.a * np.sin(2 * np.pi * self.f * t + self.ph)).sum(axis=1)

    def rate(self, t: float) -> np.ndarray:
        return (self.a * 2 * np.pi * self.f * np.cos(2 * np.pi * self.f * t + self.ph)).sum(axis=1)

    def values(self, t: np.ndarray) -> np.ndarray:
        """value() at many instants: (N,) -> (N, axes)."""
        t = np.asarray(t, dtype=np.float64)[:, None, None]
        return (self.a * np.sin(2 * np.pi * self.f * t + self.ph)).sum(axis=2)


class UavTrajectory:
    def __init__(self, params: UavParams, seed: int):
        self.p = params
        g = np.random.default_rng(np.random.SeedSequence([seed, 0xD21F7]))
        self._drift = _BandSum(g, params.drift_m, params.drift_band_hz, params.components, 3)
        self._wobble = _BandSum(g, np.radians(params.wobble_deg), params.wobble_band_hz, params.components, 3)
        self._hover = np.asarray(params.hover_ned_m, dtype=np.float64)
        self._drift_scale = np.asarray(params.drift_scale, dtype=np.float64)
        self._yaw0 = np.radians(params.yaw_deg)

    def state(self, t_s: float) -> UavState:
        pos = self._hover + self._drift.value(t_s) * self._drift_scale
        vel = self._drift.rate(t_s) * self._drift_scale
        eul = self._wobble.value(t_s)
        eul[2] += self._yaw0
        q_xyzw = Rotation.from_euler("ZYX", [eul[2], eul[1], eul[0]]).as_quat()
        q = np.array([q_xyzw[3], q_xyzw[0], q_xyzw[1], q_xyzw[2]])
        return UavState(t_s, pos, vel, eul, self._wobble.rate(t_s), q)

    def camera_pose_board(self, t_s: float, mount: MountParams) -> tuple[np.ndarray, np.ndarray]:
        """Camera pose in the board frame: (R_board_cam, camera centre in board mm)."""
        st = self.state(t_s)
        r_ned_body = Rotation.from_quat([st.q_wxyz[1], st.q_wxyz[2], st.q_wxyz[3], st.q_wxyz[0]]).as_matrix()
        cam_ned_m = st.pos_ned_m + r_ned_body @ np.asarray(mount.t_body_cam_m)
        r_ned_cam = r_ned_body @ mount.R
        r_board_cam = R_NED_BOARD.T @ r_ned_cam
        c_board_mm = R_NED_BOARD.T @ (cam_ned_m - np.asarray(self.p.board_origin_ned_m)) * 1000.0
        return r_board_cam, c_board_mm

    def camera_poses_board(self, t_s: np.ndarray, mount: MountParams) -> tuple[np.ndarray, np.ndarray]:
        """camera_pose_board at many instants, vectorized (the renderer needs dozens per frame):
        (N,) -> (R_board_cam (N,3,3), camera centre in board mm (N,3))."""
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        pos = self._hover + self._drift.values(t) * self._drift_scale
        eul = self._wobble.values(t)
        eul[:, 2] += self._yaw0
        r_ned_body = Rotation.from_euler("ZYX", eul[:, ::-1]).as_matrix()
        cam_ned_m = pos + r_ned_body @ np.asarray(mount.t_body_cam_m)
        r_board_cam = R_NED_BOARD.T @ r_ned_body @ mount.R
        c_board_mm = (cam_ned_m - np.asarray(self.p.board_origin_ned_m)) @ R_NED_BOARD * 1000.0
        return r_board_cam, c_board_mm
