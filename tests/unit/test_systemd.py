"""The boot unit passes `systemd-analyze verify` with nothing on stderr (it exits 0 on unknown keys
and bad values, so stderr is what tells), and the supervisor's sd_notify speaks the protocol."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from aerodisp.supervisor.notify import Notifier

ROOT = Path(__file__).resolve().parents[2]
UNIT = ROOT / "systemd" / "aerodisp.service"


def _verify(unit_text: str, tmp_path: Path) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).with_name("aerodisp")
    unit = tmp_path / "aerodisp.service"
    unit.write_text(unit_text.replace("/opt/aerodisp/.venv/bin/aerodisp", str(exe)))
    return subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60)


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_unit_verifies_clean(tmp_path):
    text = UNIT.read_text()
    assert "Type=notify" in text and "WatchdogSec=" in text and "StateDirectory=aerodisp" in text
    r = _verify(text, tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stderr.strip() == "", r.stderr


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_verify_check_catches_a_bad_key(tmp_path):
    # proves the check above can fail: a typo'd key only warns on stderr
    r = _verify(UNIT.read_text().replace("WatchdogSec=", "WatchdogSecs="), tmp_path)
    assert "WatchdogSecs" in r.stderr


def test_sd_notify_datagrams_reach_a_socket(tmp_path):
    path = str(tmp_path / "notify.sock")
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind(path)
    srv.settimeout(2.0)
    n = Notifier(path)
    assert n.enabled
    assert n.ready("up")
    assert srv.recv(256) == b"READY=1\nSTATUS=up"
    assert n.watchdog()
    assert srv.recv(256) == b"WATCHDOG=1"
    srv.close()


def test_abstract_socket_and_watchdog_interval(monkeypatch):
    name = f"@aerodisp-test-{os.getpid()}"
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind("\0" + name[1:])
    srv.settimeout(2.0)
    assert Notifier(name).stopping()
    assert srv.recv(64) == b"STOPPING=1"
    srv.close()
    monkeypatch.setenv("WATCHDOG_USEC", "10000000")
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    assert Notifier.watchdog_interval_s() == 5.0
    monkeypatch.setenv("WATCHDOG_PID", "1")
    assert Notifier.watchdog_interval_s() is None
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    assert not Notifier().enabled and not Notifier().ready()
