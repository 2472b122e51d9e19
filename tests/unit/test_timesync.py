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
    CONSISTENT_MIN_SAMPLES,
    JUMP_CONFIRMATIONS,
    SLOW_LINK_MIN_RTT_NS,
    SLOW_LINK_MIN_SAMPLES,
    SPREAD_PRIOR_NS,
    TIMESYNC_TRUSTED_NS,
    TimeSync,
    TimeSyncStatus,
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
    # 10 s of agreeing round trips are not yet evidence of a quiet clock (SPREAD_MIN_SECONDS): the
    # stated sigma is still the prior's, honest about it; it comes down once 19 s have agreed
    assert abs(err_ns) < unc <= 1.1 * SPREAD_PRIOR_NS, unc
    t_end = run_trips(ts, clock, rng, t_end, 12.0)
    est_boot, unc = ts.to_boot_ns(t_end)
    assert abs(est_boot - clock.boot(t_end)) < 100_000 and 0 < unc < 500_000, (est_boot - clock.boot(t_end), unc)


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


# ---------------------------------------------------------------- honest about itself (issue 12)
def jittery_lag_ns(rng, t_ns: int) -> int:
    """SITL-like: the clock lags its line by a wander (1.5 ms, 17 s period: a 60 s line cannot follow
    it) plus 1.5 ms of independent jitter, +-3 ms in all."""
    return int(1.5e6 * np.sin(2 * np.pi * (t_ns - T0_NS) / 17e9) + rng.uniform(-1.5e6, 1.5e6))


def excursion_lag_ns(rng, t_ns: int) -> int:
    """SITL's shape: on its baseline most of the time, 2-3.5 ms ahead of it at one instant in five."""
    return -int(rng.uniform(2e6, 3.5e6)) if rng.uniform() < 0.2 else 0


def glitch_lag_ns(rng, t_ns: int) -> int:
    """On its line, but one instant in eight 2.5-3.5 ms off it, either way: heavy tails, which a
    Gaussian fitted to the round trips covers at 2 sigma in only ~89 % of instants."""
    return int(rng.choice((-1, 1)) * rng.uniform(2.5e6, 3.5e6)) if rng.uniform() < 0.12 else 0


def model_trips(ts: TimeSync, clock: Clock, rng, t: int, n: int, lag=None, link_ns=(20e3, 200e3),
                query_ns=(0.0, 200e6)) -> tuple[int, list]:
    """n round trips at 5 Hz as in run_trips (0-2.5 ms main-loop wait, 0-1 ms reply jitter), the
    clock lagging by lag(rng, t) at each stamp. After each reply the estimate is asked for a random
    instant up to 200 ms on (where a frame would be tagged) and compared with the clock there (its
    lag drawn afresh). Returns (t, [(record, error_ns, stated_sigma_ns)])."""
    out = []
    for _ in range(n):
        ts1 = ts.request(t)
        t_stamp = t + int(rng.uniform(*link_ns)) + int(rng.uniform(0, 2.5e6))
        t_recv = t_stamp + int(rng.uniform(*link_ns)) + int(rng.uniform(0, 1e6))
        rec = ts.on_reply(ts1, clock.boot(t_stamp) - (lag(rng, t_stamp) if lag else 0), t_recv)
        q = t_recv + int(rng.uniform(*query_ns))
        est, unc = ts.to_boot_ns(q)
        out.append((rec, est - (clock.boot(q) - (lag(rng, q) if lag else 0)), unc))
        t += 200_000_000
    return t, out


@pytest.mark.parametrize(("lag", "err_p50_ns"), [(jittery_lag_ns, 1_300_000), (glitch_lag_ns, 800_000)],
                         ids=["wander", "glitches"])
def test_jittery_clock_is_called_inconsistent_and_its_2_sigma_covers_95_percent(lag, err_p50_ns):
    """A clock off its line by up to +-3 ms (SITL's wanders; or glitches): the round trips disagree
    beyond their RTTs, the estimator says so, and its stated sigma (a prediction at one instant)
    covers the true error at 2 sigma in >= 95 % of 1800 instants over four 90 s runs, from the first
    reply on, without being blown up (the wander's own 95 % range is +-2.55 ms: 1.30 ms as a
    Gaussian; the glitches' +-3.3 ms)."""
    errs, uncs = [], []
    for seed in range(4):
        rng = np.random.default_rng(200 + seed)
        clock = Clock(drift_ppm=-200.0)  # SITL runs 150-320 ppm slow
        ts = TimeSync()
        _, out = model_trips(ts, clock, rng, T0_NS, 450, lag=lag)
        errs += [e for _, e, _ in out]
        uncs += [u for _, _, u in out]
        st = ts.status()
        assert st.consistent is False and out[-1][0].consistent is False, st
        assert 500_000 < st.spread_ns < 2_500_000 and out[-1][0].spread_ns == st.spread_ns, st
        assert st.drift_ppm == pytest.approx(-200.0, abs=20.0), st
        assert st.outliers == 0 and 300 <= st.samples <= 301, st  # +-3 ms is jitter, not garbage (60 s at 5 Hz)
    errs, uncs = np.abs(errs), np.array(uncs)
    covered = float(np.mean(errs <= 2 * uncs))
    assert covered >= 0.95, covered
    assert np.median(errs) < err_p50_ns and np.median(uncs) < 2_000_000, (np.median(errs), np.median(uncs))


def test_crystal_is_called_consistent_and_stays_sharp():
    rng = np.random.default_rng(11)
    clock = Clock(drift_ppm=25.0)
    ts = TimeSync()
    assert ts.status() == TimeSyncStatus(synced=False, uncertainty_ns=None, spread_ns=None, consistent=None,
                                         min_rtt_ns=None, samples=0, outliers=0, drift_ppm=0.0)
    _, out = model_trips(ts, clock, rng, T0_NS, 300)
    recs = [r for r, _, _ in out]
    assert [r.consistent for r in recs[:CONSISTENT_MIN_SAMPLES - 1]] == [None] * (CONSISTENT_MIN_SAMPLES - 1)
    assert all(r.consistent for r in recs[CONSISTENT_MIN_SAMPLES:]) and all(r.used for r in recs)
    st = ts.status()
    assert st.synced and st.consistent is True and st.outliers == 0 and 300 <= st.samples <= 301, st
    assert st.spread_ns < 100_000 and st.uncertainty_ns < 200_000, st
    assert st.min_rtt_ns == min(r.rtt_ns for r in recs) and not ts.slow_link
    errs = np.abs([e for _, e, _ in out[50:]])  # from 10 s on
    assert errs.max() < 300_000 and all(abs(e) <= 2 * u for _, e, u in out), errs.max()


def test_outlier_replies_rejected_counted_and_estimate_unmoved():
    """Four replies whose tc1 is 20 ms off (either way) but whose RTT is small: the tightest bounds
    there are, and wrong. They are left out, counted, and the estimate is that of the same run
    without them."""
    runs = []
    for inject in (False, True):
        rng = np.random.default_rng(12)
        clock = Clock(drift_ppm=-15.0)
        ts = TimeSync()
        t, recs = T0_NS, []
        for k in range(4):
            t, _ = model_trips(ts, clock, rng, t, 50)
            if inject:
                ts1 = ts.request(t - 100_000_000)
                recs.append(ts.on_reply(ts1, clock.boot(t - 99_850_000) + (-1) ** k * 20_000_000, t - 99_700_000))
        runs.append((ts, ts.to_boot_ns(t)))
    (plain, est0), (ts, est1) = runs
    assert [r.used for r in recs] == [False] * 4 and all(r.consistent for r in recs)
    st = ts.status()
    assert st.outliers == 4 and st.samples == 200 and st.consistent is True, st
    assert abs(est1[0] - est0[0]) <= 1_000 and abs(est1[1] - est0[1]) <= 1_000, (est0, est1)
    assert plain.status().outliers == 0


def test_outlier_as_the_first_reply_does_not_capture_the_sync():
    rng = np.random.default_rng(13)
    clock = Clock(drift_ppm=30.0)
    ts = TimeSync()
    ts1 = ts.request(T0_NS - 200_000_000)
    first = ts.on_reply(ts1, clock.boot(T0_NS - 199_800_000) + 20_000_000, T0_NS - 199_600_000)
    assert first.used  # alone, it is all there is
    t, _ = model_trips(ts, clock, rng, T0_NS, 120)  # 24 s: past SPREAD_MIN_SECONDS of agreement
    est, unc = ts.to_boot_ns(t)
    assert abs(est - clock.boot(t)) < 100_000 and unc < 500_000, (est - clock.boot(t), unc)
    assert ts.status().samples == 120  # the good ones took over; the first is left out


@pytest.mark.parametrize("lag", [None, jittery_lag_ns, excursion_lag_ns], ids=["crystal", "jittery", "excursions"])
def test_first_samples_after_a_reboot_state_a_conservative_sigma(lag):
    """Right after a (re)sync a handful of round trips can agree by luck (SITL's did, and a 26 us
    sigma met 0.7 ms errors): until enough quick ones exist the stated sigma is the prior's, and
    covers the true error at 2 sigma; on a crystal it comes down once they have agreed for
    SPREAD_MIN_SECONDS."""
    covered, n = 0, 0
    for seed in range(6):
        rng = np.random.default_rng(300 + seed)
        clock = Clock(drift_ppm=-200.0 if lag else 20.0)
        ts = TimeSync()
        t, _ = model_trips(ts, clock, rng, T0_NS, 100, lag=lag)
        clock = Clock(drift_ppm=clock.k * 1e6 - 1e6, boot_mono_ns=t)  # rebooted: boot clock from 0 at t
        ts1 = ts.request(t + 1_000_000)
        assert ts.on_reply(ts1, clock.boot(t + 2_000_000), t + 3_000_000).reboot
        t, out = model_trips(ts, clock, rng, t + 200_000_000, 120, lag=lag)
        assert ts.reboots == 1
        first = out[:15]
        covered += sum(abs(e) <= 2 * u for _, e, u in first)
        n += len(first)
        assert min(u for _, _, u in first) >= SPREAD_PRIOR_NS, [u for _, _, u in first]
        if lag is None:
            assert ts.status().consistent and ts.uncertainty_ns < 500_000, ts.status()  # 24 s after it
    assert covered == n, (covered, n)


@pytest.mark.parametrize(("link_ns", "slow"), [((4.35e6, 4.45e6), True), ((0.2e6, 0.25e6), False)],
                         ids=["57600-baud", "921600-baud"])
def test_slow_link_flagged_from_its_minimum_rtt(link_ns, slow):
    """A 57600 baud serial link: every frame takes ~4.4 ms each way, so no round trip is quicker
    than ~9 ms; at 921600 the quickest are ~0.4 ms. Flagged only with SLOW_LINK_MIN_SAMPLES in
    the window."""
    rng = np.random.default_rng(14)
    ts = TimeSync()
    t, _ = model_trips(ts, Clock(drift_ppm=5.0), rng, T0_NS, SLOW_LINK_MIN_SAMPLES - 1, link_ns=link_ns)
    assert not ts.slow_link
    model_trips(ts, Clock(drift_ppm=5.0), rng, t, 1, link_ns=link_ns)
    st = ts.status()
    assert ts.slow_link is slow and (st.min_rtt_ns > SLOW_LINK_MIN_RTT_NS) is slow, st
    assert (st.min_rtt_ns > 8_700_000) if slow else (st.min_rtt_ns < 1_000_000), st
