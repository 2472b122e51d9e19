"""What a user may name on the command line: a log directory, a segment folder or one .mcap file."""

from __future__ import annotations

from pathlib import Path

from aerodisp.logbook import manifest as mf
from aerodisp.logbook.scan import LogFormatError, check_path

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
