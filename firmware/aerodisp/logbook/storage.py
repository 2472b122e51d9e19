"""Storage guard: free space (statvfs), bytes of logs, and pruning of the oldest finished
segments when (and only when) the config allows it."""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from aerodisp.logbook import manifest as mf


@dataclass(frozen=True, slots=True)
class Space:
    total_bytes: int
    free_bytes: int  # available to this (unprivileged-equivalent) user: f_bavail


def space(path: Path) -> Space:
    st = os.statvfs(path)
    return Space(st.f_blocks * st.f_frsize, st.f_bavail * st.f_frsize)


def used_bytes(log_dir: Path) -> int:
    total = 0
    for seg in mf.segment_dirs(log_dir):
        with os.scandir(seg) as it:
            for e in it:
                if e.is_file(follow_symlinks=False):
                    total += e.stat(follow_symlinks=False).st_size
    return total


def prune_oldest(log_dir: Path, need_free_bytes: int, keep: str | None) -> list[str]:
    """Delete the oldest finished segments (never `keep`, never unfinished ones) until
    need_free_bytes are free; names of the deleted segments."""
    deleted = []
    for seg in mf.segment_dirs(log_dir):
        if space(log_dir).free_bytes >= need_free_bytes:
            break
        if seg.name == keep:
            continue
        try:
            if not mf.load(seg).finished:
                continue
        except Exception:
            continue
        shutil.rmtree(seg, ignore_errors=True)
        deleted.append(seg.name)
    return deleted


def probe_log_dir(log_dir: Path) -> str | None:
    """Why segments cannot be written under log_dir (None: they can). Creates the folder, then creates,
    fsyncs and removes a file in it: what the recorder does first, asked before anything starts, so a
    read-only card or a path that is a file stops the run at start instead of "recording refused"."""
    probe = log_dir / f".aerodisp-probe-{os.getpid()}"
    try:
        log_dir.mkdir(parents=True, exist_ok=True)
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        probe.unlink()
    except FileExistsError as e:
        if Path(e.filename or log_dir).is_dir():
            return f"{e.filename}: left over from another run, remove it"
        return f"{e.filename}: not a directory"
    except OSError as e:
        return f"{e.filename or log_dir}: {e.strerror}"
    return None
