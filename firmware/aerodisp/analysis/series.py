"""Displacement series for post-processing, from a displacement CSV or from flight logs.

A `Series` is one ROI target's 3C displacement on the frame timeline: t_s (seconds, the host
monotonic clock) and x/y/z in mm with NaN where an axis was not measured (NaN lives only here,
inside the analysis, never in a record or a CSV).
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

AXES = ("x", "y", "z")


class SeriesError(ValueError):
    """Unreadable input, already phrased as one line naming the file."""


@dataclass
class Series:
    target: str
    t_s: np.ndarray
    xyz_mm: np.ndarray  # (N, 3), NaN where not measured
    truth_mm: np.ndarray | None = None  # (N, 3) true displacement at the same instants, sim only
    meta: dict = field(default_factory=dict)

    def axis(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The valid samples of one axis: (t_s, mm)."""
        v = self.xyz_mm[:, k]
        ok = np.isfinite(v)
        return self.t_s[ok], v[ok]

    @property
    def fs_hz(self) -> float:
        if len(self.t_s) < 2:
            return 0.0
        return float(1.0 / np.median(np.diff(self.t_s)))


def _num(cell: str) -> float:
    return float(cell) if cell.strip() else np.nan


def read_csv(path: Path) -> dict[str, Series]:
    """`t_s,target,x_mm,y_mm,z_mm,valid` (aerodisp measure / logs export) -> a Series per target."""
    rows: dict[str, list[tuple[float, float, float, float]]] = {}
    try:
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            need = {"t_s", "target", "x_mm", "y_mm", "z_mm"}
            if reader.fieldnames is None or not need <= set(reader.fieldnames):
                raise SeriesError(f"{path}: line 1: expected columns {', '.join(sorted(need))}")
            for i, r in enumerate(reader, start=2):
                try:
                    rows.setdefault(r["target"], []).append(
                        (float(r["t_s"]), _num(r["x_mm"]), _num(r["y_mm"]), _num(r["z_mm"])))
                except (ValueError, TypeError):
                    raise SeriesError(f"{path}: line {i}: not a number in {r}") from None
    except OSError as e:
        raise SeriesError(f"{path}: cannot read: {e.strerror}") from None
    if not rows:
        raise SeriesError(f"{path}: no data rows")
    out = {}
    for name, vals in rows.items():
        a = np.asarray(vals, dtype=np.float64)
        out[name] = Series(name, a[:, 0], a[:, 1:4])
    return out


def read_truth_csv(path: Path, series: dict[str, Series]) -> None:
    """A frame folder's truth.csv (absolute positions) -> true displacement from the first row."""
    truth: dict[str, dict[float, tuple[float, float, float]]] = {}
    with path.open(newline="") as f:
        for r in csv.DictReader(f):
            truth.setdefault(r["target"], {})[round(float(r["t_s"]), 6)] = (
                float(r["x_mm"]), float(r["y_mm"]), float(r["z_mm"]))
    for name, s in series.items():
        table = truth.get(name)
        if not table:
            continue
        vals = np.array([table.get(round(t, 6), (np.nan,) * 3) for t in s.t_s])
        first = vals[np.isfinite(vals[:, 0])][0]
        s.truth_mm = vals - first


def _log_files(path: Path) -> list[Path]:
    if path.is_file():
        return [path]
    files = sorted(path.rglob("*.mcap"))
    if not files:
        raise SeriesError(f"{path}: no .mcap files")
    return files


def read_logs(path: Path) -> dict[str, Series]:
    """Measurement (and, on the simulated rig, truth) records from a segment folder or .mcap file,
    through the logbook's tolerant scanner: an unrepaired or damaged file still gives every intact
    chunk."""
    from aerodisp.logbook.scan import LogFormatError, scan

    per_target: dict[str, list[tuple[float, float, float, float]]] = {}
    truth: dict[str, dict[int, tuple[float, float, float]]] = {}
    times: dict[str, list[int]] = {}

    def on_message(_schema, channel, msg) -> None:
        if channel.topic == "/aerodisp/measurement":
            m = json.loads(msg.data)
            for t in m["targets"]:
                per_target.setdefault(t["name"], []).append(
                    (m["t_mono_ns"] / 1e9, *(np.nan if t[k] is None else t[k] for k in ("x_mm", "y_mm", "z_mm"))))
                times.setdefault(t["name"], []).append(m["t_mono_ns"])
        elif channel.topic == "/sim/truth":
            m = json.loads(msg.data)
            for t in m["targets"]:
                truth.setdefault(t["name"], {})[m["t_mono_ns"]] = (t["x_mm"], t["y_mm"], t["z_mm"])

    for fpath in _log_files(path):
        try:
            scan(fpath, on_message)
        except LogFormatError as e:
            raise SeriesError(str(e)) from None
    if not per_target:
        raise SeriesError(f"{path}: no measurement records")
    out = {}
    for name, vals in per_target.items():
        a = np.asarray(vals, dtype=np.float64)
        order = np.argsort(a[:, 0], kind="stable")
        a = a[order]
        s = Series(name, a[:, 0], a[:, 1:4])
        table = truth.get(name)
        if table:
            ts = np.asarray(times[name])[order]
            tv = np.array([table.get(int(t), (np.nan,) * 3) for t in ts])
            ok = np.isfinite(tv[:, 0])
            if ok.any():
                s.truth_mm = tv - tv[ok][0]
        out[name] = s
    return out


def load(path: str | Path) -> dict[str, Series]:
    p = Path(path)
    if not p.exists():
        raise SeriesError(f"{p}: no such file or folder")
    if p.suffix == ".csv":
        series = read_csv(p)
        truth = p.parent / "truth.csv"
        if truth.exists():
            read_truth_csv(truth, series)
        return series
    return read_logs(p)
