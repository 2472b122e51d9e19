"""TimeSync against a modelled autopilot clock: offset, drift, uncertainty, reboot, UTC.

The model is the one the field notes describe: the request reaches the autopilot after a short
delay, waits 0-2.5 ms for its 400 Hz main loop, is stamped, and the reply is delayed by link
jitter. Truth is known exactly, so every number here is an error against truth.
"""

from __future__ import annotations

import numpy as np
import pytest

from aerodisp.mavlink import utc
from aerodisp.mavlink.plausible import MAX_BOOT_NS, MAX_RTT_NS
from aerodisp.mavlink.timesync import (
    BOOT_AHEAD,
    BOOT_BEHIND,
    BOOT_OK,
    BOOT_REBOOT,
    JUMP_CONFIRMATIONS,
    TIMESYNC_TRUSTED_NS,
    TimeSync,
)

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
    # a message's time_boot_ms on the estimated clock is taken; one going back, while TIMESYNC still
    # answers, is dropped, however often: TIMESYNC (which must echo our own ts1) is the authority
    assert ts.check_boot_ms(clock2.boot(t) // 1_000_000, t) == BOOT_OK
    assert [ts.check_boot_ms(10, t + k) for k in range(5)] == [BOOT_BEHIND] * 5
    assert ts.reboots == 1 and ts.synced
    # TIMESYNC silent for over TIMESYNC_TRUSTED_NS: JUMP_CONFIRMATIONS messages agreeing on a clock
    # restarted at 0 are a reboot; the first two alone are not
    t_q = t + TIMESYNC_TRUSTED_NS + 100_000_000
    verdicts = [ts.check_boot_ms(10 + 20 * k, t_q + k * 20_000_000) for k in range(JUMP_CONFIRMATIONS)]
    assert verdicts == [BOOT_BEHIND] * (JUMP_CONFIRMATIONS - 1) + [BOOT_REBOOT]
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
        # SYSTEM_TIME at 1 Hz over the synced span, stamped on a whole boot millisecond, UTC at the
        # same instant (as the sim does)
        boot_ms = clock.boot(t_end - (9 - k) * 1_000_000_000) // 1_000_000
        t_stamp = clock.boot_mono_ns + int(round(boot_ms * 1_000_000 / clock.k))
        ts.on_system_time((t_stamp + utc_minus_mono) // 1000, boot_ms, t_stamp + 3_000_000)
        # an estimate needs utc.MIN_AGREE samples over utc.MIN_SPAN_NS: the third of a 1 Hz stream
        assert (ts.to_utc_ns(t_end) is None) == (k < 2), k
    t_q = t_end + 2_000_000_000
    assert abs(ts.to_utc_ns(t_q) - (t_q + utc_minus_mono)) < 200_000


# ---------------------------------------------------------------- what the link may not make us believe
UTC_MINUS_MONO = 1_790_000_000_000_000_000 - T0_NS  # 2026-09-21 at host T0


def synced(seed: int = 7, drift_ppm: float = 15.0) -> tuple[TimeSync, Clock, int]:
    rng = np.random.default_rng(seed)
    clock = Clock(drift_ppm=drift_ppm)
    ts = TimeSync()
    t_end = run_trips(ts, clock, rng, T0_NS, 20.0)
    return ts, clock, t_end


def system_time(ts: TimeSync, clock: Clock, t_ns: int, utc_minus_mono: int = UTC_MINUS_MONO, off_ns: int = 0):
    """A SYSTEM_TIME the autopilot stamps at host time t_ns (UTC off by off_ns), received 3 ms later."""
    boot_ms = clock.boot(t_ns) // 1_000_000
    t_stamp = clock.boot_mono_ns + int(round(boot_ms * 1_000_000 / clock.k))
    return ts.on_system_time((t_stamp + utc_minus_mono + off_ns) // 1000, boot_ms, t_stamp + 3_000_000)


def test_plausible_but_inconsistent_system_time_cannot_move_utc():
    ts, clock, t_end = synced()
    t0 = t_end - 15_000_000_000
    verdicts = [system_time(ts, clock, t0 + k * 1_000_000_000) for k in range(5)]
    assert verdicts[:3] == [utc.PENDING, utc.PENDING, utc.ANCHORED] and verdicts[3:] == [utc.ACCEPTED] * 2
    # between the real 1 Hz ones: five forged, inside the plausible window, seconds to a day off,
    # three of them agreeing with each other (a burst cannot re-anchor: the real ones keep agreeing)
    forged = [3_600_000_000_000, -86_400_000_000_000, 2_000_000_000, 2_000_010_000, 2_000_020_000]
    t = t0 + 5_000_000_000
    for off in forged:
        assert system_time(ts, clock, t, off_ns=off) == utc.OUTLIER
        t += 200_000_000
        assert system_time(ts, clock, t) == utc.ACCEPTED
        t += 800_000_000
    t_q = t_end + 1_000_000_000
    assert abs(ts.to_utc_ns(t_q) - (t_q + UTC_MINUS_MONO)) < 1_000_000
    assert ts.rejected == {"system_time_outlier": 5} and ts.utc.outliers == 5 and ts.utc.anchors == 1


def test_out_of_range_system_time_rejected_and_counted():
    ts, clock, t_end = synced()
    t0 = t_end - 15_000_000_000
    for k in range(4):
        system_time(ts, clock, t0 + k * 1_000_000_000)
    before = ts.to_utc_ns(t_end)
    boot_ms = clock.boot(t_end) // 1_000_000
    # 2^63 and 2^64-1 us (the overflow of issue 11), 1 us after 1970, 1990, 2300, 2100
    bad = [1, 1 << 63, (1 << 64) - 1, 631_152_000_000_000, 10_413_792_000_000_000, 4_102_444_800_000_000]
    assert [ts.on_system_time(v, boot_ms, t_end) for v in bad] == ["range"] * len(bad)
    assert ts.on_system_time(0, boot_ms, t_end) is None  # 0: no GPS time yet, not an error
    assert ts.rejected == {"system_time_range": len(bad)}
    assert ts.to_utc_ns(t_end) == before


def test_real_clock_step_reanchors_after_agreeing_samples():
    """GPS time found (or stepped) while running: every SYSTEM_TIME now says +1 h. Three agreeing
    over 1.5 s re-anchor; the ones before are outliers, counted."""
    ts, clock, t_end = synced()
    t0 = t_end - 19_000_000_000
    for k in range(5):
        system_time(ts, clock, t0 + k * 1_000_000_000)
    step = 3_600_000_000_000
    verdicts = [system_time(ts, clock, t0 + (5 + k) * 1_000_000_000, off_ns=step) for k in range(4)]
    assert verdicts == [utc.OUTLIER, utc.OUTLIER, utc.REANCHORED, utc.ACCEPTED]
    t_q = t_end + 500_000_000
    assert abs(ts.to_utc_ns(t_q) - (t_q + UTC_MINUS_MONO + step)) < 1_000_000
    assert ts.utc.anchors == 2 and ts.rejected["system_time_outlier"] == 2


def test_consistent_burst_cannot_anchor_utc():
    """Three forged SYSTEM_TIMEs that agree, sent within 1 s before any real one: no estimate (the
    agreeing samples must span 1.5 s); the real stream then anchors on its own."""
    ts, clock, t_end = synced()
    t0 = t_end - 15_000_000_000
    for k in range(3):
        assert system_time(ts, clock, t0 + k * 300_000_000, off_ns=7_200_000_000_000) == utc.PENDING
    assert ts.to_utc_ns(t_end) is None
    verdicts = [system_time(ts, clock, t0 + 1_000_000_000 + k * 1_000_000_000) for k in range(3)]
    assert verdicts == [utc.PENDING, utc.PENDING, utc.ANCHORED]
    assert abs(ts.to_utc_ns(t_end) - (t_end + UTC_MINUS_MONO)) < 1_000_000


def test_implausible_timesync_replies_rejected():
    ts, clock, t_end = synced()
    est = ts.to_boot_ns(t_end)
    for tc1 in (-5, MAX_BOOT_NS + 1, -(1 << 63)):
        ts1 = ts.request(t_end + 1_000)
        assert ts.on_reply(ts1, tc1, t_end + 2_000_000) is None
    ts1 = ts.request(t_end + 2_000)
    assert ts.on_reply(ts1, clock.boot(t_end), t_end + 2_000 + MAX_RTT_NS + 1) is None  # 5 s round trip
    assert ts.rejected == {"timesync_tc1": 3, "timesync_rtt": 1}
    assert ts.to_boot_ns(t_end) == est and ts.reboots == 0


def test_time_boot_ms_stamped_after_arrival_is_dropped():
    ts, clock, t_end = synced()
    assert ts.check_boot_ms(clock.boot(t_end) // 1_000_000, t_end + 2_000_000) == BOOT_OK
    assert ts.check_boot_ms(clock.boot(t_end + 150_000_000) // 1_000_000, t_end) == BOOT_AHEAD
    # far ahead, many times, while TIMESYNC answers: never a new clock
    assert {ts.check_boot_ms(clock.boot(t_end) // 1_000_000 + 3_600_000, t_end + k) for k in range(5)} == {BOOT_AHEAD}
    assert ts.synced


def test_utc_from_arrival_times_gives_way_to_time_synced_samples():
    """Before the time sync holds, a SYSTEM_TIME is placed at its arrival (late by the link's delay:
    30 ms on a busy host); once samples placed through the time sync agree, the estimate is theirs."""
    from aerodisp.mavlink.utc import UtcEstimate

    u = UtcEstimate()
    true_d, late_ns = 1_797_000_000_000_000_000, 30_000_000
    t = 10**12
    for k in range(4):  # anchored on arrival times: biased by the delay
        u.add(true_d - late_ns, t + k * 10**9, precise=False)
    assert u.value() == true_d - late_ns
    for k in range(4, 8):  # then the time sync is up: a majority is not even needed
        u.add(true_d + (k % 2) * 1000, t + k * 10**9, precise=True)
        assert abs(u.value() - true_d) <= 1000, (k, u.value() - true_d)
