"""The `aerodisp` command. Parses, then hands over to one subsystem's command module.

Each command module exposes `register(subparsers)` (adds its parser and sets `func`) and is
imported only when present, so `aerodisp --help` lists commands as they land. Command modules
keep their imports cheap: depthai, MAVSDK and matplotlib are imported inside the functions.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from aerodisp import __version__
from aerodisp.config import ConfigError

# (module, why it is here): order is the order in --help.
COMMAND_MODULES = (
    "aerodisp.supervisor.cli",  # run
    "aerodisp.sim.cli",  # sim record | sim autopilot | sim ...
    "aerodisp.measure.cli",  # measure
    "aerodisp.logbook.cli",  # logs list|info|verify|export|pull
    "aerodisp.analysis.cli",  # process
    "aerodisp.ground.cli",  # ground
    "aerodisp.doctor",  # doctor
    "aerodisp.benchcmd",  # bench
)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="aerodisp", description="UAV payload for 3-component structural displacement.")
    p.add_argument("--version", action="version", version=f"aerodisp {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name == name:
                continue
            raise
        mod.register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except ConfigError as e:
        print(f"aerodisp: config error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
