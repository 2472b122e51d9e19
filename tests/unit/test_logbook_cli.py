"""`aerodisp logs` on good and bad input: one-line errors for a missing path, an empty file and a
non-MCAP file; list/info/export on a real segment, the CSV read back by the analysis reader."""

from __future__ import annotations

from dataclasses import replace

import pytest

from aerodisp.analysis.series import read_csv
from aerodisp.cli import main
from aerodisp.config import LogbookConfig
from aerodisp.logbook.export import COLUMNS
from aerodisp.logbook.recorder import Recorder
from aerodisp.logbook.synth import Workload, feed_fast, session

N_FRAMES, N_TARGETS = 90, 3


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("logs")
    cfg = replace(LogbookConfig(), reserve_mb=0.0, full_frame_hz=0.0)
    with Recorder(cfg, d, session()) as rec:
        feed_fast(rec, Workload(n_targets=N_TARGETS), N_FRAMES)
    return d


@pytest.mark.parametrize("kind, expect", [
    ("missing", "no such file or directory"),
    ("empty", "empty file (0 bytes), not an MCAP log"),
    ("text", "not an MCAP file (bad magic"),
])
@pytest.mark.parametrize("action", ["info", "verify", "export"])
def test_bad_input_gives_one_line_naming_the_path(tmp_path, capsys, kind, expect, action):
    p = tmp_path / f"{kind}.mcap"
    if kind == "empty":
        p.write_bytes(b"")
    elif kind == "text":
        p.write_text("t_s,target\n1,2\n")
    assert main(["logs", action, str(p)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(p) in err and expect in err, err


def test_list_is_one_line_for_a_file(tmp_path, capsys, logs):
    f = next(logs.rglob("*.mcap"))
    assert main(["logs", "list", str(f)]) == 2
    assert "is a file" in capsys.readouterr().err


def test_list_info_verify_on_a_segment(capsys, logs):
    assert main(["logs", "list", str(logs)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 2 and "complete" in out[1] and "no gaps" in out[1], out
    seg = next(p for p in logs.iterdir() if p.is_dir())
    assert main(["logs", "info", str(seg)]) == 0
    counts = {ln.split()[0]: int(ln.split()[1]) for ln in capsys.readouterr().out.splitlines()
              if ln.strip().startswith("/")}
    assert counts["/aerodisp/measurement"] == N_FRAMES and counts["/session/info"] == 1
    assert counts["/camera/crops/rgb"] == counts["/camera/crops/depth"] == N_FRAMES
    assert counts["/mavlink/raw"] == 3 * N_FRAMES
    assert main(["logs", "verify", str(logs)]) == 0
    assert "OK" in capsys.readouterr().out


def test_export_csv_columns_rows_and_analysis_reads_it(tmp_path, capsys, logs):
    out = tmp_path / "m.csv"
    assert main(["logs", "export", str(logs), "-o", str(out)]) == 0
    assert f"exported {N_FRAMES * N_TARGETS} rows" in capsys.readouterr().err
    lines = out.read_text().splitlines()
    assert lines[0].split(",")[:6] == ["t_s", "target", "x_mm", "y_mm", "z_mm", "valid"]
    assert tuple(lines[0].split(",")) == COLUMNS
    assert len(lines) == 1 + N_FRAMES * N_TARGETS
    series = read_csv(out)
    assert sorted(series) == ["t0", "t1", "t2"]
    s = series["t1"]
    assert len(s.t_s) == N_FRAMES and abs(s.fs_hz - 60.0) < 0.01
    wl = Workload(n_targets=N_TARGETS)
    _, m = wl.frame(5, int(s.t_s[5] * 1e9))
    assert abs(s.xyz_mm[5, 0] - m.targets[1].x_mm) < 1e-6  # values survive the trip
