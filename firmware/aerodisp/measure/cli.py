"""`aerodisp measure DIR --out displacements.csv [--method dlt|pose]`: the pipeline over a frame folder.

CSV: `t_s,target,x_mm,y_mm,z_mm,valid`, one row per rgb.txt line and [[roi]] target, in the
folder's order; t_s verbatim from rgb.txt; an axis not measured is empty; valid = 1 when all three
are present. A frame that cannot be read still gets its rows (empty, valid 0) and is counted.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from aerodisp.config import MeasureConfig

HEADER = "t_s,target,x_mm,y_mm,z_mm,valid\n"


def _fmt(v: float | None) -> str:
    return "" if v is None else f"{v:.4f}"


def rows_for(t_text: str, samples, names: list[str]) -> list[str]:
    by_name = {s.name: s for s in samples}
    out = []
    for n in names:
        s = by_name.get(n)
        xyz = (s.x_mm, s.y_mm, s.z_mm) if s is not None else (None, None, None)
        valid = int(all(v is not None for v in xyz))
        out.append(f"{t_text},{n},{_fmt(xyz[0])},{_fmt(xyz[1])},{_fmt(xyz[2])},{valid}\n")
    return out


def run_measure(folder: str | Path, out: str | Path, method: str = "pose", cfg: MeasureConfig | None = None) -> dict:
    from aerodisp.capture.folder import FolderSource
    from aerodisp.measure.pipeline import Pipeline
    from aerodisp.measure.targets import load_targets

    src = FolderSource(folder)
    spec = load_targets(src.targets_path)
    cfg = dataclasses.replace(cfg or MeasureConfig(), method=method)
    pipe = Pipeline(src.camera, spec, cfg)
    names = [r.name for r in spec.rois]
    index = src.rgb_index
    out = Path(out)
    tmp = out.with_name(out.name + ".part")
    next_seq = 0
    with tmp.open("w") as f:
        f.write(HEADER)
        for frame in src.frames():
            for k in range(next_seq, frame.seq):  # frames the source could not read
                f.writelines(rows_for(index[k][1], [], names))
            m = pipe.process(frame)
            f.writelines(rows_for(frame.extra["t_text"], m.targets, names))
            next_seq = frame.seq + 1
        for k in range(next_seq, len(index)):
            f.writelines(rows_for(index[k][1], [], names))
    tmp.replace(out)
    st = src.stats
    return {"frames": len(index), "measured": pipe.frames, "unreadable": st["unreadable"],
            "unpaired": st["unpaired"], "unreadable_files": list(src.unreadable_files),
            "lock_pct": {n: 100.0 * k / max(len(index), 1) for n, k in zip(names, pipe.locked_frames, strict=True)}}


def _cmd(args: argparse.Namespace) -> int:
    from aerodisp.capture.base import CaptureError

    try:
        s = run_measure(args.dir, args.out, args.method)
    except CaptureError as e:
        print(f"aerodisp measure: {e}", file=sys.stderr)
        return 2
    locks = " ".join(f"{n}={v:.1f}%" for n, v in s["lock_pct"].items())
    print(f"measure: {s['frames']} frames, {s['unreadable']} unreadable, {s['unpaired']} unpaired, "
          f"lock {locks} -> {args.out}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("measure", help="measure 3C displacements over a frame folder")
    p.add_argument("dir", help="frame folder (rgb.txt, depth.txt, rig.json, targets.toml)")
    p.add_argument("--out", required=True, help="output CSV (t_s,target,x_mm,y_mm,z_mm,valid)")
    p.add_argument("--method", choices=("pose", "dlt"), default="pose",
                   help="pose: board pose from dots + depth plane (default); dlt: the report's method")
    p.set_defaults(func=_cmd)
