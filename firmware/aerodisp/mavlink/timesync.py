"""Host monotonic clock <-> autopilot boot clock (and UTC), from TIMESYNC round trips.

Model: t_boot = t_mono + offset(t_mono), offset(t) = a + b * (t - t_ref) + e(t): a constant offset,
a linear drift b (drift_ppm = b * 1e6) and e(t), the clock's own jitter around its line. A crystal's
e is microseconds. ArduPilot SITL's simulated clock lags wall time by a varying amount: its quickest
round trips sit on a baseline with excursions of +2-4 ms (+-6 ms on a loaded machine), and it runs
150-320 ppm slow.

A round trip sent at host time t1, answered with the autopilot's boot time tc1, received at t2,
only tells that the autopilot stamped tc1 somewhere in [t1, t2]:
    tc1 - t2 <= offset <= tc1 - t1.
ArduPilot answers from its main loop, so replies wait 0-2.5 ms unevenly before the stamp and the
link delays them after it: even the quickest round trip's midpoint is biased, so the fit uses the
intervals. Every round trip of the last WINDOW_S takes part:

1. Outliers: a round trip whose interval the line misses by more than OUTLIER_K spreads (and by
   OUTLIER_MIN_NS) is left out of the fit and counted (`outliers`, judged on arrival: its
   TimeSyncSample says used=False). A line that loses its majority is found again from scratch.
2. Consistency: if one line passes through every inlier's interval (within CONSISTENT_TOL_NS), the
   round trips agree (`consistent`; None below CONSISTENT_MIN_SAMPLES). The line is then the one
   with the largest margin to all the bounds (for each slope the offsets all bounds allow form an
   interval; the widest wins, searched on slope grids; the slope is held at 0 until
   MIN_DRIFT_SPAN_S of samples exist). Otherwise they disagree beyond what their RTTs explain,
   and the line minimizes the squared distances outside the intervals (a dead zone: a reply
   stamped late in a slow round trip cannot pull it), with a JITTERY_DRIFT_PRIOR_PPM drift prior.
3. Spread (`spread_ns`, 1 sigma of e), from the quick round trips (RTT within QUICK_RTT_SLACK_NS
   of the quickest), whose narrow intervals show the jitter itself:
   - below SPREAD_MIN_SAMPLES of them (right after a sync or a reboot), at least SPREAD_PRIOR_NS,
     a conservative prior: after n samples that showed no excursion, the chance that the next
     instant does is still 1/(n+2) (Laplace's rule), under 5 % only from 19. A clock's jitter comes
     in episodes seconds long (SITL's: none for 10-15 s, then 0.4-0.5 ms), so samples of one second
     are not independent: agreeing round trips also need SPREAD_MIN_SECONDS distinct seconds. A
     crystal's uncertainty falls below 0.5 ms after about 19 s;
   - when they agree, the posterior sigma of a Gaussian jitter (the stamp uniform in its interval,
     a log-uniform prior from JITTER_PRIOR_MIN_NS to JITTER_PRIOR_MAX_NS): tens of us on a crystal;
   - when they disagree, at least the 95 % prediction bound of the jitter / 1.96, from the
     quickest (RTT within QUICKEST_RTT_SLACK_NS of the quickest, at least 19 of them): the
     ceil(0.95 (n+1))-th smallest of sqrt(d^2 - h^2/3) (d: a midpoint's distance from the line,
     h: half its RTT), d both as fitted and as the fit before predicted it (which carries the
     fit's own error and the clock's wander). That covers a new round trip with 95 % probability
     whatever the jitter's shape (SITL's is no Gaussian), so the spread is the sigma of a
     Gaussian with the same 95 % range: 2 sigma means 95 %; 3 sigma is not 99.7 % for such tails.

The stated 1-sigma uncertainty (`to_boot_ns`, `uncertainty_ns`) is a prediction error at one
instant: sqrt(var_line(t) + spread^2). A frame tag is such a prediction, and there the clock sits
off its line by e. var_line is, when consistent, the band the bounds leave (uniform over its width
at the centre, the slope anywhere in the range the bounds allow), otherwise the fit's covariance
with each round trip worth 1 / (spread^2 + rtt^2 / 12).

Measured against a second SITL port at 2 Mbaud (the estimate at its quickest 10 % of round trips,
against the combined 2 sigma with that port's own rtt / sqrt(12)): 96.5-98.7 % covered at 921600
baud in four recordings, quiet or loaded; |error| median 0.56-0.71 ms quiet, 1.5 ms loaded. At
230400 baud and slower SITL back-dates tc1 as if the request had crossed a real UART (measured
against the reference port: -1.8 ms at 230400, -2.3 ms at 115200, -4.7 ms at 57600, the same in
every round trip on the port): no single port can see that bias, and it is not covered.

`slow_link`: a TIMESYNC frame is 24 bytes in MAVLink 1 (6 + 16 + 2) and 28-30 in MAVLink 2 (10 +
16-18 + 2; 41-43 signed), 10 bits a byte on a UART: 4.2-5.2 ms each way at 57600 baud, 2.1-2.6 ms at
115200, 1.0-1.3 ms at 230400, 0.26-0.33 ms at 921600. A round trip carries two frames, so its
minimum over SLOW_LINK_MIN_SAMPLES is >= 8.3 ms at 57600 and >= 4.2 ms at 115200, but <= ~2.9 ms
at 230400 unsigned (2.6 ms of frames plus the shortest of ten 0-2.5 ms main-loop waits, ~0.25 ms).
SLOW_LINK_MIN_RTT_NS = 3 ms tells them apart: a port at <= 115200 baud is flagged, 230400 and
faster are not (230400 with signing, >= 3.7 ms, is flagged too: it is as slow as it looks). SITL
at 57600 does not delay its replies, it back-dates them (see above): it is not flagged.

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
from scipy.special import ndtr, ndtri

from aerodisp import messages
from aerodisp.mavlink import plausible
from aerodisp.mavlink.utc import UtcEstimate

REBOOT_JUMP_NS = 1_000_000_000
WINDOW_S = 60.0  # round trips older than this leave the fit
DRIFT_MAX_PPM = 500.0  # no crystal is worse; bounds the fitted slope
DRIFT_PRIOR_PPM = 50.0  # 1 sigma of an unknown crystal's drift, before MIN_DRIFT_SPAN_S of agreeing samples
JITTERY_DRIFT_PRIOR_PPM = 250.0  # ... of a clock whose round trips disagree (SITL: 150-320 ppm slow)
MIN_DRIFT_SPAN_S = 3.0
MIN_RTT_NS = 20_000.0  # no round trip is trusted more than this
CONSISTENT_TOL_NS = 20_000.0  # a line within this of every interval: the round trips agree
CONSISTENT_MIN_SAMPLES = 10  # `consistent` is None before this many inliers
JITTER_PRIOR_MIN_NS = 10_000.0  # the jitter's prior: log-uniform between these (1 sigma)
JITTER_PRIOR_MAX_NS = 10_000_000.0
OUTLIER_K = 5.0  # a round trip missing the line by more than this many spreads is an outlier...
OUTLIER_MIN_NS = 5_000_000.0  # ... and by more than this at least
QUICK_RTT_SLACK_NS = 2_000_000.0  # quick round trips: RTT within this of the quickest...
QUICK_RTT_FACTOR = 2.0  # ... or within this factor of it (slow links), whichever is more
QUICKEST_RTT_SLACK_NS = 500_000.0  # the quickest, for the excursion bound (at least SPREAD_MIN_SAMPLES)
GAUSS_MAX_SAMPLES = 64  # the Gaussian fit of an agreeing clock's jitter uses at most this many quick ones
SPREAD_COVER = 0.95  # the excursion bound covers this much of the jitter, stated as 1.96 sigma
SPREAD_MIN_SAMPLES = 19  # quick round trips before the spread may fall below...
SPREAD_MIN_SECONDS = 19  # ... and distinct seconds of agreeing round trips before it may fall below...
SPREAD_PRIOR_NS = 2_000_000.0  # ... this, the conservative prior (SITL's jitter: 1.2-1.5 ms quiet)
SLOW_LINK_MIN_RTT_NS = 3_000_000  # see the module docstring
SLOW_LINK_MIN_SAMPLES = 10
AHEAD_TOL_NS = 100_000_000  # a message's time_boot_ms this far past its arrival: impossible
TIMESYNC_TRUSTED_NS = 2_000_000_000  # a TIMESYNC reply this recent outranks any message's time_boot_ms
JUMP_CONFIRMATIONS = 3  # messages agreeing on a new boot clock (within JUMP_AGREE_NS) to believe it
JUMP_AGREE_NS = 100_000_000
JUMP_WINDOW_NS = 3_000_000_000

BOOT_OK, BOOT_AHEAD, BOOT_BEHIND, BOOT_REBOOT, BOOT_NEW_CLOCK = "ok", "ahead", "behind", "reboot", "new_clock"

# the jitter posterior's grid (us), ~19 % steps over the prior's range
_S_GRID_US = np.geomspace(JITTER_PRIOR_MIN_NS / 1e3, JITTER_PRIOR_MAX_NS / 1e3, 41)
_S2_GRID_US2 = _S_GRID_US ** 2
_Z_COVER = float(ndtri(0.5 + SPREAD_COVER / 2))  # 1.96


@dataclass(frozen=True, slots=True)
class TimeSyncStatus:
    """What the time sync knows and how well (see the module docstring)."""

    synced: bool
    uncertainty_ns: int | None  # 1 sigma of the offset now (prediction error at one instant)
    spread_ns: int | None  # 1 sigma of the clock's jitter around its line (part of uncertainty_ns)
    consistent: bool | None  # the inliers' intervals admit one line; None: fewer than CONSISTENT_MIN_SAMPLES
    min_rtt_ns: int | None  # quickest round trip in the window
    samples: int  # round trips in the fit (inliers in the window)
    outliers: int  # round trips left out as outliers, since start
    drift_ppm: float


class TimeSync:
    def __init__(self, window_s: float = WINDOW_S, bin_s: float = 1.0, max_pending: int = 64,
                 on_reject: Callable[[str, str], None] | None = None):
        self.window_ns = int(window_s * 1e9)
        self.bin_ns = int(bin_s * 1e9)
        self._lock = threading.Lock()
        self._pending: collections.OrderedDict[int, None] = collections.OrderedDict()
        self._max_pending = max_pending
        self._samples: collections.deque[tuple[int, int, int]] = collections.deque()  # (t_mid, rtt, tc1 - t_mid)
        # each one's offset minus what the fit before it predicted (NaN: no fit yet), us
        self._surprise_us: collections.deque[float] = collections.deque()
        # fit state: offset(t) = a + b (t - t_ref); var(t) = var0 + var_b (t - t_bar)^2 + spread^2
        self._a = 0.0
        self._b = 0.0
        self._t_ref = 0
        self._t_bar = 0.0
        self._var0 = 0.0
        self._var_b = 0.0
        self._spread2 = 0.0
        self._consistent: bool | None = None
        self._inliers = 0
        self._newest_outlier = False
        self._min_rtt_ns: int | None = None
        self._have = False
        self.outliers = 0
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
        self._surprise_us.append((tc1_ns - t_mid - self._offset_at(t_mid)[0]) / 1e3 if self._have else math.nan)
        self._samples.append((t_mid, rtt, tc1_ns - t_mid))
        while self._samples[0][0] < t_mid - self.window_ns:
            self._samples.popleft()
            self._surprise_us.popleft()
        self._refit()
        self.outliers += self._newest_outlier
        self.samples_total += 1
        self.last_sample_ns = t_recv_ns
        off, unc = self._offset_at(t_mid)
        return messages.TimeSyncSample(t_mono_ns=t_mid, rtt_ns=rtt, tc1_ns=tc1_ns, offset_ns=int(round(off)),
                                       drift_ppm=self._b * 1e6, uncertainty_ns=int(round(unc)),
                                       used=not self._newest_outlier, reboot=reboot,
                                       spread_ns=int(round(math.sqrt(self._spread2))),
                                       consistent=self._consistent)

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

    @property
    def slow_link(self) -> bool:
        """The window holds >= SLOW_LINK_MIN_SAMPLES round trips and even the quickest took longer
        than SLOW_LINK_MIN_RTT_NS: a serial link at <= 115200 baud (see the module docstring)."""
        with self._lock:
            return (len(self._samples) >= SLOW_LINK_MIN_SAMPLES and self._min_rtt_ns is not None
                    and self._min_rtt_ns > SLOW_LINK_MIN_RTT_NS)

    def status(self) -> TimeSyncStatus:
        """The sync's state after the newest round trip (uncertainty at that round trip)."""
        with self._lock:
            have = self._have
            return TimeSyncStatus(
                synced=have,
                uncertainty_ns=int(round(self._offset_at(self._t_ref)[1])) if have else None,
                spread_ns=int(round(math.sqrt(self._spread2))) if have else None,
                consistent=self._consistent if have else None,
                min_rtt_ns=self._min_rtt_ns,
                samples=self._inliers, outliers=self.outliers, drift_ppm=self._b * 1e6)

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
        self._samples.clear()
        self._surprise_us.clear()
        self._have = False
        self._a = self._b = 0.0
        self._consistent = None
        self._inliers = 0
        self._min_rtt_ns = None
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
        var = self._var0 + self._var_b * float(t_ns - self._t_bar) ** 2 + self._spread2
        return off, math.sqrt(var)

    def _refit(self) -> None:
        """Fit the line to the window's round trips: outliers, consistency, line, spread (see the
        module docstring). Units for the solver: seconds and microseconds relative to the newest
        sample (so the drift comes out in ppm)."""
        raw = np.array(self._samples, dtype=np.int64)
        n = raw.shape[0]
        t_ref, off0 = int(raw[-1, 0]), int(raw[-1, 2])
        t = (raw[:, 0] - t_ref) / 1e9
        y = (raw[:, 2] - off0) / 1e3
        h = np.maximum(raw[:, 1], MIN_RTT_NS) / 2e3
        span_s = float(-t[0])
        a, b, s2, inlier = 0.0, self._b * 1e6, _prior_s2(), np.zeros(n, bool)
        if self._have:  # the previous line, moved to the new reference, is a good start
            a = (self._a + self._b * (t_ref - self._t_ref) - off0) / 1e3
            a, b, s2 = _robust_line(t, y, h, a, b, self._spread2 / 1e6, 1)
            inlier = _inliers(y - (a + b * t), h, s2)
        if 2 * np.count_nonzero(inlier) < n:
            # a fresh start, or the old line lost its majority (it began on an outlier): from the
            # median of the quicker half
            a = float(np.median((y - b * t)[h <= np.median(h)]))
            a, b, s2 = _robust_line(t, y, h, a, b, _prior_s2(), 3)
            inlier = _inliers(y - (a + b * t), h, s2)
        ti, hi_, lo, hi = t[inlier], h[inlier], y[inlier] - h[inlier], y[inlier] + h[inlier]
        drift_max = DRIFT_MAX_PPM if span_s >= MIN_DRIFT_SPAN_S else 0.0
        bins = np.floor(ti * 1e9 / self.bin_ns).astype(np.int64)
        b_env, b_lo, b_hi, width_us = _envelope_fit(*_bin_extremes(bins, ti, lo, hi), drift_max)
        consistent = width_us >= -CONSISTENT_TOL_NS / 1e3
        if consistent:
            b = b_env
            a = (float(np.max(lo - b * ti)) + float(np.min(hi - b * ti))) / 2.0
            s2 = _spread2(y[inlier] - (a + b * ti), hi_, True)
            if np.unique(bins).size < SPREAD_MIN_SECONDS:
                # agreeing for a few seconds says little: a clock's jitter comes in episodes seconds
                # long (SITL: none for 10-15 s, then 0.4-0.5 ms), so the evidence counts in seconds
                s2 = max(s2, (SPREAD_PRIOR_NS / 1e3) ** 2)
            t_c = float(ti.mean())
            # the true line lies inside the band: about uniform over its width at the centre; its
            # slope anywhere in [b_lo, b_hi], the slopes the bounds allow
            var0_us2 = (abs(width_us) + MIN_RTT_NS / 1e3) ** 2 / 12.0
            var_b = (b_hi - b_lo) ** 2 / 12.0 if drift_max else DRIFT_PRIOR_PPM ** 2
        else:
            a, b = _deadzone_fit(ti, lo, hi, a, b, s2)
            s2 = _spread2(y[inlier] - (a + b * ti), hi_, False, np.array(self._surprise_us)[inlier])
            t_c, var0_us2, var_b = _line_covariance(ti, hi_, s2)
        self._newest_outlier = not bool(inlier[-1])
        self._inliers = int(np.count_nonzero(inlier))
        self._min_rtt_ns = int(raw[:, 1].min())
        self._consistent = consistent if self._inliers >= CONSISTENT_MIN_SAMPLES else None
        self._spread2 = s2 * 1e6
        self._var0 = var0_us2 * 1e6
        self._var_b = var_b * 1e-12
        self._t_bar = t_ref + t_c * 1e9
        self._t_ref = t_ref
        self._a = off0 + a * 1e3
        self._b = b * 1e-6
        self._have = True


def _robust_line(t: np.ndarray, y: np.ndarray, h: np.ndarray, a: float, b: float, s2: float,
                 rounds: int) -> tuple[float, float, float]:
    """From a start (a, b, s2), `rounds` times: who is an inlier, the line through them (and, for
    the next round, the jitter around it)."""
    for k in range(rounds):
        inlier = _inliers(y - (a + b * t), h, s2)
        a, b = _deadzone_fit(t[inlier], y[inlier] - h[inlier], y[inlier] + h[inlier], a, b, s2)
        if k + 1 < rounds:
            s2 = _spread2(y[inlier] - (a + b * t[inlier]), h[inlier], False)
    return a, b, s2


def _prior_s2() -> float:
    return float(np.mean(_S2_GRID_US2))


def _inliers(d_us: np.ndarray, h_us: np.ndarray, s2: float) -> np.ndarray:
    """Round trips whose interval the line misses by at most OUTLIER_K spreads (and never less
    than OUTLIER_MIN_NS: a tight clock's spread would make any glitch an outlier, hiding that the
    round trips disagree). The newest alone is kept if nothing else is."""
    excess = np.abs(d_us - np.clip(d_us, -h_us, h_us))
    ok = excess <= max(OUTLIER_K * math.sqrt(s2), OUTLIER_MIN_NS / 1e3)
    if not ok.any():
        ok[-1] = True
    return ok


def _spread2(d_us: np.ndarray, h_us: np.ndarray, consistent: bool, surprise_us: np.ndarray | None = None) -> float:
    """The jitter's variance (us^2), from the quick round trips: their intervals are narrow, so
    they show the jitter itself. d_us: each inlier's midpoint offset minus the line; h_us: half
    its RTT.

    Quick: RTT within QUICK_RTT_SLACK_NS of the quickest (or QUICK_RTT_FACTOR times it, for slow
    links). Below SPREAD_MIN_SAMPLES of them the spread is at least SPREAD_PRIOR_NS: after n
    samples that showed no excursion, the chance that the next instant does is still 1/(n+2)
    (Laplace), below 5 % only from 19. Then, when they agree, the Gaussian fit
    (`_spread_posterior`). When they disagree, at least the 95 % prediction bound of the jitter,
    / 1.96, from the quickest (within QUICKEST_RTT_SLACK_NS, at least SPREAD_MIN_SAMPLES of them):
    the ceil(0.95 (n+1))-th smallest of sqrt(d^2 - h^2/3) (the midpoint's error less a uniform
    stamp's) covers a new sample with 95 % probability whatever the jitter's shape. SITL's is a
    baseline with excursions of +2-4 ms that no Gaussian fits, and shows best in the quickest round
    trips (a slow one's stamp may sit anywhere in it, and where depends on the clock's state)."""
    h_min = float(h_us.min())
    quick = h_us <= max(QUICK_RTT_FACTOR * h_min, h_min + QUICK_RTT_SLACK_NS / 2e3)
    n_quick = int(np.count_nonzero(quick))
    if n_quick > GAUSS_MAX_SAMPLES:  # the narrowest say the most; more only cost time
        quick = np.argpartition(h_us, GAUSS_MAX_SAMPLES - 1)[:GAUSS_MAX_SAMPLES]
    s2 = float(_spread_posterior(d_us[quick], h_us[quick]) @ _S2_GRID_US2)
    if n_quick < SPREAD_MIN_SAMPLES:
        return max(s2, (SPREAD_PRIOR_NS / 1e3) ** 2)
    if consistent:
        return s2
    n = max(SPREAD_MIN_SAMPLES,
            int(np.count_nonzero(h_us <= max(QUICK_RTT_FACTOR * h_min, h_min + QUICKEST_RTT_SLACK_NS / 2e3))))
    s2 = max(s2, _bound2(d_us, h_us, n))
    if surprise_us is not None:
        known = np.isfinite(surprise_us)
        if np.count_nonzero(known) >= n:
            s2 = max(s2, _bound2(surprise_us[known], h_us[known], n))
    return s2


def _bound2(d_us: np.ndarray, h_us: np.ndarray, n: int) -> float:
    """(The SPREAD_COVER prediction bound of the jitter / 1.96)^2 from the n quickest round trips."""
    quickest = np.argpartition(h_us, n - 1)[:n]
    e2 = np.maximum(0.0, d_us[quickest] ** 2 - h_us[quickest] ** 2 / 3.0)
    k = min(n, math.ceil(SPREAD_COVER * (n + 1)))
    return float(np.partition(e2, k - 1)[k - 1]) / _Z_COVER ** 2


def _spread_posterior(d_us: np.ndarray, h_us: np.ndarray) -> np.ndarray:
    """The posterior of a Gaussian jitter's sigma on _S_GRID_US (log-uniform prior). A round
    trip's density: the jitter convolved with a stamp uniform over its interval (d_us: midpoint
    offset minus the line, h_us: half its RTT). The likelihood is discounted for the line's two
    fitted parameters: a line through two samples says nothing about how they scatter."""
    n = d_us.size
    # P(jitter in [|d| - h, |d| + h]) (the Gaussian is symmetric), from the side where both tails are small
    m = np.abs(d_us)
    inv_s = 1.0 / _S_GRID_US[:, None]
    p_in = ndtr((h_us - m)[None, :] * inv_s) - ndtr((-h_us - m)[None, :] * inv_s)
    log_like = np.log(np.maximum(p_in, 1e-300)).sum(axis=1) * (max(0, n - 2) / n)
    post = np.exp(log_like - log_like.max())
    return post / post.sum()


def _deadzone_fit(t: np.ndarray, lo: np.ndarray, hi: np.ndarray, a: float, b: float, s2: float,
                  iterations: int = 12) -> tuple[float, float]:
    """The line a + b t minimizing sum(dist(line, [lo, hi])^2) / s2 + (b / JITTERY_DRIFT_PRIOR_PPM)^2:
    semi-smooth Newton (the loss is convex, piecewise quadratic; each step is exact for its set
    of violated bounds), halving a step that does not lower the loss."""
    inv_s2 = 1.0 / s2
    inv_pb = 1.0 / JITTERY_DRIFT_PRIOR_PPM ** 2

    def loss(a_: float, b_: float) -> tuple[float, np.ndarray]:
        f = a_ + b_ * t
        r = f - np.clip(f, lo, hi)
        return float(r @ r) * inv_s2 + b_ * b_ * inv_pb, r

    cur, r = loss(a, b)
    for _ in range(iterations):
        act = r != 0.0
        if not act.any():  # inside every interval: nothing to gain (the drift prior only breaks ties)
            break
        ta = t[act]
        n_a, st, stt = float(np.count_nonzero(act)), float(ta.sum()), float(ta @ ta)
        ga = float(r.sum()) * inv_s2
        gb = float(r @ t) * inv_s2 + b * inv_pb
        haa, hab, hbb = n_a * inv_s2 + 1e-12, st * inv_s2, stt * inv_s2 + inv_pb
        det = haa * hbb - hab * hab
        if det <= 0.0:
            break
        da, db = (hbb * ga - hab * gb) / det, (haa * gb - hab * ga) / det
        step = 1.0
        while step > 1e-3:
            new, r_new = loss(a - step * da, b - step * db)
            if new <= cur:
                break
            step /= 2
        else:
            break
        a, b = a - step * da, b - step * db
        done = cur - new <= 1e-9 * (1.0 + cur)
        cur, r = new, r_new
        if done:
            break
    return a, b


def _line_covariance(t: np.ndarray, h_us: np.ndarray, s2: float) -> tuple[float, float, float]:
    """(t_c, var of the offset at t_c, var of the slope) of a least-squares line through points
    worth 1 / (s2 + rtt^2 / 12) each (a stamp uniform in its interval plus the jitter: the
    censored interval tells at least this much), slope prior JITTERY_DRIFT_PRIOR_PPM."""
    w = 1.0 / (s2 + (2.0 * h_us) ** 2 / 12.0)
    sw = float(w.sum())
    t_c = float(w @ t) / sw
    stt = float(w @ (t - t_c) ** 2) + 1.0 / JITTERY_DRIFT_PRIOR_PPM ** 2
    return t_c, 1.0 / sw, 1.0 / stt


def _bin_extremes(bins: np.ndarray, t: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """Per bin, the tightest lower bound and the tightest upper bound (with their times): the
    only bounds that can matter to the envelope, and far fewer of them."""
    order = np.lexsort((-lo, bins))
    first = np.r_[True, bins[order][1:] != bins[order][:-1]]
    i_lo = order[first]
    order = np.lexsort((hi, bins))
    first = np.r_[True, bins[order][1:] != bins[order][:-1]]
    i_hi = order[first]
    return t[i_lo], lo[i_lo], t[i_hi], hi[i_hi]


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
