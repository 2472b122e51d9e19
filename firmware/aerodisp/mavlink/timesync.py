"""Host monotonic clock <-> autopilot boot clock (and UTC), from TIMESYNC round trips.

Model: t_boot = t_mono + offset(t_mono), offset(t) = a + b * (t - t_ref): a constant offset and a
linear drift b (the autopilot's crystal; drift_ppm = b * 1e6).

A round trip sent at host time t1, answered with the autopilot's boot time tc1, received at t2,
only tells that the autopilot stamped tc1 somewhere in [t1, t2]:
    tc1 - t2 <= offset <= tc1 - t1.
ArduPilot answers from its main loop, so replies wait 0-2.5 ms unevenly before the stamp and the
link delays them after it: even the quickest round trip's midpoint is biased. The tightest upper
and lower bounds usually come from different round trips, so the estimate uses the bounds, not
the midpoints: per 1 s bin the tightest lower and upper bound are kept, and the estimate is the
line with the largest margin to all of them over the window (for each slope the offsets every
bound allows form an interval; the slope where it is widest wins, searched on slope grids). The slope is the drift (held at 0 until MIN_DRIFT_SPAN_S of samples
exist). The stated 1-sigma uncertainty: the true line lies inside the band (width / sqrt(12) at
the centre) with a slope somewhere in the range the bounds allow (range / sqrt(12) per second
away from the centre).

A reboot shows as the boot clock jumping back: a reply more than REBOOT_JUMP_NS earlier than the
estimate predicts. Then every sample is dropped (also when a TIMESYNC reply is that far ahead: a
different autopilot behind a reconnected port). A reply counts only if it echoes the ts1 of one of
our own requests, so TIMESYNC is the authority on the boot clock while it answers.

A message's time_boot_ms (`check_boot_ms`) cannot be stamped after it arrived (AHEAD_TOL_NS, for the
estimate's error) and is not more than REBOOT_JUMP_NS behind: such a message is dropped, not
believed. It may declare a reboot (or a new autopilot) only while TIMESYNC has been silent for
TIMESYNC_TRUSTED_NS, and only when JUMP_CONFIRMATIONS messages agree on the new boot clock: one
forged or corrupt time_boot_ms cannot throw the sync away.

Every field taken from the link is range-checked (aerodisp.mavlink.plausible); what is implausible
is dropped and counted in `rejected` (and passed to `on_reject(reason, detail)`).
UTC comes from SYSTEM_TIME through `aerodisp.mavlink.utc.UtcEstimate`.
"""

from __future__ import annotations

import collections
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from aerodisp import messages
from aerodisp.mavlink import plausible
from aerodisp.mavlink.utc import UtcEstimate

REBOOT_JUMP_NS = 1_000_000_000
DRIFT_MAX_PPM = 500.0  # no crystal is worse; bounds the fitted slope
DRIFT_PRIOR_PPM = 50.0  # 1 sigma of an unknown drift, used before MIN_DRIFT_SPAN_S of samples
MIN_DRIFT_SPAN_S = 3.0
MIN_RTT_NS = 20_000.0  # no round trip is trusted more than this
AHEAD_TOL_NS = 100_000_000  # a message's time_boot_ms this far past its arrival: impossible
TIMESYNC_TRUSTED_NS = 2_000_000_000  # a TIMESYNC reply this recent outranks any message's time_boot_ms
JUMP_CONFIRMATIONS = 3  # messages agreeing on a new boot clock (within JUMP_AGREE_NS) to believe it
JUMP_AGREE_NS = 100_000_000
JUMP_WINDOW_NS = 3_000_000_000

BOOT_OK, BOOT_AHEAD, BOOT_BEHIND, BOOT_REBOOT, BOOT_NEW_CLOCK = "ok", "ahead", "behind", "reboot", "new_clock"


@dataclass(slots=True)
class _Sample:
    t_mid_ns: int
    rtt_ns: int
    off_ns: int  # tc1 - t_mid


class TimeSync:
    def __init__(self, window_s: float = 60.0, bin_s: float = 1.0, max_pending: int = 64,
                 on_reject: Callable[[str, str], None] | None = None):
        self.window_ns = int(window_s * 1e9)
        self.bin_ns = int(bin_s * 1e9)
        self._lock = threading.Lock()
        self._pending: collections.OrderedDict[int, None] = collections.OrderedDict()
        self._max_pending = max_pending
        # per 1 s bin: the round trip with the tightest lower bound and the one with the tightest upper
        self._lo_best: dict[int, _Sample] = {}
        self._hi_best: dict[int, _Sample] = {}
        self._newest: _Sample | None = None
        # fit state: offset(t) = a + b (t - t_ref); var(t) = var0 + var_b (t - t_bar)^2
        self._a = 0.0
        self._b = 0.0
        self._t_ref = 0
        self._t_bar = 0.0
        self._var0 = 0.0
        self._var_b = 0.0
        self._have = False
        self.utc = UtcEstimate()
        self._jumps: collections.deque[tuple[int, int]] = collections.deque(maxlen=16)  # (t_recv, boot - t_recv)
        self._on_reject = on_reject
        self.rejected: collections.Counter[str] = collections.Counter()
        self.samples_total = 0
        self.reboots = 0
        self.last_sample_ns: int | None = None

    # -------------------------------------------------------------------- inputs
    def request(self, t_mono_ns: int) -> int:
        """Remember a request about to be sent; returns the ts1 to put in it (host mono ns)."""
        with self._lock:
            self._pending[t_mono_ns] = None
            while len(self._pending) > self._max_pending:
                self._pending.popitem(last=False)
        return t_mono_ns

    def on_reply(self, ts1_ns: int, tc1_ns: int, t_recv_ns: int) -> messages.TimeSyncSample | None:
        """A TIMESYNC with tc1 != 0. Returns the sample record, or None if it is not ours."""
        with self._lock:
            if ts1_ns not in self._pending:
                return None
            del self._pending[ts1_ns]
            rtt = t_recv_ns - ts1_ns
            if rtt < 0:
                return None
            try:
                plausible.boot_ns(tc1_ns)
                plausible.rtt_ns(rtt)
            except plausible.Implausible as e:
                bad = e
            else:
                return self._take_reply(ts1_ns, tc1_ns, t_recv_ns, rtt)
        self._reject(bad)  # outside the lock: the callback may log
        return None

    def _take_reply(self, ts1_ns: int, tc1_ns: int, t_recv_ns: int, rtt: int) -> messages.TimeSyncSample:
        """Called with the lock held: a plausible reply of ours joins the fit."""
        t_mid = ts1_ns + rtt // 2
        jump = self._jump(tc1_ns, t_mid)
        reboot = jump < 0
        if jump:  # back: a reboot; forward: another autopilot behind a reconnected port
            self._forget()
            self.reboots += reboot
        s = _Sample(t_mid, rtt, tc1_ns - t_mid)
        self._add(s)
        used = self._refit()
        self.samples_total += 1
        self.last_sample_ns = t_recv_ns
        off, unc = self._offset_at(t_mid)
        return messages.TimeSyncSample(t_mono_ns=t_mid, rtt_ns=rtt, tc1_ns=tc1_ns, offset_ns=int(round(off)),
                                       drift_ppm=self._b * 1e6, uncertainty_ns=int(round(unc)),
                                       used=id(s) in used, reboot=reboot)

    def check_boot_ms(self, time_boot_ms: int, t_recv_ns: int) -> str:
        """A message's time_boot_ms against the estimate: BOOT_OK (use it), BOOT_AHEAD / BOOT_BEHIND
        (drop it), or BOOT_REBOOT / BOOT_NEW_CLOCK (confirmed: every sample was dropped, use it
        unsynced)."""
        with self._lock:
            if not self._have:
                return BOOT_OK
            boot = time_boot_ms * 1_000_000
            d = boot - (t_recv_ns + self._offset_at(t_recv_ns)[0])
            if -REBOOT_JUMP_NS <= d <= AHEAD_TOL_NS:
                return BOOT_OK
            verdict = BOOT_AHEAD if d > 0 else BOOT_BEHIND
            if abs(d) > REBOOT_JUMP_NS and self._timesync_silent(t_recv_ns) and self._confirmed(boot - t_recv_ns,
                                                                                                 t_recv_ns):
                self._forget()
                if d > 0:
                    return BOOT_NEW_CLOCK
                self.reboots += 1
                return BOOT_REBOOT
            return verdict

    def on_system_time(self, time_unix_usec: int, time_boot_ms: int, t_recv_ns: int) -> str | None:
        """SYSTEM_TIME: time_unix_usec is 0 until the autopilot has GPS time (None: nothing to do).
        Otherwise what UtcEstimate made of it, or "range" when the time is not plausible. The
        caller checks time_boot_ms first (check_boot_ms)."""
        if time_unix_usec == 0:
            return None
        try:
            utc = plausible.utc_ns(time_unix_usec)
        except plausible.Implausible as e:
            self._reject(e)
            return "range"
        t_mono = self.to_mono_ns(time_boot_ms * 1_000_000)
        precise = t_mono is not None
        if not precise:
            t_mono = t_recv_ns
        verdict = self.utc.add(utc - t_mono, t_recv_ns, precise)
        if verdict == "outlier":
            off = (utc - t_mono - (self.utc.value() or 0)) / 1e9
            self._reject(plausible.Implausible(
                "system_time_outlier", f"SYSTEM_TIME time_unix_usec={time_unix_usec} is {off:+.3f} s off the "
                                       f"UTC the autopilot's other SYSTEM_TIMEs agree on"))
        return verdict

    # ------------------------------------------------------------------ answers
    @property
    def synced(self) -> bool:
        return self._have

    @property
    def offset_ns(self) -> int | None:
        """Current estimate of t_boot - t_mono (at the newest sample)."""
        with self._lock:
            return int(round(self._a)) if self._have else None

    @property
    def drift_ppm(self) -> float:
        return self._b * 1e6

    @property
    def uncertainty_ns(self) -> int | None:
        with self._lock:
            if not self._have:
                return None
            return int(round(self._offset_at(self._t_ref)[1]))

    def to_boot_ns(self, t_mono_ns: int) -> tuple[int, int] | None:
        """(autopilot boot time ns, 1-sigma uncertainty ns) at host time t_mono_ns."""
        with self._lock:
            if not self._have:
                return None
            off, unc = self._offset_at(t_mono_ns)
            return t_mono_ns + int(round(off)), int(round(unc))

    def to_mono_ns(self, t_boot_ns: int) -> int | None:
        with self._lock:
            if not self._have:
                return None
            # offset changes by ~1e-5 relative: two fixed-point steps are exact to well below 1 ns
            t = t_boot_ns - self._a
            for _ in range(2):
                t = t_boot_ns - (self._a + self._b * (t - self._t_ref))
            return int(round(t))

    def to_utc_ns(self, t_mono_ns: int) -> int | None:
        d = self.utc.value()
        return None if d is None else t_mono_ns + d

    # ---------------------------------------------------------------- internals
    def _forget(self) -> None:
        self._lo_best.clear()
        self._hi_best.clear()
        self._newest = None
        self._have = False
        self._a = self._b = 0.0
        self._jumps.clear()
        self.utc.clear()

    def _reject(self, e: plausible.Implausible) -> None:
        self.rejected[e.reason] += 1
        if self._on_reject is not None:
            self._on_reject(e.reason, str(e))

    def _timesync_silent(self, t_ns: int) -> bool:
        return self.last_sample_ns is None or t_ns - self.last_sample_ns > TIMESYNC_TRUSTED_NS

    def _confirmed(self, off_ns: int, t_ns: int) -> bool:
        """Remember a jumped time_boot_ms; True once JUMP_CONFIRMATIONS recent ones agree on it."""
        self._jumps.append((t_ns, off_ns))
        agree = sum(1 for t, o in self._jumps if t_ns - t <= JUMP_WINDOW_NS and abs(o - off_ns) <= JUMP_AGREE_NS)
        return agree >= JUMP_CONFIRMATIONS

    def _jump(self, boot_ns: int, t_mono_ns: int) -> int:
        """-1 if boot_ns is more than REBOOT_JUMP_NS behind the prediction, +1 if that far ahead."""
        if not self._have:
            return 0
        d = boot_ns - (t_mono_ns + self._offset_at(t_mono_ns)[0])
        return -1 if d < -REBOOT_JUMP_NS else (1 if d > REBOOT_JUMP_NS else 0)

    def _offset_at(self, t_ns: int) -> tuple[float, float]:
        off = self._a + self._b * (t_ns - self._t_ref)
        var = self._var0 + self._var_b * float(t_ns - self._t_bar) ** 2
        return off, math.sqrt(var)

    def _add(self, s: _Sample) -> None:
        k = s.t_mid_ns // self.bin_ns
        lo, hi = self._lo_best.get(k), self._hi_best.get(k)
        if lo is None or s.off_ns - s.rtt_ns / 2 > lo.off_ns - lo.rtt_ns / 2:
            self._lo_best[k] = s
        if hi is None or s.off_ns + s.rtt_ns / 2 < hi.off_ns + hi.rtt_ns / 2:
            self._hi_best[k] = s
        self._newest = s
        oldest = (s.t_mid_ns - self.window_ns) // self.bin_ns
        for d in (self._lo_best, self._hi_best):
            for old in [b for b in d if b < oldest]:
                del d[old]

    def _refit(self) -> set[int]:
        """Fit the line; returns ids of the samples whose bounds were kept (per-bin extremes)."""
        lo_best, hi_best = self._lo_best, self._hi_best
        if not lo_best or self._newest is None:
            self._have = False
            return set()
        newest = self._newest
        t_ref, off0 = newest.t_mid_ns, newest.off_ns
        # units for the solver: seconds and microseconds (so the drift comes out in ppm)
        t_lo = np.array([(s.t_mid_ns - t_ref) / 1e9 for s in lo_best.values()])
        y_lo = np.array([(s.off_ns - s.rtt_ns / 2 - off0) / 1e3 for s in lo_best.values()])
        t_hi = np.array([(s.t_mid_ns - t_ref) / 1e9 for s in hi_best.values()])
        y_hi = np.array([(s.off_ns + s.rtt_ns / 2 - off0) / 1e3 for s in hi_best.values()])
        span_s = float(max(t_lo.max(), t_hi.max()) - min(t_lo.min(), t_hi.min()))
        drift_max = DRIFT_MAX_PPM if span_s >= MIN_DRIFT_SPAN_S else 0.0
        b_ppm, b_lo, b_hi, width_us = _envelope_fit(t_lo, y_lo, t_hi, y_hi, drift_max)
        a_us = (float(np.max(y_lo - b_ppm * t_lo)) + float(np.min(y_hi - b_ppm * t_hi))) / 2.0
        t_c = float(np.concatenate([t_lo, t_hi]).mean())
        # The true line lies inside the band: about uniform over its width at the centre; its
        # slope anywhere in [b_lo, b_hi], the slopes the bounds allow.
        self._var0 = ((abs(width_us) + MIN_RTT_NS / 1e3) * 1e3) ** 2 / 12.0
        self._var_b = ((b_hi - b_lo) * 1e-6) ** 2 / 12.0 if drift_max else (DRIFT_PRIOR_PPM * 1e-6) ** 2
        self._t_bar = t_ref + int(t_c * 1e9)
        self._t_ref = t_ref
        self._a = off0 + a_us * 1e3
        self._b = b_ppm * 1e-6
        self._have = True
        return {id(s) for s in lo_best.values()} | {id(s) for s in hi_best.values()}


def _envelope_fit(t_lo, y_lo, t_hi, y_hi, drift_max: float) -> tuple[float, float, float, float]:
    """For a slope b, the offsets allowed by every bound form the interval
    [max(lo - b t), min(hi - b t)]; its width g(b) is concave in b. The estimate takes the slope
    where the interval is widest (the line with the largest margin to all bounds) and reports the
    range of slopes where the interval is not empty (or, if no line fits every bound, where it is
    no worse than the best by MIN_RTT_NS). Evaluated on slope grids in one numpy pass each (2.5 ppm
    steps over +-drift_max, then 0.025 ppm around the best). Returns (b, b_lo, b_hi, width at b);
    units us and s."""

    def widths(b: np.ndarray) -> np.ndarray:
        return (y_hi[None, :] - b[:, None] * t_hi[None, :]).min(axis=1) - \
            (y_lo[None, :] - b[:, None] * t_lo[None, :]).max(axis=1)

    if drift_max <= 0.0:
        g0 = float(widths(np.zeros(1))[0])
        return 0.0, 0.0, 0.0, g0
    coarse = np.linspace(-drift_max, drift_max, int(2 * drift_max / 2.5) + 1)
    g = widths(coarse)
    i = int(np.argmax(g))
    fine = np.linspace(coarse[max(i - 1, 0)], coarse[min(i + 1, coarse.size - 1)], 201)
    g_fine = widths(fine)
    j = int(np.argmax(g_fine))
    b, g_best = float(fine[j]), float(g_fine[j])
    allowed = coarse[g >= min(0.0, g_best) - MIN_RTT_NS / 1e3]
    b_lo = min(float(allowed.min()), b) if allowed.size else b
    b_hi = max(float(allowed.max()), b) if allowed.size else b
    return b, b_lo, b_hi, g_best


# --- interim (replaced by the honest estimator of issue 12) ------------------------------------
SLOW_LINK_MIN_RTT_NS = 3_000_000


@dataclass(frozen=True, slots=True)
class TimeSyncStatus:
    synced: bool
    uncertainty_ns: int | None
    spread_ns: int | None = None
    consistent: bool | None = None
    min_rtt_ns: int | None = None
    samples: int = 0
    outliers: int = 0
    drift_ppm: float = 0.0


def _status(self) -> TimeSyncStatus:
    return TimeSyncStatus(self.synced, self.uncertainty_ns, drift_ppm=self.drift_ppm)


TimeSync.status = _status
TimeSync.slow_link = property(lambda self: False)
