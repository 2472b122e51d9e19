"""Benchmarks of the autopilot link: decode rate, tag() and time-sync update costs, and the end-to-end
time-offset / attitude error against the simulated autopilot over UDP with 1 ms jitter (10 s)."""

from __future__ import annotations

import random
import time

import numpy as np

from aerodisp.config import MavlinkConfig
from aerodisp.mavlink import mavlink2
from aerodisp.mavlink.link import AutopilotLink
from aerodisp.mavlink.streams import MavParser
from aerodisp.mavlink.tagging import Tagger
from aerodisp.mavlink.timesync import TimeSync
from aerodisp.sim.autopilot import SimAutopilot, SimAutopilotParams
from aerodisp.timebase import now_ns


def _stream(n: int) -> bytes:
    mav = mavlink2.MAVLink(None, 1, 1)
    out = bytearray()
    for k in range(n):
        if k % 4 == 0:
            m = mavlink2.MAVLink_local_position_ned_message(k, 0.1, 0.2, -0.7, 0.01, 0.02, 0.0)
        else:
            m = mavlink2.MAVLink_attitude_quaternion_message(k, 1.0, 0.0, 0.0, 0.0, 0.01, 0.02, 0.03, [0, 0, 0, 0])
        out += m.pack(mav)
    return bytes(out)


def _parse_rate() -> float:
    data = _stream(40_000)
    p = MavParser()
    t0 = time.perf_counter()
    for i in range(0, len(data), 4096):
        p.feed(data[i: i + 4096])
    return p.good / (time.perf_counter() - t0)


def _tag_us() -> float:
    tg = Tagger(stale_after_s=0.5)
    t0_ns = 10**12
    for k in range(500):
        t = t0_ns + k * 20_000_000
        q = np.array([np.cos(k * 1e-3), np.sin(k * 1e-3), 0.0, 0.0])
        tg.add(Tagger.QUAT, t, q)
        tg.add(Tagger.LOCAL, t, (0.1, 0.2, -0.7, 0.0, 0.0, 0.0))
    qs = [t0_ns + int(k * 1e9 / 60) for k in range(300, 600)]
    t1 = time.perf_counter()
    for t in qs:
        tg.tag(t)
    return (time.perf_counter() - t1) / len(qs) * 1e6


def _timesync_us() -> float:
    rnd = random.Random(1)
    ts = TimeSync()
    t = 10**12
    cost = []
    for _ in range(400):  # 80 s at 5 Hz: the 60 s window full
        ts1 = ts.request(t)
        stamp = t + rnd.randint(20_000, 2_500_000)
        recv = stamp + rnd.randint(20_000, 1_000_000)
        t1 = time.perf_counter()
        ts.on_reply(ts1, stamp + 7_000_000_000, recv)
        cost.append(time.perf_counter() - t1)
        t += 200_000_000
    return float(np.mean(cost[-100:]) * 1e6)


def _end_to_end() -> dict:
    link = AutopilotLink(MavlinkConfig(autopilot="udpin:127.0.0.1:0"))
    link.start()
    ap = SimAutopilot(SimAutopilotParams(companion=f"udpout:127.0.0.1:{link.local_port}", gcs=None,
                                         jitter_ms=1.0, drift_ppm=20.0)).start()
    try:
        time.sleep(10.0)
        t = now_ns()
        est, unc = link.timesync.to_boot_ns(t)
        att = []
        for k in range(300):
            tf = t - 100_000_000 - int(k * 1e9 / 60)
            q_true = ap.truth_at(tf)["q_wxyz"]
            q = link.tag(tf).q_wxyz
            d = abs(float(np.dot(q, q_true)))
            att.append(float(np.degrees(2 * np.arccos(min(1.0, d)))))
        st = link.status()
        return {"mav_sync_error_us_10s": round(abs(est - ap.boot_ns(t)) / 1e3, 1),
                "mav_sync_sigma_us_10s": round(unc / 1e3, 1),
                "mav_drift_ppm_est_true20": round(link.timesync.drift_ppm, 1),
                "mav_attitude_err_deg_max": round(max(att), 5),
                "mav_stream_rates_hz": st.stream_rates_hz}
    finally:
        link.stop()
        ap.stop()


def run() -> dict:
    out = {"mav_parse_msgs_per_s": round(_parse_rate()), "mav_tag_us": round(_tag_us(), 1),
           "mav_timesync_update_us": round(_timesync_us(), 1)}
    out.update(_end_to_end())
    return out


if __name__ == "__main__":
    print(run())
