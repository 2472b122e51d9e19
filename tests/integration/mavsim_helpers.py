"""Shared by the link / simulated-autopilot tests: start a payload link and a simulated autopilot
talking real MAVLink over 127.0.0.1 (ephemeral ports), wait with bounds, compare attitudes."""

from __future__ import annotations

import contextlib
import dataclasses
import time

import numpy as np

from aerodisp.config import MavlinkConfig
from aerodisp.mavlink.link import AutopilotLink
from aerodisp.sim.autopilot import SimAutopilot, SimAutopilotParams

# Only the streams a test asks for: quaternion attitude 50 Hz, local position 20 Hz, UTC 1 Hz.
TEST_STREAMS = {"telemetry_hz": 50.0, "euler_hz": 0.0, "position_hz": 20.0, "global_position_hz": 0.0,
                "system_time_hz": 1.0}


def link_cfg(**kw) -> MavlinkConfig:
    base = {"autopilot": "udpin:127.0.0.1:0", **TEST_STREAMS}
    base.update(kw)
    return MavlinkConfig(**base)


def wait_until(pred, timeout_s: float, step_s: float = 0.02) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(step_s)
    return bool(pred())


def angle_deg(q_a, q_b) -> float:
    d = abs(float(np.dot(q_a, q_b))) / (np.linalg.norm(q_a) * np.linalg.norm(q_b))
    return float(np.degrees(2 * np.arccos(min(1.0, d))))


class Counter:
    """A link handler that counts messages per type (and keeps the last of each)."""

    def __init__(self):
        self.n: dict[str, int] = {}
        self.last: dict[str, object] = {}
        self.log: list[tuple[int, object]] = []
        self.keep = False

    def __call__(self, msg, t_ns: int) -> None:
        tp = msg.get_type()
        self.n[tp] = self.n.get(tp, 0) + 1
        self.last[tp] = msg
        if self.keep:
            self.log.append((t_ns, msg))

    def get(self, tp: str) -> int:
        return self.n.get(tp, 0)


@contextlib.contextmanager
def link_and_sim(link_kw: dict | None = None, **ap_kw):
    """A started AutopilotLink (udpin on an ephemeral port) and a SimAutopilot sending to it."""
    records: list = []
    link = AutopilotLink(link_cfg(**(link_kw or {})), on_record=records.append)
    counter = Counter()
    link.add_handler(counter)
    link.start()
    params = dataclasses.replace(SimAutopilotParams(gcs=None, jitter_ms=1.0),
                                 companion=f"udpout:127.0.0.1:{link.local_port}", **ap_kw)
    ap = SimAutopilot(params).start()
    try:
        yield link, ap, records, counter
    finally:
        link.stop()
        ap.stop()
