"""`make bench`: runs every tests/bench/bench_*.py `run()` and merges their figures into bench.json.

Benchmarks pin OpenCV to one thread (the per-core figures are what a companion board's budget is
set in) and print each figure as it lands. A benchmark that fails is reported and the others go on.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import platform
import sys
import time
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="bench.json")
    ap.add_argument("only", nargs="*", help="bench module names (e.g. sim measure)")
    args = ap.parse_args()
    import cv2

    cv2.setNumThreads(1)
    results: dict = {"machine": {"python": platform.python_version(), "cpu": platform.processor() or platform.machine(),
                                 "opencv_threads": 1, "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}}
    failed = []
    for path in sorted(HERE.glob("bench_*.py")):
        name = path.stem.removeprefix("bench_")
        if args.only and name not in args.only:
            continue
        spec = importlib.util.spec_from_file_location(f"bench_{name}", path)
        mod = importlib.util.module_from_spec(spec)
        t0 = time.perf_counter()
        try:
            spec.loader.exec_module(mod)
            figures = mod.run()
        except Exception:
            traceback.print_exc()
            failed.append(name)
            continue
        results.update(figures)
        print(f"[bench {name}] {time.perf_counter() - t0:.1f} s")
        for k, v in figures.items():
            print(f"  {k} = {json.dumps(v)}")
    Path(args.out).write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {args.out}" + (f"; FAILED: {', '.join(failed)}" if failed else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
