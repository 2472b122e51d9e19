"""Host monotonic clock <-> autopilot boot clock (and UTC), from TIMESYNC round trips.

Model: t_boot = t_mono + offset(t_mono), offset(t) = a + b * (t - t_ref): a constant offset and a
linear drift b (the autopilot's crystal; drift_ppm = b * 1e6).

A round trip sent at host time t1, answered with the autopilot's boot time tc1, received at t2,
only tells that the autopilot stamped tc1 somewhere in [t1, t2]. ArduPilot answers from its main
loop, so replies wait 0-2.5 ms unevenly and the link adds its own delay: the midpoint is only
good for the quickest round trips. So the samples are binned in time (1 s), the minimum-RTT
sample of each bin is kept, and a line is fitted to those by weighted least squares, each weighted
by 12 / rtt^2 (the inverse variance of a stamp uniform inside its round trip), with a prior on the
drift (1 sigma = DRIFT_PRIOR_PPM) so that a few seconds of samples do not invent one. The stated
1-sigma uncertainty is the fit's standard error at the query time (growing away from the samples),
inflated by the residual scatter when that is larger than the round trips explain.

A reboot shows as the boot clock jumping back: a reply (or a message's time_boot_ms) more than
REBOOT_JUMP_NS earlier than the estimate predicts. Then every sample is dropped.
"""

from __future__ import annotations

import collections
import math
import statistics
import threading
from dataclasses import dataclass

import numpy as np

from aerodisp import messages

REBOOT_JUMP_NS = 1_000_000_000
DRIFT_PRIOR_PPM = 100.0  # 1-sigma of a crystal's drift: the slope's prior
MIN_RTT_NS = 20_000.0  # no round trip is trusted more than this


@dataclass(slots=True)
class _Sample:
    t_mid_ns: int
    rtt_ns: int
    off_ns: int  # tc1 - t_mid


class TimeSync:
    def __init__(self, window_s: float = 60.0, bin_s: float = 1.0, max_pending: int = 64):
        self.window_ns = int(window_s * 1e9)
        self.bin_ns = int(bin_s * 1e9)
        self._lock = threading.Lock()
        self._pending: collections.OrderedDict[int, None] = collections.OrderedDict()
        self._max_pending = max_pending
        self._samples: collections.deque[_Sample] = collections.deque()
        # fit state: offset(t) = a + b (t - t_ref); var(t) = k (1/sw + (t - t_bar)^2 / sxx)
        self._a = 0.0
        self._b = 0.0
        self._t_ref = 0
        self._t_bar = 0.0
        self._sw = 1.0
        self._sxx = 1.0
        self._k = 1.0
        self._have = False
        self._utc_minus_mono: collections.deque[int] = collections.deque(maxlen=33)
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
            t_mid = ts1_ns + rtt // 2
            reboot = self._jumped_back(tc1_ns, t_mid)
            if reboot:
                self._forget()
                self.reboots += 1
            s = _Sample(t_mid, rtt, tc1_ns - t_mid)
            self._samples.append(s)
            while self._samples and self._samples[0].t_mid_ns < t_mid - self.window_ns:
                self._samples.popleft()
            used = self._refit()
            self.samples_total += 1
            self.last_sample_ns = t_recv_ns
            off, unc = self._offset_at(t_mid)
            return messages.TimeSyncSample(t_mono_ns=t_mid, rtt_ns=rtt, tc1_ns=tc1_ns, offset_ns=int(round(off)),
                                           drift_ppm=self._b * 1e6, uncertainty_ns=int(round(unc)),
                                           used=s in used, reboot=reboot)

    def check_boot_ms(self, time_boot_ms: int, t_recv_ns: int) -> bool:
        """A message's time_boot_ms: True (and everything reset) if the boot clock went back."""
        with self._lock:
            if not self._jumped_back(time_boot_ms * 1_000_000, t_recv_ns):
                return False
            self._forget()
            self.reboots += 1
            return True

    def on_system_time(self, time_unix_usec: int, time_boot_ms: int, t_recv_ns: int) -> None:
        """SYSTEM_TIME: time_unix_usec is 0 until the autopilot has GPS time."""
        if time_unix_usec <= 0:
            return
        t_mono = self.to_mono_ns(time_boot_ms * 1_000_000)
        if t_mono is None:
            t_mono = t_recv_ns
        with self._lock:
            self._utc_minus_mono.append(time_unix_usec * 1000 - t_mono)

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
        with self._lock:
            if not self._utc_minus_mono:
                return None
            return t_mono_ns + int(statistics.median(self._utc_minus_mono))

    # ---------------------------------------------------------------- internals
    def _forget(self) -> None:
        self._samples.clear()
        self._have = False
        self._a = self._b = 0.0
        self._utc_minus_mono.clear()

    def _jumped_back(self, boot_ns: int, t_mono_ns: int) -> bool:
        if not self._have:
            return False
        predicted = t_mono_ns + self._offset_at(t_mono_ns)[0]
        return boot_ns < predicted - REBOOT_JUMP_NS

    def _offset_at(self, t_ns: int) -> tuple[float, float]:
        off = self._a + self._b * (t_ns - self._t_ref)
        var = self._k * (1.0 / self._sw + (t_ns - self._t_bar) ** 2 / self._sxx)
        return off, math.sqrt(var)

    def _refit(self) -> list[_Sample]:
        bins: dict[int, _Sample] = {}
        for s in self._samples:
            k = s.t_mid_ns // self.bin_ns
            best = bins.get(k)
            if best is None or s.rtt_ns < best.rtt_ns:
                bins[k] = s
        used = sorted(bins.values(), key=lambda s: s.t_mid_ns)
        if not used:
            self._have = False
            return used
        t_ref = used[-1].t_mid_ns
        off0 = used[-1].off_ns
        t = np.array([s.t_mid_ns - t_ref for s in used], dtype=np.float64)
        y = np.array([s.off_ns - off0 for s in used], dtype=np.float64)
        rtt = np.maximum(np.array([s.rtt_ns for s in used], dtype=np.float64), MIN_RTT_NS)
        w = 12.0 / rtt**2  # 1 / variance of a stamp uniform inside the round trip
        sw = float(w.sum())
        tb = float((w * t).sum() / sw)
        yb = float((w * y).sum() / sw)
        # drift: weighted least squares with a prior b ~ N(0, DRIFT_PRIOR_PPM): a few seconds of
        # samples cannot tell a drift from noise, a minute can
        sxx = float((w * (t - tb) ** 2).sum()) + 1.0 / (DRIFT_PRIOR_PPM * 1e-6) ** 2
        b = float((w * (t - tb) * (y - yb)).sum() / sxx)
        a = yb - b * tb
        chi2 = float((w * (y - (a + b * t)) ** 2).sum())
        n = len(used)
        self._k = max(1.0, chi2 / (n - 2)) if n > 2 else 1.0  # inflate when the scatter says so
        self._sw = sw
        self._sxx = sxx
        self._t_bar = t_ref + tb
        self._t_ref = t_ref
        self._a = off0 + a
        self._b = b
        self._have = True
        return used
