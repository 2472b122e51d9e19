"""A recording segment: a folder of MCAP files and a manifest.json saying what they are.

Status: "recording" while written (and after a crash, until repaired), "complete" once every file
is closed with its index, "repaired" when unfinished files were rebuilt at start-up. Files carry
size and the CRC-32 of their bytes once closed; the sha256 is added by `logs serve` the first time
a finished file is asked for (offload.ensure_sha256), not computed in flight. The manifest is
replaced atomically (write, fsync, rename, fsync dir), so a power cut leaves the old or the new
one, never half of one.

What the recorder could not write is counted here too (all optional: older manifests load):
records_unwritable (per record type: no valid log time, or not encodable even field by field),
fields_nulled ("Measurement.telemetry.utc_ns": records logged with that value as null, because it
could not be encoded), queue_dropped (records and frames refused because the queue was full).
While a recorder writes a segment it holds an exclusive flock on the segment folder (lock_segment),
so tools can tell a live segment from one a crash left behind, and repair never touches it.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from aerodisp.config import ConfigError

MANIFEST = "manifest.json"
FORMAT = "aerodisp-segment/1"
STATUS_RECORDING, STATUS_COMPLETE, STATUS_REPAIRED = "recording", "complete", "repaired"
FINISHED = (STATUS_COMPLETE, STATUS_REPAIRED)
FILE_WRITING, FILE_CLOSED, FILE_SEALED, FILE_REPAIRED = "writing", "closed", "sealed", "repaired"
_SEG_RE = re.compile(r"^(\d{4,})_")


@dataclass
class FileEntry:
    name: str
    status: str = FILE_WRITING
    size_bytes: int | None = None
    sha256: str | None = None
    t_first_ns: int | None = None
    t_last_ns: int | None = None
    messages: int | None = None
    note: str = ""
    crc32: str | None = None  # 8 hex digits, of the whole file as closed (digests.crc_hex)
    digest_mtime_ns: int | None = None  # the file's st_mtime_ns when `logs serve` computed sha256: trusted only while it holds


@dataclass
class Manifest:
    name: str
    status: str = STATUS_RECORDING
    reason_started: str = ""
    reason_stopped: str = ""
    start_t_mono_ns: int | None = None
    stop_t_mono_ns: int | None = None
    start_utc: str | None = None  # ISO 8601 from the host clock: only as good as that clock
    stop_utc: str | None = None
    boot_id: str = ""  # t_mono_ns is comparable only within one boot
    software_version: str = ""
    files: list[FileEntry] = field(default_factory=list)
    repair: dict[str, Any] = field(default_factory=dict)
    format: str = FORMAT
    records_unwritable: dict[str, int] = field(default_factory=dict)
    fields_nulled: dict[str, int] = field(default_factory=dict)
    queue_dropped: dict[str, int] = field(default_factory=dict)

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=1)

    @property
    def finished(self) -> bool:
        return self.status in FINISHED


def write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fsync_dir(path.parent)


def fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def save(seg_dir: Path, m: Manifest) -> None:
    write_atomic(seg_dir / MANIFEST, m.to_json())


def load(seg_dir: Path) -> Manifest:
    """Read a segment's manifest; ConfigError (one line) when missing or malformed."""
    p = seg_dir / MANIFEST
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{p}: no manifest (not a segment folder)") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{p}: unreadable manifest: {e}") from None
    return parse(text, p)


def parse(text: str, where: Path | str) -> Manifest:
    """A manifest from its JSON text; ConfigError (one line, naming `where`) when malformed."""
    try:
        d = json.loads(text)
    except json.JSONDecodeError as e:
        raise ConfigError(f"{where}: unreadable manifest: {e}") from None
    if not isinstance(d, dict) or not isinstance(d.get("files", []), list) \
            or not all(isinstance(f, dict) for f in d.get("files", [])):
        raise ConfigError(f"{where}: not a segment manifest (a JSON object with a list of files)")
    try:
        files = [FileEntry(**f) for f in d.pop("files", [])]
        return Manifest(files=files, **d)
    except TypeError as e:
        raise ConfigError(f"{where}: manifest has unexpected fields: {e}") from None


def lock_segment(seg_dir: Path) -> int | None:
    """Take the segment's exclusive lock (non-blocking); its fd, or None when another process holds it.
    The kernel drops it when the process dies, so a crash never leaves a segment locked."""
    fd = os.open(seg_dir, os.O_RDONLY | os.O_DIRECTORY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as e:
        os.close(fd)
        if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
            return None
        raise
    return fd


def unlock_segment(fd: int | None) -> None:
    if fd is not None:
        os.close(fd)  # closing the only descriptor releases the flock


CLOSE_RESERVE = ".close-reserve"  # space set aside at a segment's start for its closing manifest
CLOSE_RESERVE_BYTES = 64 * 1024


def reserve_close_space(seg_dir: Path) -> None:
    """Set aside room for the closing manifest: on a card that fills up, the log file is cut back
    to its last synced chunk, which may free less than the page a manifest needs; this file is
    deleted just before the manifest is written. Best effort: without room it is simply absent."""
    try:
        fd = os.open(seg_dir / CLOSE_RESERVE, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    except OSError:
        return
    try:
        os.posix_fallocate(fd, 0, CLOSE_RESERVE_BYTES)
    except OSError:
        pass
    finally:
        os.close(fd)


def release_close_space(seg_dir: Path) -> None:
    try:
        os.unlink(seg_dir / CLOSE_RESERVE)
    except OSError:
        pass


def is_live(seg_dir: Path) -> bool:
    """True while a recorder (or a repair) holds the segment (probed with a shared lock, so two
    readers never take each other for a recorder)."""
    try:
        fd = os.open(seg_dir, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError as e:
        return e.errno in (errno.EWOULDBLOCK, errno.EAGAIN)
    finally:
        os.close(fd)
    return False


def segment_dirs(log_dir: Path) -> list[Path]:
    """Segment folders under log_dir, oldest first (by their sequence number)."""
    if not log_dir.is_dir():
        return []
    out = [p for p in log_dir.iterdir() if p.is_dir() and _SEG_RE.match(p.name) and (p / MANIFEST).exists()]
    return sorted(out, key=lambda p: int(_SEG_RE.match(p.name).group(1)))


def next_sequence(log_dir: Path) -> int:
    nums = [int(m.group(1)) for p in log_dir.iterdir() if (m := _SEG_RE.match(p.name))] if log_dir.is_dir() else []
    return max(nums, default=0) + 1


def boot_id() -> str:
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return ""
