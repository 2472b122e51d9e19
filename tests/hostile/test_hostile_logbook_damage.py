"""Damaged logs are never reported whole: a real recorded segment (600 frames in 4 rotated files) is
damaged one way per test (a file emptied, truncated, a byte flipped inside a chunk or inside the
summary section, a listed file missing, an unlisted file added), and the real `aerodisp logs list`,
`logs info`, `logs verify`, `logs repair` and `process` run as processes on it. They must name the
damage with the lost span; process must count exactly the frames lost (independently: what mcap's own
reader finds in the chunks of the undamaged original) and warn; `info`'s repair advice must be what
`repair` then does, and afterwards info, verify and process must still say what was lost.
The official `mcap doctor` confirms each damaged file is damaged and each rebuilt one is sound."""

from __future__ import annotations

import json
import re
import shutil
import struct
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk

from aerodisp.config import LogbookConfig
from aerodisp.logbook.recorder import Recorder
from aerodisp.logbook.synth import Workload, feed_fast, session
from aerodisp.peertools import tools_dir

ROOT = Path(__file__).resolve().parents[2]
MCAP_CLI = tools_dir() / "mcap"
N_FRAMES = 600
N_STRAY = 120
CHUNK = 65_536
CFG = replace(LogbookConfig(), reserve_mb=0.0, full_frame_hz=0.0, full_depth_hz=0.0, chunk_size_bytes=CHUNK,
              rotate_max_bytes=16 * 1024 * 1024 + 2 * CHUNK + 2_500_000)  # rotates every ~2.5 MB
MEAS = "/aerodisp/measurement"


def _record(d: Path, n: int, t0_ns: int | None = None) -> Path:
    with Recorder(CFG, d, session()) as rec:
        feed_fast(rec, Workload(n_targets=2), n, t0_ns=t0_ns)
    (seg,) = [p for p in d.iterdir() if p.is_dir()]
    return seg


@pytest.fixture(scope="module")
def original(tmp_path_factory) -> Path:
    seg = _record(tmp_path_factory.mktemp("orig"), N_FRAMES)
    assert len(list(seg.glob("*.mcap"))) >= 3
    return seg


@pytest.fixture(scope="module")
def stray(tmp_path_factory, original) -> Path:
    """A file of another recording (120 frames, 2 s after the segment's), to be dropped into it unlisted.
    (Close in time: identification over a long span is slow, and not what this test is about.)"""
    t_end = max(f["t_last_ns"] for f in json.loads((original / "manifest.json").read_text())["files"])
    return next(_record(tmp_path_factory.mktemp("stray"), N_STRAY, t0_ns=t_end + 2 * 10**9).glob("*.mcap"))


def _chunks(f: Path) -> list[tuple[int, int, set[int]]]:
    """(offset, length, Measurement seqs) of every chunk, read with mcap's own reader and index."""
    with open(f, "rb") as fh:
        summary = make_reader(fh).get_summary()
        topics = {cid: ch.topic for cid, ch in summary.channels.items()}
        out = []
        for ci in summary.chunk_indexes:
            fh.seek(ci.chunk_start_offset)
            chunk = next(StreamReader(fh, skip_magic=True, emit_chunks=True).records)
            assert isinstance(chunk, Chunk)
            seqs = {json.loads(r.data)["seq"] for r in breakup_chunk(chunk)
                    if isinstance(r, Message) and topics[r.channel_id] == MEAS}
            out.append((ci.chunk_start_offset, ci.chunk_length, seqs))
    return out


def _seqs(f: Path) -> set[int]:
    return set().union(*(s for _, _, s in _chunks(f)))


def _aerodisp(*args: str) -> tuple[int, str, str]:
    r = subprocess.run([sys.executable, "-m", "aerodisp", *args], capture_output=True, text=True, timeout=300,
                       cwd=ROOT)
    return r.returncode, r.stdout, r.stderr


def _doctor(f: Path) -> int:
    if not MCAP_CLI.exists():
        pytest.skip(f"{MCAP_CLI} missing (the official mcap CLI)")
    return subprocess.run([str(MCAP_CLI), "doctor", str(f)], capture_output=True, text=True, timeout=120).returncode


def _flip(f: Path, at: int) -> None:
    data = bytearray(f.read_bytes())
    data[at] ^= 0x5A
    f.write_bytes(bytes(data))


def _list_line(logs: Path, seg: Path, *flags: str) -> tuple[str, str]:
    rc, out, err = _aerodisp("logs", "list", *flags, str(logs))
    assert rc == 0, err
    head, *rows = out.splitlines()
    (row,) = [r for r in rows if r.startswith(seg.name)]
    return head, row


def _process(seg: Path, out: Path) -> tuple[dict, str]:
    rc, stdout, err = _aerodisp("process", str(seg), "--no-plots", "--out", str(out))
    assert rc == 0, err
    res = json.loads((out / "results.json").read_text())
    return res, err


def _assert_coverage(res: dict, err: str, report: Path, expected: int, captured: int, name: str) -> None:
    cov = res["coverage"]
    assert (cov["expected_frames"], cov["captured_frames"]) == (expected, captured), cov
    for t in res["targets"]:
        for ax in t["axes"]:  # every target is locked with a value on every axis in every frame
            assert ax["coverage"] == pytest.approx(captured / expected, abs=1e-9), ax
    md = (report / "report.md").read_text()
    if captured < expected:
        assert any(w.startswith(f"{expected - captured} of {expected} frames") for w in res["warnings"]), res
        assert f"warning: {expected - captured} of {expected} frames" in err
    assert any(name in w for w in res["warnings"]), res["warnings"]
    assert f"warning: {res['warnings'][0]}"[:60] in err
    assert "**Warning:**" in md and name in md


def _advice(info_out: str) -> list[str]:
    return re.findall(r"repair: `(aerodisp logs repair [^`]+)`", info_out)


@pytest.fixture
def logs(tmp_path, original) -> tuple[Path, Path]:
    d = tmp_path / "logs"
    shutil.copytree(original.parent, d)
    return d, d / original.name


def _files(seg: Path) -> list[Path]:
    return sorted(seg.glob("part-*.mcap"))


def test_zero_length_file(logs, tmp_path):
    d, seg = logs
    f = _files(seg)[1]
    lost, size = _seqs(f), f.stat().st_size
    f.write_bytes(b"")
    assert _doctor(f) == 1
    _, row = _list_line(d, seg)
    assert row.split()[1] == "empty" and f"{f.name} empty: lost {size} bytes at offset 0" in row and "t=" in row, row
    assert "no gaps" not in row, row
    rc, out, _ = _aerodisp("logs", "info", str(seg))
    assert rc == 0 and f"{f.name}: EMPTY" in out and f"closed at {size} bytes" in out, out
    assert "repair cannot recover it" in out and not _advice(out), out
    rc, out, _ = _aerodisp("logs", "verify", str(seg))
    assert rc == 1 and f"{f}: EMPTY" in out, out
    res, err = _process(seg, tmp_path / "rep")
    _assert_coverage(res, err, tmp_path / "rep", N_FRAMES, N_FRAMES - len(lost), f"{f.name} empty")
    rc, out, _ = _aerodisp("logs", "repair", str(d))  # info said: cannot; repair says the same, and fails
    (line,) = out.splitlines()
    assert rc == 1 and line.startswith(f"{f}: cannot be repaired: empty (0 bytes), closed at {size} bytes"), out
    _, row2 = _list_line(d, seg)
    assert row2 == row  # nothing changed, nothing forgotten


def test_truncated_file(logs, tmp_path):
    d, seg = logs
    f = _files(seg)[-1]
    chunks = [c for c in _chunks(f) if c[2]]
    off, length, _ = chunks[-2]
    lost = set().union(*(s for o, _, s in _chunks(f) if o >= off))
    size = f.stat().st_size
    with open(f, "r+b") as fh:
        fh.truncate(off + length // 2)  # cut in the middle of a chunk
    assert _doctor(f) == 1
    _, row = _list_line(d, seg)
    assert row.split()[1] == "truncated" and f"{f.name} truncated: lost {size - off} bytes at offset {off}" in row, row
    assert re.search(r"t=\d+\.\d{3}\.\.\d+\.\d{3} s", row) and "no gaps" not in row, row
    rc, out, _ = _aerodisp("logs", "info", str(seg))
    assert rc == 0 and f"{f.name}: TRUNCATED" in out and f"torn end at byte {off}" in out, out
    assert f"the last {size - off - length // 2} bytes are gone" in out, out
    assert _advice(out) == [f"aerodisp logs repair {seg}"], out
    rc, out, _ = _aerodisp("logs", "verify", str(seg))
    assert rc == 1 and f"{f}: TRUNCATED" in out and f"torn end at byte {off}" in out, out
    res, err = _process(seg, tmp_path / "rep")
    _assert_coverage(res, err, tmp_path / "rep", N_FRAMES, N_FRAMES - len(lost), f"{f.name} truncated")
    assert res["coverage"]["edge_frames"] == len(lost)  # lost at the end of the span: counted from time

    rc, out, _ = _aerodisp("logs", "repair", str(seg))  # exactly what info advised
    (line,) = out.splitlines()
    assert rc == 0 and line.startswith(f"{f}: repaired: ") and f"torn tail at byte {off}" in line, out
    assert (seg / (f.name + ".partial")).exists() and _doctor(f) == 0
    with open(f, "rb") as fh:
        got = {json.loads(m.data)["seq"] for _s, ch, m in make_reader(fh).iter_messages() if ch.topic == MEAS}
    assert got == _seqs(f) and len(got) == len(set().union(*(s for o, _, s in chunks if o < off)))
    rc, out, _ = _aerodisp("logs", "info", str(seg))
    assert rc == 0 and f"{seg.name}: repaired" in out and not _advice(out), out
    assert f"before its repair: lost {size - off} bytes at offset {off}: torn end, t=" in out, out
    rc, out, _ = _aerodisp("logs", "verify", str(seg))
    assert rc == 0, out
    res2, err2 = _process(seg, tmp_path / "rep2")  # the loss is remembered after the repair
    _assert_coverage(res2, err2, tmp_path / "rep2", N_FRAMES, N_FRAMES - len(lost), "before its repair")
    rc, out, _ = _aerodisp("logs", "repair", str(seg))
    assert rc == 0 and out.strip() == "nothing to repair", out


def test_byte_flipped_inside_a_chunk(logs, tmp_path):
    d, seg = logs
    f = _files(seg)[0]
    chunks = [c for c in _chunks(f) if c[2]]
    off, length, lost = chunks[len(chunks) // 2]
    _flip(f, off + length // 2)
    assert _doctor(f) == 1
    head, row = _list_line(d, seg)  # the shallow list cannot see inside chunks, and says what it checked
    assert row.split()[1] == "complete" and "--deep reads every CRC" in head, (head, row)
    _, row = _list_line(d, seg, "--deep")
    assert row.split()[1] == "damaged" and f"{f.name} damaged: lost {length} bytes at offset {off}: " in row, row
    assert "no gaps" not in row, row
    assert re.search(r"t=\d+\.\d{3}\.\.\d+\.\d{3} s", row), row
    rc, out, _ = _aerodisp("logs", "info", str(seg))
    assert rc == 0 and not _advice(out), out  # shallow info advises nothing, as shallow repair will do nothing
    rc, out, _ = _aerodisp("logs", "repair", str(d))
    assert rc == 0 and out.strip() == "nothing to repair", out
    rc, out, _ = _aerodisp("logs", "info", "--deep", str(seg))
    assert rc == 0 and f"{f.name}: DAMAGED" in out and f"lost {length} bytes at offset {off}: " in out, out
    assert "crc32" in out and "differs from the manifest's" in out, out
    assert _advice(out) == [f"aerodisp logs repair --damaged {seg}"], out
    rc, out, _ = _aerodisp("logs", "verify", str(seg))
    assert rc == 1 and f"{f}: DAMAGED" in out and f"offset {off}" in out, out
    res, err = _process(seg, tmp_path / "rep")
    _assert_coverage(res, err, tmp_path / "rep", N_FRAMES, N_FRAMES - len(lost), f"offset {off}")
    assert res["coverage"]["seq_gap_frames"] == len(lost)

    rc, out, _ = _aerodisp("logs", "repair", "--damaged", str(seg))
    (line,) = out.splitlines()
    assert rc == 0 and line.startswith(f"{f}: repaired: ") and "1 damaged chunk(s) skipped" in line, out
    assert _doctor(f) == 0
    rc, out, _ = _aerodisp("logs", "info", "--deep", str(seg))
    assert rc == 0 and f"{seg.name}: repaired" in out and not _advice(out), out
    assert f"before its repair: lost {length} bytes at offset {off}" in out, out
    assert _aerodisp("logs", "verify", str(seg))[0] == 0
    res2, err2 = _process(seg, tmp_path / "rep2")
    _assert_coverage(res2, err2, tmp_path / "rep2", N_FRAMES, N_FRAMES - len(lost), "before its repair")


def test_byte_flipped_inside_the_summary(logs, tmp_path):
    d, seg = logs
    f = _files(seg)[0]
    footer_at = f.stat().st_size - 8 - 29  # footer record: opcode, length, summary_start u64, ...
    (summary_start,) = struct.unpack_from("<Q", f.read_bytes(), footer_at + 9)
    _flip(f, (summary_start + footer_at) // 2)
    _, row = _list_line(d, seg)  # the shallow checks see this one: the summary has a CRC
    assert row.split()[1] == "damaged" and f"{f.name} damaged" in row and "summary" in row, row
    rc, out, _ = _aerodisp("logs", "info", str(seg))
    assert rc == 0 and f"{f.name}: DAMAGED" in out and "summary section damaged (CRC mismatch)" in out, out
    assert _advice(out) == [f"aerodisp logs repair {seg}"], out
    rc, out, _ = _aerodisp("logs", "verify", str(seg))
    assert rc == 1 and f"{f}: DAMAGED" in out and "summary section damaged" in out, out
    res, err = _process(seg, tmp_path / "rep")  # no frame is lost: 100 %, and the damage still named
    _assert_coverage(res, err, tmp_path / "rep", N_FRAMES, N_FRAMES, "summary section damaged")

    rc, out, _ = _aerodisp("logs", "repair", str(seg))
    (line,) = out.splitlines()
    assert rc == 0 and line.startswith(f"{f}: repaired: ") and "damaged chunk" not in line, out
    assert _doctor(f) == 0
    rc, out, _ = _aerodisp("logs", "info", str(seg))
    assert rc == 0 and f"{seg.name}: repaired" in out and not _advice(out) and "DAMAGED" not in out, out
    assert _aerodisp("logs", "verify", str(seg))[0] == 0


def test_missing_listed_file(logs, tmp_path):
    d, seg = logs
    f = _files(seg)[1]
    lost, size = _seqs(f), f.stat().st_size
    f.unlink()
    _, row = _list_line(d, seg)
    assert row.split()[1] == "missing" and f"{f.name} missing: lost {size} bytes at offset 0: file missing, t=" in row
    assert "no gaps" not in row, row
    rc, out, _ = _aerodisp("logs", "info", str(seg))
    assert rc == 0 and f"{f.name}: MISSING" in out and "not on disk" in out and "repair cannot recover it" in out
    assert not _advice(out), out
    rc, out, _ = _aerodisp("logs", "verify", str(seg))
    assert rc == 1 and f"{f}: MISSING" in out, out
    res, err = _process(seg, tmp_path / "rep")
    _assert_coverage(res, err, tmp_path / "rep", N_FRAMES, N_FRAMES - len(lost), f"{f.name} missing")
    assert res["coverage"]["seq_gap_frames"] == len(lost)
    rc, out, _ = _aerodisp("logs", "repair", str(d))
    assert rc == 1 and out.startswith(f"{f}: cannot be repaired: listed in the manifest"), out
    m = json.loads((seg / "manifest.json").read_text())
    assert f.name in [e["name"] for e in m["files"]] and m["status"] == "complete"  # the loss stays on record


def test_extra_unlisted_file(logs, tmp_path, stray):
    d, seg = logs
    extra = seg / "stray.mcap"
    shutil.copy(stray, extra)
    _, row = _list_line(d, seg)
    assert row.split()[1] == "complete" and "stray.mcap not in the manifest" in row, row
    rc, out, _ = _aerodisp("logs", "info", str(seg))
    assert rc == 0 and "note: not listed in the manifest" in out and not _advice(out), out
    rc, out, _ = _aerodisp("logs", "verify", str(seg))
    assert rc == 0 and f"{extra}: OK" in out and "not listed in the manifest" in out, out
    res, err = _process(seg, tmp_path / "rep")  # its own recording: its frames count, its time is not the segment's
    _assert_coverage(res, err, tmp_path / "rep", N_FRAMES + N_STRAY, N_FRAMES + N_STRAY, "not listed")
    rc, out, _ = _aerodisp("logs", "repair", str(d))
    assert rc == 0 and out.strip() == "nothing to repair", out
