"""A record with a value the log's JSON cannot hold is never dropped: forged SYSTEM_TIME puts
telemetry.utc_ns at 2**70 on 15 s of Measurements (900 frames), and 60 others carry an object in
board_reproj_px. Every one of those records reaches the log, that field null and the rest intact;
one Event per field names it (not one per record); the manifest counts them; a record with no valid log
time at all is counted as not written. Read back with mcap's own reader (every seq once) and checked
with the official `mcap doctor`; `logs list/info/verify` and `process` (as processes) report the
counts. The repeat of a field's Event is rate-limited, not per record."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
from mcap.reader import make_reader

from aerodisp import messages
from aerodisp.config import LogbookConfig
from aerodisp.logbook import recorder as recorder_mod
from aerodisp.logbook.recorder import Recorder
from aerodisp.logbook.synth import Workload, feed, feed_fast, session
from aerodisp.peertools import tools_dir

ROOT = Path(__file__).resolve().parents[2]
MCAP_CLI = tools_dir() / "mcap"
N = 1200  # 20 s at 60 Hz
FORGED_UTC = range(300, 1200)  # the last 15 s
WITH_OBJECT = range(600, 660)
UTC0_NS = 1_700_000_000_000_000_000
CFG = replace(LogbookConfig(), reserve_mb=0.0, full_frame_hz=0.0, full_depth_hz=0.0, record_on_start=False)


class NotJson:
    """An object orjson has no encoding for."""


class ForgedWorkload(Workload):
    def frame(self, seq: int, t_ns: int):
        frame, m = super().frame(seq, t_ns)
        m.telemetry.utc_ns = 2**70 if seq in FORGED_UTC else UTC0_NS + t_ns
        if seq in WITH_OBJECT:
            m.board_reproj_px = NotJson()
        return frame, m


def _bus_recorder(d: Path, cfg=CFG) -> tuple[Recorder, list[messages.Event]]:
    """Wired as the supervisor wires it: events go to the ground and come back through put()."""
    seen: list[messages.Event] = []
    box: dict = {}

    def bus(ev: messages.Event) -> None:
        seen.append(ev)
        box["rec"].put(ev)

    box["rec"] = rec = Recorder(cfg, d, session(), on_event=bus)
    return rec, seen


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    d = tmp_path_factory.mktemp("logs")
    rec, seen = _bus_recorder(d)
    with rec:
        assert rec.start_segment("test")[0]
        feed_fast(rec, ForgedWorkload(n_targets=3), N)
        assert rec.put(messages.Measurement(t_mono_ns=2**64, seq=N))  # no valid log time: cannot be placed
        rec.stop_segment("test")
        stats = rec.stats()
    (seg,) = [p for p in d.iterdir() if p.is_dir()]
    return d, seg, seen, stats


def _read(seg: Path):
    """Every message of the segment by mcap's own (indexed) reader: (topic, decoded JSON or None)."""
    out = []
    for f in sorted(seg.glob("*.mcap")):
        with open(f, "rb") as fh:
            for _s, ch, m in make_reader(fh).iter_messages(log_time_order=False):
                out.append((ch.topic, json.loads(m.data) if ch.message_encoding == "json" else None))
    return out


def test_every_record_is_logged_with_the_bad_field_null(recorded):
    _d, seg, _seen, stats = recorded
    msgs = _read(seg)
    meas = [m for t, m in msgs if t == "/aerodisp/measurement"]
    by_seq = {m["seq"]: m for m in meas}
    assert len(meas) == N and sorted(by_seq) == list(range(N))  # every frame once, none dropped
    wl = Workload(n_targets=3)
    for seq, m in by_seq.items():
        tel = m["telemetry"]
        assert tel["utc_ns"] == (None if seq in FORGED_UTC else UTC0_NS + m["t_mono_ns"]), (seq, tel)
        assert tel["t_boot_ns"] == m["t_mono_ns"] + 5 * 10**9 and tel["q_wxyz"] == [0.999, 0.01, -0.02, 0.03]
        assert m["board_reproj_px"] == (None if seq in WITH_OBJECT else 0.21), seq
        _, want = wl.frame(seq, m["t_mono_ns"])
        assert [t["x_mm"] for t in m["targets"]] == [t.x_mm for t in want.targets]  # the rest is intact
    crops = sum(1 for t, _ in msgs if t == "/camera/crops/rgb")
    assert crops == N  # crops went on being recorded, and so did their measurements
    assert stats["fields_nulled"] == len(FORGED_UTC) + len(WITH_OBJECT) and stats["records_unwritable"] == 1
    assert stats["errors"] == 0 and stats["dropped"] == 0


def test_one_event_per_field_and_counts_in_the_manifest(recorded):
    _d, seg, seen, _stats = recorded
    logged = [m["text"] for t, m in _read(seg) if t == "/events"]
    for texts in (logged, [e.text for e in seen]):  # in the log, and as told to the ground: once each
        utc = [t for t in texts if "Measurement.telemetry.utc_ns" in t]
        obj = [t for t in texts if "Measurement.board_reproj_px" in t]
        unw = [t for t in texts if "a Measurement record cannot be written" in t]
        assert len(utc) == 1 and "Integer exceeds 64-bit range" in utc[0] and "logged as null" in utc[0], texts
        assert len(obj) == 1 and "NotJson" in obj[0], texts
        assert len(unw) == 1 and f"t_mono_ns {2**64}" in unw[0], texts
    assert sum(e.severity == messages.SEV_WARNING for e in seen if "logbook:" in e.text) == 3
    m = json.loads((seg / "manifest.json").read_text())
    assert m["fields_nulled"] == {"Measurement.telemetry.utc_ns": len(FORGED_UTC),
                                  "Measurement.board_reproj_px": len(WITH_OBJECT)}
    assert m["records_unwritable"] == {"Measurement": 1} and m["status"] == "complete"


def test_mcap_doctor_finds_the_file_sound(recorded):
    if not MCAP_CLI.exists():
        pytest.skip(f"{MCAP_CLI} missing (the official mcap CLI)")
    _d, seg, _seen, _stats = recorded
    for f in sorted(seg.glob("*.mcap")):
        r = subprocess.run([str(MCAP_CLI), "doctor", str(f)], capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stdout + r.stderr


def _aerodisp(*args: str) -> tuple[int, str, str]:
    r = subprocess.run([sys.executable, "-m", "aerodisp", *args], capture_output=True, text=True, timeout=300,
                       cwd=ROOT)
    return r.returncode, r.stdout, r.stderr


def test_list_info_verify_and_process_report_it(recorded, tmp_path):
    d, seg, _seen, _stats = recorded
    rc, out, err = _aerodisp("logs", "list", str(d))
    row = out.splitlines()[1]
    assert rc == 0 and "1 Measurement record(s) not written" in row, out + err
    assert f"Measurement.telemetry.utc_ns null in {len(FORGED_UTC)} record(s)" in row, row
    rc, out, _ = _aerodisp("logs", "info", str(seg))
    assert rc == 0 and "note: 1 Measurement record(s) could not be written at all" in out, out
    assert f"note: Measurement.board_reproj_px was logged as null in {len(WITH_OBJECT)} record(s)" in out, out
    rc, out, _ = _aerodisp("logs", "verify", str(seg))
    assert rc == 0 and "OK" in out and "could not be written at all" in out, out  # the files are whole
    rc, out, err = _aerodisp("process", str(seg), "--no-plots", "--out", str(tmp_path / "rep"))
    assert rc == 0, err
    res = json.loads((tmp_path / "rep" / "results.json").read_text())
    assert (res["coverage"]["expected_frames"], res["coverage"]["captured_frames"]) == (N, N)
    joined = "\n".join(res["warnings"])
    assert "1 Measurement record(s) could not be written at all" in joined, joined
    assert f"Measurement.telemetry.utc_ns was logged as null in {len(FORGED_UTC)} record(s)" in joined
    assert "warning:" in err and "Measurement.telemetry.utc_ns" in err


def test_a_field_that_keeps_failing_is_told_again_at_most_once_a_period(tmp_path, monkeypatch):
    """The repeat is per period on the writer's clock, with how many more records had the field nulled."""
    monkeypatch.setattr(recorder_mod, "_REPEAT_S", 0.3)
    rec, seen = _bus_recorder(tmp_path, replace(CFG, flush_interval_s=0.1))

    class AllForged(Workload):
        def frame(self, seq, t_ns):
            frame, m = super().frame(seq, t_ns)
            m.telemetry.utc_ns = 2**70
            return frame, m

    with rec:
        rec.start_segment("test")
        t0 = time.monotonic()
        n = feed(rec, AllForged(n_targets=1), 1.5)
        rec.stop_segment("test")
        elapsed = time.monotonic() - t0
    texts = [e.text for e in seen if "Measurement.telemetry.utc_ns" in e.text]
    assert 2 <= len(texts) <= 1 + elapsed / 0.3 + 1, (len(texts), elapsed)  # not one per record (n of them)
    more = [int(re.search(r": (\d+) more in the last", t).group(1)) for t in texts[1:]]
    total = json.loads(next(tmp_path.glob("*/manifest.json")).read_text())["fields_nulled"]
    assert total == {"Measurement.telemetry.utc_ns": n} and 1 + sum(more) <= n
