"""UTC from the autopilot's SYSTEM_TIME: one number, utc - host monotonic, robust to bad samples.

Each SYSTEM_TIME gives d = time_unix_usec - (host time of its time_boot_ms). The real ones agree to
about a millisecond; a forged or broken one can say anything inside the plausible window. So:

- An estimate exists only once MIN_AGREE samples agree within TOLERANCE_NS and span MIN_SPAN_NS of
  arrival time (several SYSTEM_TIMEs of one clock, not one burst). It is the median of the agreeing
  samples (the last KEEP).
- A sample within TOLERANCE_NS of the estimate joins it; any other is an outlier: rejected, counted,
  and kept as a candidate.
- The estimate moves (re-anchors) only when candidates form a new agreeing group the same way AND
  no sample has agreed with the old estimate since that group began: a real clock step (GPS time
  found after a reboot) re-anchors within seconds; a handful of inconsistent samples between the
  real ones cannot, because the real ones keep agreeing.
"""

from __future__ import annotations

import collections
import statistics
import threading

TOLERANCE_NS = 50_000_000
MIN_AGREE = 3
MIN_SPAN_NS = 1_500_000_000  # three samples of a 1 Hz stream, with jitter
KEEP = 33
MAX_CANDIDATES = 32
CANDIDATE_AGE_NS = 60_000_000_000

ACCEPTED, PENDING, OUTLIER, ANCHORED, REANCHORED = "accepted", "pending", "outlier", "anchored", "reanchored"


class UtcEstimate:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._agreeing: collections.deque[tuple[int, bool]] = collections.deque(maxlen=KEEP)  # (d, precise)
        self._candidates: collections.deque[tuple[int, int, bool]] = collections.deque(maxlen=MAX_CANDIDATES)
        self._estimate: int | None = None
        self._t_last_agree_ns: int | None = None
        self.outliers = 0
        self.anchors = 0

    def add(self, utc_minus_mono_ns: int, t_recv_ns: int, precise: bool = True) -> str:
        """One SYSTEM_TIME sample; returns what became of it (ACCEPTED ... REANCHORED). `precise`:
        its host time came from the time sync (else from its arrival: late by the link's delay,
        tens of ms on a busy host); once precise samples agree, the estimate is theirs alone."""
        d = int(utc_minus_mono_ns)
        with self._lock:
            est = self._estimate
            if est is not None and abs(d - est) <= TOLERANCE_NS:
                self._agreeing.append((d, precise))
                self._estimate = _median(self._agreeing)
                self._t_last_agree_ns = t_recv_ns
                return ACCEPTED
            self._candidates.append((t_recv_ns, d, precise))
            while self._candidates and t_recv_ns - self._candidates[0][0] > CANDIDATE_AGE_NS:
                self._candidates.popleft()
            group = self._group()
            if group is None:
                if est is None:
                    return PENDING
                self.outliers += 1
                return OUTLIER
            self._agreeing = collections.deque(((x, p) for _, x, p in group), maxlen=KEEP)
            self._estimate = _median(self._agreeing)
            self._candidates = collections.deque((c for c in self._candidates if c not in group),
                                                 maxlen=MAX_CANDIDATES)
            self._t_last_agree_ns = t_recv_ns
            self.anchors += 1
            return ANCHORED if est is None else REANCHORED

    def _group(self) -> list[tuple[int, int, bool]] | None:
        """The largest group of candidates within TOLERANCE_NS of one of them, if it may anchor."""
        best: list[tuple[int, int, bool]] = []
        for _, d, _ in self._candidates:
            g = [c for c in self._candidates if abs(c[1] - d) <= TOLERANCE_NS]
            if len(g) >= len(best):
                best = g
        if len(best) < MIN_AGREE:
            return None
        t_first, t_last = min(c[0] for c in best), max(c[0] for c in best)
        if t_last - t_first < MIN_SPAN_NS:
            return None
        if self._t_last_agree_ns is not None and self._estimate is not None and self._t_last_agree_ns >= t_first:
            return None  # the old estimate still had support while this group formed
        return best

    def value(self) -> int | None:
        """utc - host monotonic (ns), or None while no estimate holds."""
        with self._lock:
            return self._estimate

    def clear(self) -> None:
        with self._lock:
            self._agreeing.clear()
            self._candidates.clear()
            self._estimate = None
            self._t_last_agree_ns = None


def _median(agreeing) -> int:
    """The median of the precise samples when there are any, else of all."""
    precise = [d for d, p in agreeing if p]
    return int(statistics.median_low(precise or [d for d, _ in agreeing]))
