"""Measurement records -> CSV, the same leading columns as `aerodisp measure`
(t_s,target,x_mm,y_mm,z_mm,valid; t_s on the host monotonic clock) plus telemetry columns.
Read with the tolerant scanner, so a torn or damaged file still exports all its intact chunks."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import TextIO

from aerodisp import messages
from aerodisp.logbook.scan import scan

MEAS_TOPIC = messages.Measurement.TOPIC
COLUMNS = ("t_s", "target", "x_mm", "y_mm", "z_mm", "valid", "lock", "quality", "u_px", "v_px", "seq",
           "t_mono_ns", "t_boot_ns", "utc_ns", "sync_uncertainty_ns", "telemetry_stale", "q_w", "q_x", "q_y",
           "q_z", "pos_n_m", "pos_e_m", "pos_d_m", "lat_deg", "lon_deg", "alt_msl_m")


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "1" if v else "0"
    return repr(v) if isinstance(v, float) else str(v)


def rows(meas: dict) -> list[list[str]]:
    """CSV rows of one decoded Measurement record (a dict as in the log's JSON)."""
    tel = meas.get("telemetry") or {}
    q = tel.get("q_wxyz") or (None,) * 4
    pos = tel.get("pos_ned_m") or (None,) * 3
    tail = [tel.get("t_boot_ns"), tel.get("utc_ns"), tel.get("sync_uncertainty_ns"),
            tel.get("stale") if tel else None, *q, *pos, tel.get("lat_deg"), tel.get("lon_deg"), tel.get("alt_msl_m")]
    out = []
    for t in meas.get("targets", []):
        valid = t.get("lock") == messages.LOCK_LOCKED and t.get("x_mm") is not None and t.get("y_mm") is not None
        row = [meas["t_mono_ns"] / 1e9, t["name"], t.get("x_mm"), t.get("y_mm"), t.get("z_mm"), valid, t.get("lock"),
               t.get("quality"), t.get("u_px"), t.get("v_px"), meas.get("seq"), meas["t_mono_ns"], *tail]
        out.append([_cell(v) for v in row])
    return out


def export_csv(files: list[Path], out: TextIO) -> tuple[int, list[str]]:
    """Write every measurement of `files` as CSV rows; (rows written, one note per damaged file)."""
    w = csv.writer(out, lineterminator="\n")
    w.writerow(COLUMNS)
    n = 0
    notes = []

    def on_msg(_schema, ch, msg) -> None:
        nonlocal n
        if ch.topic == MEAS_TOPIC:
            for r in rows(json.loads(msg.data)):
                w.writerow(r)
                n += 1

    for f in files:
        rep = scan(f, on_msg)
        if rep.damaged:
            notes.append(f"{f}: damaged: exported {rep.messages} intact messages, "
                         f"{rep.chunks_bad} bad chunk(s), torn at {rep.torn_at}")
    return n, notes
