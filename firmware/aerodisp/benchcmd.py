"""`aerodisp bench`: the speed figures of this machine (what `make bench` runs), e.g. on a new
companion board before the first flight. The benchmarks live with the tests in the checkout."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

RUNNER = Path(__file__).resolve().parents[2] / "tests" / "bench" / "run.py"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmarks: renderer fps, measurement and logger cost, link and downlink")
    p.add_argument("only", nargs="*", help="bench names (sim, measure, logbook, mav_link, downlink, ground_web)")
    p.add_argument("--out", default="bench.json", help="figures as JSON (default: %(default)s)")
    p.set_defaults(func=_bench)


def _bench(args: argparse.Namespace) -> int:
    if not RUNNER.exists():
        print(f"aerodisp bench: {RUNNER} not found: benchmarks run from a checkout of aerodisp", file=sys.stderr)
        return 2
    return subprocess.call([sys.executable, str(RUNNER), "--out", args.out, *args.only])
