"""Real ArduPilot for the payload to meet: ArduCopter SITL (`../shared/tools/sitl/arducopter`,
prebuilt, every socket on 127.0.0.1), started in its own working directory.

One `Sitl` is one autopilot: `start()` boots it, `kill()` is a power cut (SIGKILL), `start()` again
in the same working directory is a reboot (its eeprom.bin keeps the parameters), `stop()` ends it.
Its serial ports are MAVLink links: `udpclient:127.0.0.1:PORT` makes ArduPilot send from an
ephemeral port to PORT, where the payload (or a test) listens with `udpin:`. Extra parameters go
into a .parm file loaded after ArduPilot's copter defaults; the one that matters for the payload is
its port's SERIALn_BAUD: SITL back-dates TIMESYNC replies as if they had crossed a UART at that
baud (a steady ~4 ms bias at 57600), so the payload's port runs at 921600 (`PAYLOAD_PORT_PARAMS`).

SITL dies with the process that started it (PR_SET_PDEATHSIG): a killed `aerodisp sim ardupilot` or
test leaves no SITL running. The instance number (`-I N`) shifts the ports SITL itself binds (5501 + 10 N for RC input,
5760 + 10 N for a `tcp:0` serial): two SITL running at once need two instance numbers.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from aerodisp.orphan import die_with_parent
from aerodisp.peertools import tools_dir

SITL_DIR = tools_dir() / "sitl"
HOME_CANBERRA = "-35.363261,149.165230,584,353"  # ArduPilot's autotest field (lat, lon, alt m, yaw deg)
BAUD_921600 = 921  # SERIALn_BAUD is in kbaud (ArduPilot's own table: 57 = 57600, 921 = 921600, 2000 = 2M)


def sitl_binary(sitl_dir: Path = SITL_DIR) -> Path | None:
    """The ArduCopter SITL binary, or None when it is not there."""
    exe = sitl_dir / "arducopter"
    try:
        return exe if exe.is_file() and os.access(exe, os.X_OK) else None
    except OSError:  # a folder we may not look into
        return None


def port_params(serial: int, baud_k: int = BAUD_921600) -> dict[str, float]:
    """MAVLink2 at `baud_k` on SERIALn (SERIAL1 and 2 speak MAVLink2 by default; others need it said)."""
    return {f"SERIAL{serial}_PROTOCOL": 2, f"SERIAL{serial}_BAUD": baud_k}


@dataclass
class SitlParams:
    workdir: Path
    serials: Mapping[int, str]  # SERIALn -> device string, e.g. {1: "udpclient:127.0.0.1:14560"}
    params: Mapping[str, float] = field(default_factory=dict)  # extra parameters (.parm)
    instance: int = 0
    sysid: int = 1
    home: str = HOME_CANBERRA
    speedup: float = 1.0
    sitl_dir: Path = SITL_DIR


class SitlError(RuntimeError):
    pass


class Sitl:
    def __init__(self, p: SitlParams):
        exe = sitl_binary(p.sitl_dir)
        if exe is None:
            raise SitlError(f"ArduCopter SITL not found at {p.sitl_dir / 'arducopter'}")
        self.p = p
        self.exe = exe
        self.proc: subprocess.Popen | None = None
        self.starts = 0
        self.log_path = p.workdir / "arducopter.log"

    def command(self) -> list[str]:
        p = self.p
        parm = p.workdir / "aerodisp.parm"
        defaults = [str(p.sitl_dir / "copter.parm")] + ([str(parm)] if p.params else [])
        cmd = [str(self.exe), "--model", "+", "--speedup", f"{p.speedup:g}", "-I", str(p.instance),
               "--home", p.home, "--sysid", str(p.sysid), "--defaults", ",".join(defaults)]
        serials = {0: "tcp:0", **p.serials}  # SITL's own default for SERIAL0 waits for a TCP client first
        for n, dev in sorted(serials.items()):
            cmd += [f"--serial{n}", dev]
        return cmd

    def start(self) -> Sitl:
        """Boot (or reboot, in the same working directory)."""
        if self.alive:
            raise SitlError("SITL is already running")
        self.p.workdir.mkdir(parents=True, exist_ok=True)
        if self.p.params:
            lines = [f"{k} {v:g}" for k, v in self.p.params.items()]
            (self.p.workdir / "aerodisp.parm").write_text("\n".join(lines) + "\n")
        log = open(self.log_path, "ab")  # noqa: SIM115 - the child holds it; closed below
        try:
            # its own session (a Ctrl-C meant for us does not reach it half-way), and killed by the
            # kernel if we die without stopping it (a SIGKILL of `aerodisp sim ardupilot` or a test)
            self.proc = subprocess.Popen(self.command(), cwd=self.p.workdir, stdin=subprocess.DEVNULL,
                                         stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                                         preexec_fn=die_with_parent())
        finally:
            log.close()
        self.starts += 1
        return self

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def kill(self) -> None:
        """A power cut: SIGKILL, nothing flushed."""
        self._signal(signal.SIGKILL)

    def stop(self, timeout_s: float = 5.0) -> None:
        if self.proc is None:
            return
        self._signal(signal.SIGTERM, timeout_s)
        if self.alive:
            self._signal(signal.SIGKILL)

    def _signal(self, sig: int, timeout_s: float = 5.0) -> None:
        if not self.alive:
            return
        self.proc.send_signal(sig)
        try:
            self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            pass

    def log_tail(self, lines: int = 5) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""

    def __enter__(self) -> Sitl:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def wait_for(predicate, timeout_s: float, step_s: float = 0.05) -> bool:
    """Poll `predicate` until it is true or `timeout_s` passed (a bounded wait)."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if predicate():
            return True
        time.sleep(step_s)
    return bool(predicate())
