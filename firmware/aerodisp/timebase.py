"""The one time base of aerodisp.

Every record carries `t_mono_ns`: the host's CLOCK_MONOTONIC in nanoseconds, the clock that
depthai's `getTimestamp()` reports frames on. Autopilot boot time and UTC are derived from it by
the time-sync module (`aerodisp.mavlink.timesync`) and stored beside it, never instead of it.
"""

import time

NS_PER_S = 1_000_000_000
NS_PER_MS = 1_000_000


def now_ns() -> int:
    """Host monotonic time in ns: the timestamp of every record."""
    return time.monotonic_ns()


def ns_to_s(t_ns: int) -> float:
    return t_ns / NS_PER_S


def s_to_ns(t_s: float) -> int:
    return int(round(t_s * NS_PER_S))
