"""`aerodisp process`: identification on known signals, report files, and one-line errors."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from aerodisp.analysis.report import analyse
from aerodisp.analysis.series import Series, SeriesError, load

FS_HZ = 60.0


def _decays(t, f_hz, zeta, amp, period_s, start_s):
    wn = 2 * np.pi * f_hz / np.sqrt(1 - zeta ** 2)
    y = np.zeros_like(t)
    for t0 in np.arange(start_s, t[-1], period_s):
        tt = t - t0
        on = (tt >= 0) & (tt < period_s)
        y[on] = amp * np.exp(-zeta * wn * tt[on]) * np.cos(2 * np.pi * f_hz * tt[on])
    return y


def _series(seed=3):
    rng = np.random.default_rng(seed)
    t = np.arange(0, 30, 1 / FS_HZ)
    x = 35.6 * np.sin(2 * np.pi * 0.504 * t) + rng.normal(0, 0.3, t.size)
    y = 15.7 * np.sin(2 * np.pi * 1.007 * t + 0.7) + rng.normal(0, 0.3, t.size)
    z = _decays(t, 4.673, 0.0928, 10.0, 6.0, 1.0) + rng.normal(0, 0.1, t.size)
    xyz = np.column_stack([x, y, z])
    xyz[300:360, :2] = np.nan  # a 1 s loss of lock
    truth = np.column_stack([35.6 * np.sin(2 * np.pi * 0.504 * t), 15.7 * np.sin(2 * np.pi * 1.007 * t + 0.7),
                             _decays(t, 4.673, 0.0928, 10.0, 6.0, 1.0)])
    return Series("tip", t, xyz, truth)


def test_identifies_sines_and_free_decay():
    r = analyse(_series())
    x, y, z = r.axes
    assert x.kind == "sine" and abs(x.freq_hz / 0.504 - 1) < 0.005 and abs(x.amp_mm - 35.6) < 0.3
    assert y.kind == "sine" and abs(y.freq_hz / 1.007 - 1) < 0.005 and abs(y.amp_mm - 15.7) < 0.3
    assert z.kind == "decay" and z.bursts >= 4
    assert abs(z.freq_hz / 4.673 - 1) < 0.01, z
    assert abs(z.damping / 0.0928 - 1) < 0.10, z  # SHM accepts 10-15 %
    assert x.coverage == pytest.approx(1 - 60 / 1800, abs=1e-6)
    assert 0.2 < x.rmse_mm < 0.4 and 0.05 < z.rmse_mm < 0.15


def test_process_cli_on_csv(tmp_path):
    s = _series()
    path = tmp_path / "displacements.csv"
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "target", "x_mm", "y_mm", "z_mm", "valid"])
        for i, t in enumerate(s.t_s):
            cells = ["" if not np.isfinite(v) else f"{v:.3f}" for v in s.xyz_mm[i]]
            w.writerow([f"{1000 + t:.6f}", "tip", *cells, int(all(cells))])
    assert len(load(path)["tip"].t_s) == len(s.t_s)
    out = tmp_path / "rep"
    r = subprocess.run([sys.executable, "-m", "aerodisp", "process", str(path), "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    res = json.loads((out / "results.json").read_text())
    z = res["targets"][0]["axes"][2]
    assert z["kind"] == "decay" and abs(z["freq_hz"] / 4.673 - 1) < 0.01
    for name in ("report.md", "report.html", "tip_displacement.png", "tip_psd.png"):
        assert (out / name).stat().st_size > 500, name
    assert "data:image/png;base64," in (out / "report.html").read_text()


@pytest.mark.parametrize(("content", "expect"), [
    ("a,b\n1,2\n", "line 1: expected columns"),
    ("t_s,target,x_mm,y_mm,z_mm,valid\n1.0,tip,abc,1,1,1\n", "line 2: not a number"),
    ("t_s,target,x_mm,y_mm,z_mm,valid\n", "no data rows"),
])
def test_bad_csv_one_line(tmp_path, content, expect):
    p = tmp_path / "d.csv"
    p.write_text(content)
    with pytest.raises(SeriesError, match=expect):
        load(p)
    r = subprocess.run([sys.executable, "-m", "aerodisp", "process", str(p)], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and expect in r.stderr


def test_missing_input(tmp_path):
    with pytest.raises(SeriesError, match="no such file"):
        load(tmp_path / "nope")
