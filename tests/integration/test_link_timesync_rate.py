"""TIMESYNC requests drop to the steady rate once the estimate has held for timesync_fast_s: the
autopilot forwards them to the ground link, so after convergence they only cost radio bytes."""

from __future__ import annotations

from mavsim_helpers import link_and_sim, wait_until

from aerodisp import messages
from aerodisp.timebase import now_ns


def test_timesync_fast_then_steady():
    kw = {"timesync_hz": 10.0, "timesync_fast_s": 2.0, "timesync_steady_hz": 1.0}
    with link_and_sim(link_kw=kw) as (link, ap, records, _):
        assert wait_until(lambda: link.timesync.synced, 5.0)
        t_sync = now_ns()
        assert wait_until(lambda: now_ns() - t_sync > 7e9, 8.0)
        samples = [r.t_mono_ns for r in records if isinstance(r, messages.TimeSyncSample)]
        fast = [t for t in samples if t_sync <= t < t_sync + 1.8e9]
        steady = [t for t in samples if t_sync + 3e9 <= t < t_sync + 7e9]
        assert 14 <= len(fast) <= 20, len(fast)  # ~10 Hz while converging
        assert 3 <= len(steady) <= 5, len(steady)  # ~1 Hz after
        off = link.timesync.to_boot_ns(now_ns())
        assert off is not None and abs(off[0] - ap.boot_ns(now_ns())) < 2_000_000
