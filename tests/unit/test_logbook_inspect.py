"""logbook.inspect's states and plan, on real recordings: a manifest written before the optional
counts existed still loads; a live segment is "recording" and repair leaves it alone; the recorder's
own crash leftovers (an entry never completed, a file never created, a repair interrupted, a sealed
file) get the action repair then carries out, after which the file is whole."""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import replace
from pathlib import Path

import pytest
from mcap.reader import make_reader

from aerodisp.config import LogbookConfig
from aerodisp.logbook import inspect as ins
from aerodisp.logbook import manifest as mf
from aerodisp.logbook.mcapfile import seal_truncated
from aerodisp.logbook.recorder import Recorder
from aerodisp.logbook.repair import repair_path
from aerodisp.logbook.synth import Workload, feed_fast, session

CFG = replace(LogbookConfig(), reserve_mb=0.0, full_frame_hz=0.0, full_depth_hz=0.0, record_on_start=False)
OLD_MANIFEST_KEYS = {"name", "status", "reason_started", "reason_stopped", "start_t_mono_ns", "stop_t_mono_ns",
                     "start_utc", "stop_utc", "boot_id", "software_version", "files", "repair", "format"}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("rec")
    with Recorder(CFG, d, session()) as rec:
        rec.start_segment("t")
        feed_fast(rec, Workload(n_targets=1), 60)
        rec.stop_segment("t")
    return next(p for p in d.iterdir() if p.is_dir())


@pytest.fixture
def seg(tmp_path, recorded) -> Path:
    dst = tmp_path / "logs" / recorded.name
    shutil.copytree(recorded, dst)
    return dst


def _edit(seg: Path, **entry) -> None:
    m = json.loads((seg / "manifest.json").read_text())
    m["files"][0].update(entry)
    (seg / "manifest.json").write_text(json.dumps(m))


def test_a_manifest_from_before_the_counts_loads_and_reads_whole(seg):
    m = json.loads((seg / "manifest.json").read_text())
    (seg / "manifest.json").write_text(json.dumps({k: v for k, v in m.items() if k in OLD_MANIFEST_KEYS}))
    loaded = mf.load(seg)
    assert loaded.records_unwritable == {} and loaded.fields_nulled == {} and loaded.queue_dropped == {}
    si = ins.segment_info(seg, deep=True)
    assert si.status == "complete" and [f.state for f in si.files] == [ins.WHOLE] and si.notes == []


def test_a_live_segment_is_recording_and_repair_leaves_it_alone(tmp_path):
    with Recorder(CFG, tmp_path, session()) as rec:
        rec.start_segment("t")
        feed_fast(rec, Workload(n_targets=1), 30)
        seg = next(p for p in tmp_path.iterdir() if p.is_dir())
        f = seg / "part-000.mcap"
        si = ins.segment_info(seg)
        assert si.live and si.status == "recording" and si.files[0].state == ins.RECORDING
        assert si.files[0].action == ins.KEEP and not si.needs_repair
        before = f.stat().st_size
        out = repair_path(tmp_path, CFG.chunk_size_bytes, CFG.zstd_level)
        assert out.lines == [f"{seg.name}: being recorded (or repaired) by another process: left alone"]
        assert not (seg / "part-000.mcap.partial").exists() and f.stat().st_size >= before
        rec.stop_segment("t")
    si = ins.segment_info(seg)
    assert not si.live and si.status == "complete"


def _repair_then_whole(seg: Path, line_end: str) -> None:
    out = repair_path(seg, CFG.chunk_size_bytes, CFG.zstd_level)
    assert len(out.lines) == 1 and out.lines[0].endswith(line_end) and out.unresolved == 0, out
    si = ins.segment_info(seg, deep=True)
    assert [f.state for f in si.files] == [ins.WHOLE] and not si.needs_repair, si.files[0].problems
    assert repair_path(seg, CFG.chunk_size_bytes, CFG.zstd_level).lines == []


def test_an_entry_never_completed_is_refreshed(seg):
    e = mf.load(seg).files[0]
    _edit(seg, status="writing", size_bytes=None, crc32=None, messages=None)
    (fi,) = ins.segment_info(seg).files
    assert fi.state == ins.UNFINISHED and fi.action == ins.REFRESH, fi.problems
    assert "repair: `aerodisp logs repair" in ins.advice(fi, str(seg)) and "completes its manifest entry" in \
        ins.advice(fi, str(seg))
    _repair_then_whole(seg, "manifest entry completed (the file was whole)")
    e2 = mf.load(seg).files[0]
    assert (e2.status, e2.size_bytes, e2.crc32, e2.messages) == ("closed", e.size_bytes, e.crc32, e.messages)


def test_a_file_announced_but_never_created_is_forgotten(seg):
    m = mf.load(seg)
    m.files.append(mf.FileEntry("part-001.mcap"))
    mf.save(seg, m)
    fi = ins.segment_info(seg).files[1]
    assert fi.state == ins.UNFINISHED and fi.action == ins.FORGET and fi.lost == []
    out = repair_path(seg, CFG.chunk_size_bytes, CFG.zstd_level)
    assert out.lines == [f"{seg / 'part-001.mcap'}: removed from the manifest (announced, never created)"]
    assert [f.name for f in mf.load(seg).files] == ["part-000.mcap"]


def test_an_interrupted_repair_starts_again_from_the_kept_original(seg):
    f = seg / "part-000.mcap"
    os.replace(f, seg / "part-000.mcap.partial")
    (fi,) = ins.segment_info(seg).files
    assert fi.state == ins.UNFINISHED and fi.action == ins.REBUILD and "interrupted" in fi.problems[0]
    _repair_then_whole(seg, "original kept as part-000.mcap.partial")


def test_a_sealed_file_is_unfinished_and_rebuilt(seg):
    f = seg / "part-000.mcap"
    with open(f, "rb") as fh:
        cut = make_reader(fh).get_summary().chunk_indexes[3].chunk_start_offset  # a record boundary
    seal_truncated(f, cut)  # as the recorder leaves a file after a write error: cut back, sealed, no index
    _edit(seg, status="sealed", size_bytes=f.stat().st_size, crc32=None)
    (fi,) = ins.segment_info(seg).files
    assert fi.state == ins.UNFINISHED and fi.action == ins.REBUILD and fi.lost == [], fi.problems
    assert fi.problems == ["no index (sealed after a write error): readable, but slow for other tools"]
    out = repair_path(seg, CFG.chunk_size_bytes, CFG.zstd_level)
    assert out.lines[0].startswith(f"{f}: repaired: ") and mf.load(seg).status == "repaired"
