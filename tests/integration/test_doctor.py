"""`aerodisp doctor`: one line per check, exit 1 when one fails (here: a broken config)."""

from __future__ import annotations

from aerodisp.cli import main


def test_doctor_lists_packages_kernels_and_storage(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("STATE_DIRECTORY", raising=False)
    cfg = tmp_path / "payload.toml"
    cfg.write_text(f'[logbook]\nlog_dir = "{tmp_path / "logs"}"\n')
    assert main(["doctor", "--no-camera", "--config", str(cfg)]) == 0
    lines = capsys.readouterr().out.splitlines()
    states = {line.split(":")[0][6:]: line[:4].strip() for line in lines}
    for name in ("python", "numpy", "numba", "measurement kernels", "config", "storage", "log dir writable"):
        assert states.get(name) == "ok", (name, lines)
    kern = next(line for line in lines if "measurement kernels" in line)
    assert float(kern.split(" in ")[1].split(" s")[0]) < 3.0  # from the cache `make` filled


def test_doctor_fails_on_a_bad_config(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[measure]\nwindow_scale = 0.5\n")
    assert main(["doctor", "--no-camera", "--config", str(bad)]) == 1
    out = capsys.readouterr().out
    fail = [line for line in out.splitlines() if line.startswith("FAIL")]
    assert len(fail) == 1 and "config" in fail[0] and "window_scale" in fail[0] and "bad.toml" in fail[0]
