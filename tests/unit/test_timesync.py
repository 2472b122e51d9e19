"""TimeSync against a modelled autopilot clock: offset, drift, uncertainty, reboot, UTC.

The model is the one the field notes describe: the request reaches the autopilot after a short
delay, waits 0-2.5 ms for its 400 Hz main loop, is stamped, and the reply is delayed by link
jitter. Truth is known exactly, so every number here is an error against truth.
"""

from __future__ import annotations

import numpy as np
import pytest

from aerodisp.mavlink.timesync import TimeSync

T0_NS = 5_000_000_000_000  # host monotonic at the start: 5000 s
BOOT0_NS = T0_NS - 30_000_000_000  # autopilot booted 30 s before


class Clock:
    def __init__(self, drift_ppm: float, boot_mono_ns: int = BOOT0_NS):
        self.k = 1 + drift_ppm * 1e-6
        self.boot_mono_ns = boot_mono_ns

    def boot(self, t_mono_ns: int) -> int:
        return int((t_mono_ns - self.boot_mono_ns) * self.k)


def run_trips(ts: TimeSync, clock: Clock, rng, t_start: int, duration_s: float, hz: float = 5.0,
              jitter_ms: float = 1.0, naive: list | None = None) -> int:
    t = t_start
    step = int(1e9 / hz)
    for _ in range(int(duration_s * hz)):
        ts1 = ts.request(t)
        t_stamp = t + int(rng.uniform(20e3, 200e3)) + int(rng.uniform(0, 2.5e6))
        t_recv = t_stamp + int(rng.uniform(20e3, 200e3)) + int(rng.uniform(0, jitter_ms * 1e6))
        tc1 = clock.boot(t_stamp)
        ts.on_reply(ts1, tc1, t_recv)
        if naive is not None:  # the plain midpoint's error against truth
            mid = (t + t_recv) // 2
            naive.append((tc1 - mid) - (clock.boot(mid) - mid))
        t += step
    return t


def test_offset_within_0p1ms_after_10s_and_beats_naive_midpoint():
    rng = np.random.default_rng(1)
    clock = Clock(drift_ppm=20.0)
    ts = TimeSync()
    naive: list[int] = []
    t_end = run_trips(ts, clock, rng, T0_NS, 10.0, naive=naive)
    est_boot, unc = ts.to_boot_ns(t_end)
    err_ns = est_boot - clock.boot(t_end)
    naive_err_ns = float(np.mean(naive))
    assert abs(err_ns) < 100_000, err_ns
    assert abs(naive_err_ns) > 3 * abs(err_ns)  # averaging every midpoint is biased by the reply wait
    assert 0 < unc < 500_000


def test_drift_recovered_over_60s():
    rng = np.random.default_rng(2)
    clock = Clock(drift_ppm=-35.0)
    ts = TimeSync()
    t_end = run_trips(ts, clock, rng, T0_NS, 60.0)
    assert ts.drift_ppm == pytest.approx(-35.0, abs=3.0)
    # extrapolating 5 s past the last sample stays within 0.2 ms
    t_q = t_end + 5_000_000_000
    assert abs(ts.to_boot_ns(t_q)[0] - clock.boot(t_q)) < 200_000


def test_stated_uncertainty_covers_true_error():
    """Over many independent runs the true error exceeds 3 sigma rarely (< 5 % of the runs)."""
    misses = 0
    errs = []
    for seed in range(40):
        rng = np.random.default_rng(100 + seed)
        clock = Clock(drift_ppm=float(rng.uniform(-50, 50)))
        ts = TimeSync()
        t_end = run_trips(ts, clock, rng, T0_NS, 8.0, jitter_ms=2.0)
        est, unc = ts.to_boot_ns(t_end)
        err = est - clock.boot(t_end)
        errs.append(err)
        misses += abs(err) > 3 * unc
    assert misses <= 2, (misses, errs)


def test_reboot_detected_and_sync_restarts():
    rng = np.random.default_rng(3)
    clock = Clock(drift_ppm=10.0)
    ts = TimeSync()
    t = run_trips(ts, clock, rng, T0_NS, 5.0)
    assert ts.synced
    clock2 = Clock(drift_ppm=10.0, boot_mono_ns=t)  # boot clock restarts at 0 now
    ts1 = ts.request(t + 1_000_000)
    s = ts.on_reply(ts1, clock2.boot(t + 2_000_000), t + 3_000_000)
    assert s is not None and s.reboot
    assert ts.reboots == 1
    t = run_trips(ts, clock2, rng, t + 200_000_000, 5.0)
    est, unc = ts.to_boot_ns(t)
    assert abs(est - clock2.boot(t)) < min(500_000, 3 * unc)
    # a message's time_boot_ms going back is a reboot too; one going forward is not
    assert not ts.check_boot_ms(clock2.boot(t) // 1_000_000, t)
    assert ts.check_boot_ms(10, t)
    assert ts.reboots == 2 and not ts.synced


def test_forward_jump_restarts_sync_without_counting_a_reboot():
    rng = np.random.default_rng(6)
    ts = TimeSync()
    t = run_trips(ts, Clock(drift_ppm=0.0), rng, T0_NS, 3.0)
    other = Clock(drift_ppm=0.0, boot_mono_ns=BOOT0_NS - 3_600_000_000_000)  # up an hour longer
    t = run_trips(ts, other, rng, t, 3.0)
    est, _ = ts.to_boot_ns(t)
    assert ts.reboots == 0 and abs(est - other.boot(t)) < 500_000


def test_foreign_and_unmatched_replies_ignored():
    ts = TimeSync()
    assert ts.on_reply(123_456, 999, 200_000) is None  # never requested by us
    ts1 = ts.request(1_000_000)
    assert ts.on_reply(ts1, 5_000_000, 900_000) is None  # received before it was sent: not a round trip
    assert ts.to_boot_ns(1_000_000) is None


def test_to_mono_inverts_to_boot():
    rng = np.random.default_rng(4)
    clock = Clock(drift_ppm=40.0)
    ts = TimeSync()
    t_end = run_trips(ts, clock, rng, T0_NS, 10.0)
    for dt in (-8e9, -1e9, 0, 3e9):
        t = int(t_end + dt)
        boot, _ = ts.to_boot_ns(t)
        assert abs(ts.to_mono_ns(boot) - t) <= 1


def test_utc_from_system_time():
    rng = np.random.default_rng(5)
    clock = Clock(drift_ppm=20.0)
    ts = TimeSync()
    t_end = run_trips(ts, clock, rng, T0_NS, 10.0)
    utc_minus_mono = 1_790_000_000_000_000_000 - T0_NS
    assert ts.to_utc_ns(t_end) is None  # no GPS time yet
    ts.on_system_time(0, 1234, t_end)  # time_unix_usec 0: no fix, ignored
    assert ts.to_utc_ns(t_end) is None
    for k in range(10):
        # SYSTEM_TIME stamped on a whole boot millisecond, UTC at the same instant (as the sim does)
        boot_ms = clock.boot(t_end + k * 100_000_000) // 1_000_000
        t_stamp = clock.boot_mono_ns + int(round(boot_ms * 1_000_000 / clock.k))
        ts.on_system_time((t_stamp + utc_minus_mono) // 1000, boot_ms, t_stamp + 3_000_000)
    t_q = t_end + 2_000_000_000
    assert abs(ts.to_utc_ns(t_q) - (t_q + utc_minus_mono)) < 200_000
