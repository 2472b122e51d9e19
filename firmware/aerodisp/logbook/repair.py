"""Start-up repair: unfinished files of a previous run (power cut, crash, write error) are rebuilt
from their intact chunks into a new file with an index. The original is never deleted: it is kept
beside the repaired file as <name>.mcap.partial."""

from __future__ import annotations

import errno
import os
from dataclasses import dataclass
from pathlib import Path

from mcap.records import Channel, Message, Schema

from aerodisp.logbook import manifest as mf
from aerodisp.logbook import mcap_shims, storage
from aerodisp.logbook.channels import ChannelSpec
from aerodisp.logbook.mcapfile import LogFile
from aerodisp.logbook.scan import LogFormatError, ScanReport, is_indexed, scan

PARTIAL_SUFFIX = ".partial"


@dataclass
class RepairResult:
    path: Path
    report: ScanReport
    size_bytes: int
    crc32: str

    def line(self) -> str:
        r = self.report
        lost = f", {r.chunks_bad} damaged chunk(s) skipped" if r.chunks_bad else ""
        torn = f", torn tail at byte {r.torn_at} of {r.size_bytes}" if r.torn_at is not None else ""
        return (f"{self.path}: repaired: {r.messages} messages in {r.chunks_ok} chunks recovered{lost}{torn}; "
                f"original kept as {self.path.name}{PARTIAL_SUFFIX}")


def _spec(schema: Schema | None, ch: Channel) -> ChannelSpec:
    if schema is None:
        return ChannelSpec(ch.topic, "", "", b"", ch.message_encoding, tuple(ch.metadata.items()))
    return ChannelSpec(ch.topic, schema.name, schema.encoding, schema.data, ch.message_encoding,
                       tuple(ch.metadata.items()))


def rebuild(src: Path, dst: Path, chunk_size_bytes: int, zstd: int) -> RepairResult:
    """Copy every intact message of src into a new indexed file dst (written as dst.tmp, renamed)."""
    mcap_shims.use_level_in_this_thread(zstd)
    tmp = dst.with_name(dst.name + ".tmp")
    tmp.unlink(missing_ok=True)
    out = LogFile(tmp, chunk_size_bytes)
    specs: dict[int, ChannelSpec] = {}

    def copy(schema: Schema | None, ch: Channel, msg: Message) -> None:
        spec = specs.get(ch.id)
        if spec is None:
            spec = specs[ch.id] = _spec(schema, ch)
        out.write(spec, msg.log_time, msg.data, msg.sequence)

    try:
        report = scan(src, copy)
        size, crc = out.close()
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, dst)
    mf.fsync_dir(dst.parent)
    return RepairResult(dst, report, size, crc)


def repair_file(path: Path, chunk_size_bytes: int, zstd: int, force: bool = False) -> RepairResult | None:
    """Repair one file if it needs it (no footer or no index; or always with force, e.g. for a closed
    file with a damaged chunk); None when it was fine.

    Crash-safe order: rename the original to .partial (atomic), rebuild into .tmp, rename over.
    A crash in between leaves the .partial, and the next start picks it up again."""
    partial = path.with_name(path.name + PARTIAL_SUFFIX)
    if path.exists() and not force and is_indexed(path):
        return None
    src = path if path.exists() else partial
    need = src.stat().st_size + 4 * chunk_size_bytes
    free = storage.space(path.parent).free_bytes
    if free < need:
        raise OSError(errno.ENOSPC, f"not enough space to repair ({free} bytes free, {need} needed)")
    if path.exists():
        if partial.exists():  # an older original is already kept: keep both
            partial = path.with_name(path.name + f".{os.getpid()}{PARTIAL_SUFFIX}")
        os.replace(path, partial)
        mf.fsync_dir(path.parent)
    try:
        return rebuild(partial, path, chunk_size_bytes, zstd)
    except BaseException:
        if not path.exists():  # put the original back under its own name: readers look for *.mcap
            os.replace(partial, path)
        raise


def _files_of(seg: Path, m: mf.Manifest) -> list[str]:
    names = [f.name for f in m.files]
    for p in sorted(seg.glob("*.mcap")) + sorted(seg.glob("*.mcap" + PARTIAL_SUFFIX)):
        base = p.name.removesuffix(PARTIAL_SUFFIX) if p.name.endswith(PARTIAL_SUFFIX) else p.name
        if base.endswith(".mcap") and base not in names and "." not in base[:-5]:
            names.append(base)
    return names


def repair_segment(seg: Path, chunk_size_bytes: int, zstd: int, damaged: bool = False) -> list[str]:
    """Repair a segment's unfinished files (and, with damaged, closed files that fail a full scan)."""
    m = mf.load(seg)
    lines: list[str] = []
    entries = {f.name: f for f in m.files}
    changed = m.status == mf.STATUS_RECORDING
    retry = False
    for name in _files_of(seg, m):
        path = seg / name
        if not path.exists() and not path.with_name(name + PARTIAL_SUFFIX).exists():
            entries.pop(name, None)  # announced in the manifest but never created
            changed = True
            continue
        try:
            force = damaged and path.exists() and scan(path).damaged
            res = repair_file(path, chunk_size_bytes, zstd, force=force)
        except LogFormatError as e:  # empty or not MCAP: nothing to recover, ever
            lines.append(f"{seg.name}/{name}: nothing to recover: {e}")
            old = entries.get(name) or mf.FileEntry(name)
            entries[name] = mf.FileEntry(name, mf.FILE_REPAIRED, path.stat().st_size if path.exists() else 0,
                                         None, note=f"unrecoverable: {e}"[:200]) if old.status == mf.FILE_WRITING else old
            continue
        except OSError as e:  # disk full or failing: leave it as it is, try again at the next start
            lines.append(f"{seg.name}/{name}: cannot repair now: {e.strerror or e}")
            retry = True
            continue
        if res is None:
            continue
        changed = True
        lines.append(res.line())
        r = res.report
        entries[name] = mf.FileEntry(name, mf.FILE_REPAIRED, res.size_bytes, None, r.t_first_ns,
                                     r.t_last_ns, r.messages,
                                     note=f"rebuilt from {name}{PARTIAL_SUFFIX}: {r.chunks_bad} bad chunk(s), "
                                          f"torn at {r.torn_at}", crc32=res.crc32)
    if not changed:
        return lines
    m.files = [entries[n] for n in sorted(entries)]
    if (m.status == mf.STATUS_RECORDING or lines) and not retry:
        last = [f.t_last_ns for f in m.files if f.t_last_ns is not None]
        if m.stop_t_mono_ns is None and last:
            m.stop_t_mono_ns = max(last)
        if not m.reason_stopped:
            m.reason_stopped = "unfinished at start-up (power cut or crash): repaired"
        m.status = mf.STATUS_REPAIRED
        m.repair = {"files": len(lines), "lines": lines}
    mf.save(seg, m)
    return lines


def repair_unfinished(log_dir: Path, chunk_size_bytes: int, zstd: int, skip: str | None = None,
                      damaged: bool = False) -> list[str]:
    """Repair every segment under log_dir left unfinished (with damaged: also every finished one
    with a damaged file, which costs a full read of every file); one line per repaired file."""
    lines: list[str] = []
    for seg in mf.segment_dirs(log_dir):
        if seg.name == skip:
            continue
        try:
            m = mf.load(seg)
        except Exception as e:  # a broken manifest must not stop the recorder from starting
            lines.append(f"{seg}: {e}")
            continue
        unfinished = m.status == mf.STATUS_RECORDING or any(f.status in (mf.FILE_WRITING, mf.FILE_SEALED)
                                                             for f in m.files)
        if unfinished or damaged:
            try:
                lines.extend(repair_segment(seg, chunk_size_bytes, zstd, damaged))
            except OSError as e:
                lines.append(f"{seg.name}: cannot repair now: {e.strerror or e}")
    return lines
