"""What a value from the MAVLink link may be before the payload uses it.

Anyone who can put a datagram on the link port can claim the autopilot's system id, and a damaged
frame can pass its 16-bit CRC, so nothing decoded is trusted for being well-formed: every field the
payload stores is checked against what an autopilot can physically send. A value outside raises
`Implausible` (its `reason` is the counter name the link reports); nothing implausible is stored.

The limits are generous on purpose: they stop garbage (NaN, a quaternion of norm 0, a latitude of
200 degrees, a GPS time centuries away), not unusual flights.
"""

from __future__ import annotations

import calendar
import math

# GPS time before this firmware existed is wrong (no fix yet, a flat RTC battery, a forgery); so is
# one decades ahead. Both bounds keep utc_ns far inside int64 (which ends in 2262).
EARLIEST_UTC_NS = calendar.timegm((2026, 1, 1, 0, 0, 0)) * 1_000_000_000
LATEST_UTC_NS = calendar.timegm((2056, 1, 1, 0, 0, 0)) * 1_000_000_000
MAX_BOOT_NS = 400 * 86_400 * 1_000_000_000  # an autopilot up for 400 days: time_boot_ms wrapped long ago
MAX_RTT_NS = 5_000_000_000  # a TIMESYNC round trip this slow bounds nothing worth knowing
QUAT_NORM_TOL = 0.1  # autopilots send unit quaternions to float precision; 10 % off is garbage
MAX_ANGLE_RAD = 2 * math.pi + 1e-3  # ATTITUDE euler angles (ArduPilot: -pi..pi)
MAX_LOCAL_POS_M = 1_000_000.0  # LOCAL_POSITION_NED from the EKF origin: 1000 km
MAX_SPEED_M_S = 1000.0  # per axis: no multirotor, no fixed wing carrying this payload
MIN_ALT_MSL_M, MAX_ALT_MSL_M = -1_000.0, 100_000.0


class Implausible(ValueError):
    """A field from the link that cannot be right; `reason` names the counter, str() says why."""

    def __init__(self, reason: str, detail: str):
        super().__init__(detail)
        self.reason = reason


def utc_ns(time_unix_usec: int) -> int:
    """SYSTEM_TIME.time_unix_usec in ns, if inside [EARLIEST_UTC_NS, LATEST_UTC_NS]."""
    t = int(time_unix_usec) * 1000
    if not EARLIEST_UTC_NS <= t <= LATEST_UTC_NS:
        raise Implausible("system_time_range", f"SYSTEM_TIME time_unix_usec={time_unix_usec} is outside "
                                               f"2026-01-01..2056-01-01")
    return t


def boot_ns(tc1_ns: int) -> int:
    """TIMESYNC.tc1: the autopilot's boot clock, positive and below MAX_BOOT_NS."""
    if not 0 < tc1_ns <= MAX_BOOT_NS:
        raise Implausible("timesync_tc1", f"TIMESYNC tc1={tc1_ns} ns is not a boot time")
    return int(tc1_ns)


def rtt_ns(rtt: int) -> int:
    if not 0 <= rtt <= MAX_RTT_NS:
        raise Implausible("timesync_rtt", f"TIMESYNC round trip of {rtt / 1e9:.3f} s")
    return rtt


def _finite(name: str, what: str, values) -> None:
    if not all(math.isfinite(v) for v in values):
        raise Implausible(name, f"{what}: not finite: {tuple(values)!r}")


def quaternion(q) -> tuple[float, float, float, float]:
    """A finite quaternion within QUAT_NORM_TOL of unit norm, normalised."""
    q = tuple(float(v) for v in q)
    _finite("attitude_quaternion", "ATTITUDE_QUATERNION q", q)
    n = math.sqrt(sum(v * v for v in q))
    if not abs(n - 1.0) <= QUAT_NORM_TOL:
        raise Implausible("attitude_quaternion", f"ATTITUDE_QUATERNION |q| = {n:.6g}, not a rotation")
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    a = (float(roll), float(pitch), float(yaw))
    _finite("attitude", "ATTITUDE roll/pitch/yaw", a)
    if not all(abs(v) <= MAX_ANGLE_RAD for v in a):
        raise Implausible("attitude", f"ATTITUDE angles {a!r} rad beyond one turn")
    return a


def local_row(x, y, z, vx, vy, vz) -> tuple[float, ...]:
    row = tuple(float(v) for v in (x, y, z, vx, vy, vz))
    _finite("local_position", "LOCAL_POSITION_NED", row)
    if not local_ok(row):
        raise Implausible("local_position", f"LOCAL_POSITION_NED {row!r} beyond {MAX_LOCAL_POS_M:.0f} m "
                                            f"or {MAX_SPEED_M_S:.0f} m/s")
    return row


def local_ok(row) -> bool:
    return (all(math.isfinite(v) for v in row) and all(abs(v) <= MAX_LOCAL_POS_M for v in row[:3])
            and all(abs(v) <= MAX_SPEED_M_S for v in row[3:6]))


def global_row(lat_e7: int, lon_e7: int, alt_mm: int) -> tuple[float, float, float] | None:
    """GLOBAL_POSITION_INT as (lat deg, lon deg, alt m); None for lat = lon = 0, which is how
    ArduPilot says it has no position yet (not an error, nothing to store)."""
    if lat_e7 == 0 and lon_e7 == 0:
        return None
    row = (lat_e7 * 1e-7, lon_e7 * 1e-7, alt_mm * 1e-3)
    if not global_ok(row):
        raise Implausible("global_position", f"GLOBAL_POSITION_INT lat={row[0]:.7f} lon={row[1]:.7f} "
                                             f"alt={row[2]:.3f} m out of range")
    return row


def global_ok(row) -> bool:
    lat, lon, alt = row
    return (all(math.isfinite(v) for v in row) and -90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0
            and MIN_ALT_MSL_M <= alt <= MAX_ALT_MSL_M)


def quaternion_ok(q) -> bool:
    return all(math.isfinite(v) for v in q) and abs(math.sqrt(sum(v * v for v in q)) - 1.0) <= 1e-6
