"""Coverage: how much of a recording has a valid measurement. This is the one definition; `aerodisp
process` prints it and writes it to results.json and the report, and anything else that reports a
coverage uses this module.

    coverage = frames with a valid measurement / frames the camera delivered, or should have
               delivered, over the span

per target and axis; a frame has a valid measurement of an axis when its Measurement record is in the
log and gives the target a value on that axis (not None).

The span is each recording segment's (a standalone file, or a CSV, is its own): from its first frame
to its last, widened to any data known lost at either end (a lost chunk, a truncated tail, a missing
or emptied file: time spans from the scanner and the manifest). Between two consecutive frames read,
the frames expected are their sequence-number step (a gap in seq is frames the camera dropped or the
log lost), or the time between them in frame periods (median period of the segment) where that is
more (a stall) or where seq does not count (it restarts with the camera); over the widened ends, their
time in frame periods. Health records' camera drop counters are a floor: never fewer frames expected
than those read plus those the camera reported dropped over the span. Time between segments (not
recording) is outside every span.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

DEFINITION = ("coverage = frames with a valid measurement / frames the camera delivered or should have "
              "delivered over the span (per segment: first to last frame, widened to data known lost at "
              "its ends; counted by frame sequence number, by time where seq restarts or stalls, Health "
              "drop counters as a floor)")


@dataclass
class Frames:
    """What one segment (or file, or CSV) says about its frames."""

    name: str
    frames: list[tuple[int, int | None]] = field(default_factory=list)  # (t_mono_ns, seq), one per record read
    lost: list[tuple[int | None, int | None]] = field(default_factory=list)  # time spans known lost
    health: list[tuple[int, int]] = field(default_factory=list)  # (t_mono_ns, drops) of each Health record
    problems: list[str] = field(default_factory=list)  # damage and losses, one line each (become warnings)


@dataclass
class Coverage:
    expected_frames: int = 0
    captured_frames: int = 0  # distinct Measurement records read
    seq_gap_frames: int = 0  # missing between two frames read
    edge_frames: int = 0  # missing in data lost beyond the first or last frame read
    camera_drops: int = 0  # what Health records say the camera dropped over the spans
    duplicates: int = 0  # records read twice (a chunk stored twice): counted once
    period_s: float | None = None
    warnings: list[str] = field(default_factory=list)
    definition: str = DEFINITION

    @property
    def missing_frames(self) -> int:
        return self.expected_frames - self.captured_frames

    @property
    def fraction(self) -> float:
        """Frames with a Measurement record, of those expected (an upper bound of every axis' coverage)."""
        return self.captured_frames / self.expected_frames if self.expected_frames else 0.0

    def of(self, valid_samples: int) -> float:
        """Coverage of one target's axis with this many valid samples."""
        return valid_samples / self.expected_frames if self.expected_frames else 0.0

    def to_dict(self) -> dict:
        return {"definition": self.definition, "expected_frames": self.expected_frames,
                "captured_frames": self.captured_frames, "missing_frames": self.missing_frames,
                "records_fraction": round(self.fraction, 6), "seq_gap_frames": self.seq_gap_frames,
                "edge_frames": self.edge_frames, "camera_drops": self.camera_drops, "duplicates": self.duplicates,
                "period_s": self.period_s, "warnings": list(self.warnings)}


def _period_ns(groups: list[list[tuple[int, int | None]]]) -> float | None:
    """Median frame period over every segment: time per sequence step where seq counts, else per frame."""
    per_step, per_frame = [], []
    for fr in groups:
        for (t0, s0), (t1, s1) in zip(fr, fr[1:], strict=False):
            if t1 <= t0:
                continue
            per_frame.append(t1 - t0)
            if s0 is not None and s1 is not None and s1 > s0:
                per_step.append((t1 - t0) / (s1 - s0))
    vals = per_step or per_frame
    return float(np.median(vals)) if vals else None


def _drops(health: list[tuple[int, int]]) -> int:
    """Camera drops over the span from the Health counters (cumulative; a fall is a restart)."""
    out = 0
    hs = sorted(health)
    for (_, d0), (_, d1) in zip(hs, hs[1:], strict=False):
        out += d1 - d0 if d1 >= d0 else d1
    return out


def count(groups: list[Frames]) -> Coverage:
    cov = Coverage()
    uniq = []
    for g in groups:
        fr = sorted(set(g.frames))
        cov.duplicates += len(g.frames) - len(fr)
        uniq.append(fr)
    period = _period_ns(uniq)
    cov.period_s = period / 1e9 if period else None
    unknown_lost = 0
    for g, fr in zip(groups, uniq, strict=True):
        drops = _drops(g.health)
        cov.camera_drops += drops
        known = [(a, b) for a, b in g.lost if a is not None and b is not None and b >= a]
        unknown_lost += len(g.lost) - len(known)
        if not fr:
            edge = sum(round((b - a) / period) + 1 for a, b in known) if period else 0
            cov.edge_frames += edge
            cov.expected_frames += max(edge, drops)
            continue
        steps = 1
        for (t0, s0), (t1, s1) in zip(fr, fr[1:], strict=False):
            by_time = round((t1 - t0) / period) if period else 1
            by_seq = s1 - s0 if s0 is not None and s1 is not None and s1 > s0 else 0
            steps += max(1, by_seq, by_time)
        first, last = fr[0][0], fr[-1][0]
        start = min([first, *(a for a, _ in known)])
        end = max([last, *(b for _, b in known)])
        edge = round((first - start) / period) + round((end - last) / period) if period else 0
        cov.seq_gap_frames += steps - len(fr)
        cov.edge_frames += edge
        cov.captured_frames += len(fr)
        cov.expected_frames += max(steps + edge, len(fr) + drops)
    _warn(cov, groups, unknown_lost)
    return cov


def _warn(cov: Coverage, groups: list[Frames], unknown_lost: int) -> None:
    w = cov.warnings
    if cov.missing_frames > 0:
        share = cov.missing_frames / cov.expected_frames
        w.append(f"{cov.missing_frames} of {cov.expected_frames} frames ({share:.1%}) have no measurement record: "
                 f"{cov.seq_gap_frames} in gaps of the frame sequence, {cov.edge_frames} in data lost at the ends "
                 f"of a segment (from time), camera-reported drops {cov.camera_drops}")
    if cov.duplicates:
        w.append(f"{cov.duplicates} Measurement records read twice (a chunk stored twice?): counted once")
    if unknown_lost:
        w.append(f"{unknown_lost} lost span(s) of unknown time: frames lost inside a segment's span are counted "
                 "by sequence number, at its ends they cannot be")
    for g in groups:
        w.extend(f"{g.name}: {p}" for p in g.problems)
