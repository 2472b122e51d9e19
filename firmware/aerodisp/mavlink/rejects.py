"""Counting what the payload refused from the link, and saying so without flooding the log.

A forged or broken sender can produce thousands of bad messages a second: one Event per message
would bury the log (and, through the downlink, the radio). `RejectTally` counts by reason; the first
refusal of a reason is reported at once (with the offending value), later ones only in a summary at
most every `period_s` that gives the running totals.
"""

from __future__ import annotations

import threading
from collections import Counter

from aerodisp.timebase import NS_PER_S

REPORT_PERIOD_S = 5.0


class RejectTally:
    def __init__(self, what: str, period_s: float = REPORT_PERIOD_S):
        self.what = what  # "rejected from the autopilot link", "camera: refused"
        self.period_ns = int(period_s * NS_PER_S)
        self.counts: Counter[str] = Counter()
        self._reported: Counter[str] = Counter()
        self._t_report_ns: int | None = None
        self._lock = threading.Lock()

    def count(self, reason: str, detail: str, t_ns: int) -> str | None:
        """Count one refusal; the text of an Event to log now, or None (the summary will say it)."""
        with self._lock:
            first = reason not in self.counts
            self.counts[reason] += 1
            if not first:
                return None
            self._reported[reason] = self.counts[reason]
            if self._t_report_ns is None:
                self._t_report_ns = t_ns
        return f"{self.what}: {reason}: {detail} (further ones counted, totals every {self.period_ns / NS_PER_S:.0f} s)"

    def due(self, t_ns: int) -> str | None:
        """The summary text, when there are refusals not yet reported and the period has passed."""
        with self._lock:
            if self.counts == self._reported:
                return None
            if self._t_report_ns is not None and t_ns - self._t_report_ns < self.period_ns:
                return None
            self._t_report_ns = t_ns
            self._reported = Counter(self.counts)
            totals = ", ".join(f"{k} {v}" for k, v in sorted(self.counts.items()))
            return f"{self.what}: totals {totals} ({sum(self.counts.values())} in all)"

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self.counts)


class RateLimit:
    """A token bucket: `per_s` sustained, `burst` at once."""

    def __init__(self, per_s: float, burst: int):
        self.per_s = per_s
        self.burst = float(burst)
        self._tokens = float(burst)
        self._t_ns: int | None = None

    def allow(self, t_ns: int) -> bool:
        if self._t_ns is not None and t_ns > self._t_ns:
            self._tokens = min(self.burst, self._tokens + (t_ns - self._t_ns) / NS_PER_S * self.per_s)
        if self._t_ns is None or t_ns > self._t_ns:
            self._t_ns = t_ns
        if self._tokens < 1.0:
            return False
        self._tokens -= 1.0
        return True
