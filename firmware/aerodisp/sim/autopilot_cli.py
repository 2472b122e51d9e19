"""`aerodisp sim autopilot`: run the simulated autopilot as its own process.

    aerodisp sim autopilot [--companion udpout:127.0.0.1:14560 | pty:/dev/pts/N] [--gcs udpout:127.0.0.1:14550]
                           [--scenario FILE] [--seed N] [--epoch-ns NS] [--reboot-at S ...] [--truth-out FILE]
                           [--duration S] [--jitter-ms MS] [--drift-ppm PPM] ...

Defaults come from the [sim_autopilot] section of services/aerodisp.toml (or --config FILE), so
`aerodisp run` and this process meet on the same ports without edits. SIGUSR1 simulates a reboot;
SIGTERM/SIGINT stop it.
"""

from __future__ import annotations

import argparse
import dataclasses
import signal
import sys

from aerodisp.argtypes import POSITIVE_S, bounded_int, finite_float
from aerodisp.config import (
    DEFAULT_CONFIG,
    ConfigError,
    PayloadConfig,
    SimAutopilotConfig,
    load_payload_config,
)


def register(sim_sub) -> None:
    p = sim_sub.add_parser("autopilot", help="simulated ArduPilot: MAVLink2 over UDP or a pty",
                           description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", help="payload config whose [sim_autopilot] section gives the defaults")
    p.add_argument("--companion", help="companion link: udpout:HOST:PORT, udpin:HOST:PORT, pty:/dev/pts/N, "
                                       "serial:DEV:BAUD")
    p.add_argument("--gcs", help="ground-station link (udpout:127.0.0.1:14550), or 'none'")
    p.add_argument("--scenario", help="scenario file: its [uav] section and seed drive the trajectory")
    p.add_argument("--seed", type=bounded_int(0), help="trajectory seed (default: the scenario's, else 1)")
    p.add_argument("--epoch-ns", type=bounded_int(0), help="host CLOCK_MONOTONIC ns of trajectory t = 0 (default: now)")
    p.add_argument("--drift-m", type=finite_float(0.0), help="UAV hover drift bound per axis (without --scenario)")
    p.add_argument("--wobble-deg", type=finite_float(0.0), help="attitude wobble bound per axis (without --scenario)")
    p.add_argument("--system-id", type=bounded_int(1, 255))
    p.add_argument("--boot-age-s", type=finite_float(0.0, 1e6), help="boot clock at start, s")
    p.add_argument("--drift-ppm", type=finite_float(-500.0, 500.0), help="boot clock drift against the host clock")
    p.add_argument("--jitter-ms", type=finite_float(0.0, 100.0), help="delay each sent packet by 0..MS (order kept)")
    p.add_argument("--no-gps-time", action="store_true", help="SYSTEM_TIME without UTC (no GPS fix)")
    p.add_argument("--no-message-interval", action="store_true",
                   help="answer SET_MESSAGE_INTERVAL with UNSUPPORTED (only REQUEST_DATA_STREAM works)")
    p.add_argument("--reboot-at", type=finite_float(0.0), action="append", default=[], metavar="S",
                   help="simulate a reboot S seconds after start (repeatable; SIGUSR1 also reboots)")
    p.add_argument("--truth-out", help="append JSON lines: boot clock origin, drift, epoch, ports")
    p.add_argument("--duration", type=POSITIVE_S, help="stop after S seconds")
    p.add_argument("--parent-pid", type=bounded_int(1), metavar="PID",
                   help="exit when process PID ends, however it ends (set by `aerodisp run`)")
    p.set_defaults(func=run)


def _section(args) -> SimAutopilotConfig:
    if args.config:
        return load_payload_config(args.config).sim_autopilot
    if DEFAULT_CONFIG.exists():
        return load_payload_config(DEFAULT_CONFIG).sim_autopilot
    return PayloadConfig().sim_autopilot


def build_params(args):
    from aerodisp.sim.autopilot import SimAutopilotParams
    from aerodisp.sim.uav import UavParams

    sa = _section(args)
    seed = args.seed
    uav = UavParams()
    if args.scenario:
        from aerodisp.sim.scenario import load_scenario

        sc = load_scenario(args.scenario)
        uav = sc.uav
        seed = sc.seed if seed is None else seed
    over = {k: v for k, v in (("drift_m", args.drift_m), ("wobble_deg", args.wobble_deg)) if v is not None}
    if over:
        try:
            uav = dataclasses.replace(uav, **over)
        except ValueError as e:
            raise ConfigError(f"sim autopilot: {e}") from None
    gcs = args.gcs if args.gcs is not None else sa.gcs
    return SimAutopilotParams(
        companion=args.companion or sa.companion, gcs=None if gcs in ("", "none") else gcs, uav=uav,
        seed=1 if seed is None else seed, epoch_ns=args.epoch_ns,
        system_id=args.system_id or sa.system_id,
        boot_age_s=sa.boot_age_s if args.boot_age_s is None else args.boot_age_s,
        drift_ppm=sa.drift_ppm if args.drift_ppm is None else args.drift_ppm,
        jitter_ms=sa.link_jitter_ms if args.jitter_ms is None else args.jitter_ms,
        gps_time=sa.gps_time and not args.no_gps_time, reboot_at_s=tuple(args.reboot_at),
        truth_out=args.truth_out, message_interval=not args.no_message_interval)


def run(args) -> int:
    if args.parent_pid is not None:
        from aerodisp.orphan import exit_with_parent

        exit_with_parent(args.parent_pid)
    from aerodisp.mavlink.transport import TransportError
    from aerodisp.sim.autopilot import SimAutopilot

    try:
        params = build_params(args)
        ap = SimAutopilot(params)
    except (TransportError, ValueError) as e:
        print(f"aerodisp sim autopilot: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # --truth-out where nothing can be written
        print(f"aerodisp sim autopilot: {e.filename}: {e.strerror}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGUSR1, lambda *_: ap.request_reboot())
    signal.signal(signal.SIGTERM, lambda *_: ap.request_stop())
    ports = ", ".join(f"{lk.name} {lk.t.ep} (local port {ap.local_port(lk.name)})" for lk in ap.links)
    print(f"sim autopilot: system {params.system_id}, {ports}", file=sys.stderr, flush=True)
    try:
        ap.run(duration_s=args.duration)
    except KeyboardInterrupt:
        pass
    finally:
        for lk in ap.links:
            lk.t.close()
    return 0
