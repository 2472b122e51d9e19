"""What a user may name on the command line (a log directory, a segment folder or one .mcap file),
and the one rule for the names the recorder gives segments and files, which the offload server and
`logs pull` accept and nothing else."""

from __future__ import annotations

import re
from datetime import datetime
from pathlib import Path

from aerodisp.logbook import manifest as mf
from aerodisp.logbook.scan import LogFormatError, check_path

# ASCII digits only (\d would take any Unicode digit); fullmatch, so no trailing newline slips by.
_SEGMENT_NAME = re.compile(r"[0-9]{4,9}_[0-9]{8}T[0-9]{6}Z", re.ASCII)
_LOG_FILE_NAME = re.compile(r"part-[0-9]{3,6}\.mcap", re.ASCII)


def segment_name(sequence: int, started_utc: datetime) -> str:
    """A new segment folder's name: sequence number and UTC start, e.g. 0007_20250612T101500Z."""
    return f"{sequence:04d}_{started_utc:%Y%m%dT%H%M%SZ}"


def log_file_name(index: int) -> str:
    """The name of a segment's index-th log file: part-000.mcap, part-001.mcap, ..."""
    return f"part-{index:03d}.mcap"


def is_segment_name(name: object) -> bool:
    """True for a name segment_name makes (and nothing with a separator, a dot-dot or a NUL)."""
    return isinstance(name, str) and _SEGMENT_NAME.fullmatch(name) is not None


def is_log_file_name(name: object) -> bool:
    """True for a name log_file_name makes."""
    return isinstance(name, str) and _LOG_FILE_NAME.fullmatch(name) is not None

PARTIAL_SUFFIX = ".partial"  # an original kept beside its repaired file (repair), never deleted


def segment_files(seg: Path) -> list[Path]:
    """The segment's log files in order (the manifest's, then any it does not list)."""
    try:
        names = [f.name for f in mf.load(seg).files]
    except Exception:
        names = []
    extra = sorted(p.name for p in seg.glob("*.mcap") if p.name not in names)
    return [seg / n for n in names + extra if (seg / n).exists()]


def log_files(path: Path) -> list[Path]:
    """Every .mcap file a path names; LogFormatError (one line) when there is none or it is not MCAP."""
    if not path.exists():
        raise LogFormatError(f"{path}: no such file or directory")
    if path.is_file():
        check_path(path)
        return [path]
    if (path / mf.MANIFEST).exists():
        files = segment_files(path)
    else:
        files = [f for seg in mf.segment_dirs(path) for f in segment_files(seg)] or sorted(path.glob("*.mcap"))
    if not files:
        raise LogFormatError(f"{path}: no MCAP log files here")
    return files


def segments(path: Path) -> list[Path]:
    """The segment folders a path names: itself (a segment) or those under a log directory."""
    if not path.exists():
        raise LogFormatError(f"{path}: no such file or directory")
    if path.is_file():
        raise LogFormatError(f"{path}: is a file, not a log directory (use `aerodisp logs info {path}`)")
    if (path / mf.MANIFEST).exists():
        return [path]
    return mf.segment_dirs(path)
