"""analysis.coverage: the frames expected over a segment's span, counted from frame sequence numbers,
from time where seq restarts or stalls, widened to data lost at the ends, with the camera's drop
counters as a floor; and what the warnings say."""

from __future__ import annotations

import pytest

from aerodisp.analysis.coverage import Frames, count

P = 16_666_667  # 60 Hz frame period, ns
T0 = 10**12


def _frames(seqs, t0=T0, seq0=0):
    return [(t0 + (s - seq0) * P, s) for s in seqs]


def test_all_frames_present_is_full_coverage_without_warnings():
    c = count([Frames("a", _frames(range(600)))])
    assert (c.expected_frames, c.captured_frames, c.missing_frames) == (600, 600, 0)
    assert c.fraction == 1.0 and c.warnings == [] and c.period_s == pytest.approx(P / 1e9)


def test_sequence_gaps_are_missing_frames():
    seqs = [s for s in range(600) if not 100 <= s < 130 and s != 400]
    c = count([Frames("a", _frames(seqs))])
    assert (c.expected_frames, c.captured_frames, c.seq_gap_frames) == (600, 569, 31)
    assert c.of(569) == pytest.approx(569 / 600)
    assert c.warnings[0].startswith("31 of 600 frames (5.2%) have no measurement record: 31 in gaps")


def test_a_camera_restart_counts_the_pause_by_time():
    first = _frames(range(300))
    second = _frames(range(0, 300), t0=T0 + 300 * P + 60 * P)  # seq restarts at 0 after one second lost
    c = count([Frames("a", first + second)])
    assert c.captured_frames == 600 and c.expected_frames == 600 + 60


def test_a_stall_with_seq_plus_one_still_counts_the_time():
    fr = _frames(range(100)) + [(T0 + 100 * P + 120 * P, 100)]  # next frame 2 s later, seq only +1
    c = count([Frames("a", fr)])
    assert c.expected_frames == 100 + 121 and c.captured_frames == 101


def test_lost_data_at_the_ends_widens_the_span():
    fr = _frames(range(60, 540))
    lost = [(T0, T0 + 59 * P), (T0 + 540 * P, T0 + 599 * P)]  # a lost first chunk, a truncated tail
    c = count([Frames("a", fr, lost=lost, problems=["part-000.mcap damaged: lost ..."])])
    assert (c.expected_frames, c.edge_frames, c.seq_gap_frames) == (600, 120, 0)
    assert "a: part-000.mcap damaged: lost ..." in c.warnings
    inside = count([Frames("a", _frames([s for s in range(600) if s != 300]), lost=[(T0 + 300 * P, T0 + 300 * P)])])
    assert inside.expected_frames == 600 and inside.edge_frames == 0  # inside the span: seq counts it once


def test_health_drop_counters_are_a_floor():
    fr = [(T0 + i * P, None) for i in range(100)]  # a source without sequence numbers: by time, 100
    health = [(T0, 7), (T0 + 50 * P, 12), (T0 + 99 * P, 3)]  # +5, then a restart with 3 more
    c = count([Frames("a", fr, health=health)])
    assert c.camera_drops == 8 and c.expected_frames == 108


def test_duplicates_count_once_and_segments_do_not_share_a_span():
    a = _frames(range(100))
    b = _frames(range(100), t0=T0 + 10**12)  # another segment, 1000 s later: not part of a's span
    c = count([Frames("a", a + a[:10]), Frames("b", b)])
    assert (c.expected_frames, c.captured_frames, c.duplicates) == (200, 200, 10)
    assert any("10 Measurement records read twice" in w for w in c.warnings)


def test_a_segment_with_no_frame_left_counts_its_lost_span():
    a = Frames("a", _frames(range(100)))
    gone = Frames("b", [], lost=[(T0 + 10**12, T0 + 10**12 + 99 * P)])
    unknown = Frames("c", [], lost=[(None, None)])
    c = count([a, gone, unknown])
    assert (c.expected_frames, c.captured_frames) == (200, 100)
    assert any("1 lost span(s) of unknown time" in w for w in c.warnings)
