"""`aerodisp sim ardupilot`: real ArduCopter SITL with the payload pointed at it, for anyone to try.

    aerodisp sim ardupilot [--with-payload] [--sysid N] [--payload-port 14560] [--gcs-port 14550]
                           [--duration S] [--workdir DIR] [--sitl-dir DIR]

SITL's SERIAL1 sends to the payload's port (udpin:127.0.0.1:14560, the default mavlink.autopilot)
at 921600 baud, SERIAL2 to a ground station on 14550 (`aerodisp ground`, MAVProxy, QGroundControl),
SERIAL0 is TCP 127.0.0.1:5760 + 10 x instance (a pilot script, MAVProxy). With --with-payload it also
runs `aerodisp run --rig sim --no-sim-autopilot` (the simulated camera, the real autopilot) until
Ctrl-C or --duration; without it, it prints that command. `make sitl` runs it with --with-payload.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from aerodisp.argtypes import POSITIVE_S, bounded_int


def register(sim_sub) -> None:
    p = sim_sub.add_parser("ardupilot", help="real ArduCopter SITL (../shared/tools/sitl) with the payload pointed at it",
                           description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--with-payload", action="store_true", help="also run the payload (simulated camera) against it")
    p.add_argument("--sysid", type=bounded_int(1, 255), default=1, help="the autopilot's MAV_SYSID (default 1)")
    p.add_argument("--payload-port", type=bounded_int(1, 65535), default=14560,
                   help="UDP port the payload listens on (default 14560)")
    p.add_argument("--gcs-port", type=bounded_int(1, 65535), default=14550, help="ground station UDP port (default 14550)")
    p.add_argument("--instance", type=bounded_int(0, 50), default=0, help="SITL -I N (shifts its own ports by 10 N)")
    p.add_argument("--duration", type=POSITIVE_S, metavar="S", help="stop after S seconds")
    p.add_argument("--workdir", help="SITL working directory (eeprom, logs; default: a new temporary one)")
    p.add_argument("--sitl-dir", help="folder holding arducopter and copter.parm (default: ../shared/tools/sitl)")
    p.add_argument("--log-dir", default="logs", help="the payload's log directory (with --with-payload)")
    p.set_defaults(func=run)


def _unusable(workdir: Path, log_dir: Path | None) -> str | None:
    """Why SITL's working directory or the payload's log directory cannot be used (None: they can)."""
    from aerodisp.logbook.storage import probe_log_dir

    try:
        workdir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        return f"--workdir {e.filename or workdir}: {e.strerror}"
    why = probe_log_dir(log_dir) if log_dir is not None else None
    return None if why is None else f"--log-dir {log_dir}: cannot write there: {why}"


def run(args) -> int:
    from aerodisp.sim.ardupilot import SITL_DIR, Sitl, SitlError, SitlParams, port_params

    workdir = Path(args.workdir) if args.workdir else Path(tempfile.mkdtemp(prefix="aerodisp-sitl-"))
    params = SitlParams(workdir=workdir, instance=args.instance, sysid=args.sysid,
                        sitl_dir=Path(args.sitl_dir) if args.sitl_dir else SITL_DIR,
                        serials={0: "tcp:0", 1: f"udpclient:127.0.0.1:{args.payload_port}",
                                 2: f"udpclient:127.0.0.1:{args.gcs_port}"},
                        params={**port_params(1), **port_params(2)})
    why = _unusable(workdir, Path(args.log_dir) if args.with_payload else None)
    if why is None:
        try:
            sitl = Sitl(params)
        except SitlError as e:
            why = str(e)
    if why is not None:
        print(f"aerodisp sim ardupilot: {why}", file=sys.stderr)
        return 2
    payload_cmd = [sys.executable, "-m", "aerodisp", "run", "--rig", "sim", "--no-sim-autopilot",
                   "--autopilot", f"udpin:127.0.0.1:{args.payload_port}", "--log-dir", args.log_dir]
    stop = [False]
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.__setitem__(0, True))
    sitl.start()
    tcp = 5760 + 10 * args.instance
    print(f"ArduCopter SITL (system {args.sysid}) in {workdir}: payload link -> udp 127.0.0.1:{args.payload_port}, "
          f"ground -> udp 127.0.0.1:{args.gcs_port}, pilot/MAVProxy: tcp 127.0.0.1:{tcp}", flush=True)
    payload = None
    if args.with_payload:
        payload = subprocess.Popen(payload_cmd, stdin=subprocess.DEVNULL)
    else:
        print("payload: " + " ".join(payload_cmd[2:]).replace("-m aerodisp", "aerodisp"), flush=True)
    t_end = None if args.duration is None else time.monotonic() + args.duration
    rc = 0
    try:
        while not stop[0] and (t_end is None or time.monotonic() < t_end):
            if not sitl.alive:
                print(f"aerodisp sim ardupilot: SITL exited ({sitl.log_tail(1) or 'no output'})", file=sys.stderr)
                rc = 1
                break
            if payload is not None and payload.poll() is not None:
                rc = payload.returncode
                break
            time.sleep(0.2)
    finally:
        if payload is not None and payload.poll() is None:
            payload.send_signal(signal.SIGTERM)
            try:
                payload.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.kill(payload.pid, signal.SIGKILL)
        sitl.stop()
    return rc
