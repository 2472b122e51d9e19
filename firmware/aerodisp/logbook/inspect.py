"""What a segment or a log file holds and what is wrong with it: for `logs list | info | verify`,
for `logs repair`, which does what `plan()` decides and nothing else (so `info` recommends exactly what
`repair` will do), and for `process`, which counts the spans known lost in its coverage.

The file itself is read, not only its manifest entry. Shallow checks (the default: no chunk is
decompressed, cheap enough for a card full of flights): the file exists and is not empty, starts with
the MCAP magic, ends with footer + magic, its summary's CRC holds, its index ends where the data
section ends, and its size and message count are the manifest's. A file without a usable index is
scanned record by record (that is the only way to know what it holds). deep=True also reads every
chunk (the CRC of its data), compares the chunks found with the index, and the whole file's CRC-32 with
the manifest's: a byte changed anywhere in a closed file is found.

File states, from good to worst: whole; recording (a running recorder holds the segment); unfinished
(left by a crash or a write error, the recorder's own repair case); truncated (shorter than when it was
closed, or no footer); damaged (bytes changed: lost chunks, bad summary, CRC-32 or size mismatch);
empty; missing. Every state but whole and recording comes with problems, one line each naming the byte
offsets and the time span lost, and an action for `logs repair`.
"""

from __future__ import annotations

import os
import stat
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

from mcap.reader import make_reader

from aerodisp.config import ConfigError
from aerodisp.logbook import manifest as mf
from aerodisp.logbook.digests import file_digests
from aerodisp.logbook.paths import PARTIAL_SUFFIX
from aerodisp.logbook.scan import MAGIC, LogFormatError, LostSpan, ScanReport, check_path, footer_of, scan

WHOLE, RECORDING, UNFINISHED, TRUNCATED, DAMAGED, EMPTY, MISSING = (
    "whole", "recording", "unfinished", "truncated", "damaged", "empty", "missing")
_RANK = {s: i for i, s in enumerate((WHOLE, RECORDING, UNFINISHED, TRUNCATED, DAMAGED, EMPTY, MISSING))}

# What `logs repair` does with a file (plan() decides; repair.py follows)
KEEP = "keep"  # nothing to do: whole, or being recorded
REBUILD = "rebuild"  # rebuild from every intact chunk into an indexed file; what is lost stays lost
REFRESH = "refresh"  # the file is whole, its manifest entry was never completed: complete it
FORGET = "forget"  # announced in the manifest but never created: drop the entry
CANNOT = "cannot"  # nothing readable is left: repair can only say so

_FOOTER_RECORD = 9 + 20
_DATA_END_RECORD = 9 + 4
_OUR_LIBRARY = "aerodisp/"  # files we wrote: their index must end exactly where the data section does


def span_text(t0: int | None, t1: int | None) -> str:
    """', t=12.345..13.000 s (0.655 s)' on the host monotonic clock, as far as it is known."""
    if t0 is None and t1 is None:
        return ", time unknown"
    a = f"{t0 / 1e9:.3f}" if t0 is not None else "?"
    b = f"{t1 / 1e9:.3f}" if t1 is not None else "?"
    dur = f" ({(t1 - t0) / 1e9:.3f} s)" if t0 is not None and t1 is not None and t1 >= t0 else ""
    return f", t={a}..{b} s{dur}"


def lost_text(x: LostSpan) -> str:
    return f"lost {x.length_bytes} bytes at offset {x.offset}: {x.reason}{span_text(x.t_start_ns, x.t_end_ns)}"


@dataclass
class FileInfo:
    path: Path
    size_bytes: int
    indexed: bool
    counts: dict[str, int] = field(default_factory=dict)
    t_first_ns: int | None = None
    t_last_ns: int | None = None
    gaps: list[tuple[int, int]] = field(default_factory=list)  # (t_from_ns, t_to_ns) with no data
    lost: list[LostSpan] = field(default_factory=list)  # what this file has lost, as far as it can be told
    torn_at: int | None = None
    chunks: int = 0
    state: str = WHOLE
    problems: list[str] = field(default_factory=list)  # one line each
    notes: list[str] = field(default_factory=list)  # worth knowing, not damage
    action: str = KEEP  # plan(): what `logs repair` does with it
    deep: bool = False  # CRCs were read
    deep_only: bool = False  # every problem needed the deep checks (repair them with `logs repair --damaged`)
    entry: mf.FileEntry | None = None
    listed: bool = True
    repaired_lost: list[LostSpan] = field(default_factory=list)  # lost before an earlier repair (from the manifest)
    readable: int | None = None  # messages a scan could read (None: not scanned)
    on_disk: str = "file"  # file | partial (only the original an interrupted repair kept) | never | gone
    walkable: bool = True  # the scanner can walk it (repair can rebuild from it)
    stale_entry: bool = False  # whole, but its manifest entry still says "writing"
    _shallow_problems: int = field(default=0, repr=False)

    @property
    def messages(self) -> int:
        return sum(self.counts.values())

    @property
    def whole(self) -> bool:
        return self.state == WHOLE

    def brief(self) -> str:
        """One phrase for `logs list`: the state and what is lost (where, when), else the first problem."""
        if self.lost:
            more = len(self.lost) - 1
            total = sum(x.length_bytes for x in self.lost)
            what = lost_text(self.lost[0]) + (f" (+{more} more, {total} bytes in all)" if more else "")
        else:
            what = self.problems[0] if self.problems else ", ".join(self.notes)
        return f"{self.path.name} {self.state}: {what}"

    def bad(self, state: str, problem: str, deep: bool = False) -> None:
        if _RANK[state] > _RANK[self.state]:
            self.state = state
        self.problems.append(problem)
        self._shallow_problems += not deep
        self.deep_only = self._shallow_problems == 0


def plan(fi: FileInfo) -> str:
    """What `logs repair` does with this file: the one decision, reported by `logs info` and followed
    by repair (repair.repair_segment)."""
    if fi.state in (WHOLE, RECORDING):
        return KEEP
    if fi.on_disk == "partial":
        return REBUILD  # an interrupted repair: start again from the kept original
    if fi.on_disk == "never":
        return FORGET
    if fi.state in (MISSING, EMPTY) or not fi.walkable:
        return CANNOT
    if fi.stale_entry and fi.state == UNFINISHED and len(fi.problems) == 1:
        return REFRESH
    return REBUILD


def advice(fi: FileInfo, repair_path: str) -> str:
    """What `logs info` says about repair, as `logs repair` will do it."""
    cmd = f"aerodisp logs repair {'--damaged ' if fi.deep_only else ''}{repair_path}"
    return {
        KEEP: "",
        REBUILD: f"repair: `{cmd}` rebuilds it from its intact chunks into an indexed file (the original is kept "
                 f"as {fi.path.name}{PARTIAL_SUFFIX}; what is lost stays lost)",
        REFRESH: f"repair: `{cmd}` completes its manifest entry (the file itself is whole)",
        FORGET: f"repair: `{cmd}` removes it from the manifest (nothing was ever written to it)",
        CANNOT: "repair cannot recover it: nothing readable is left on disk",
    }[fi.action]


def _gaps(spans: list[tuple[int, int]], gap_s: float) -> list[tuple[int, int]]:
    spans = sorted(spans)
    out = []
    for (_, end), (start, _) in zip(spans, spans[1:], strict=False):
        if start - end > gap_s * 1e9:
            out.append((end, start))
    return out


def file_info(path: Path, gap_s: float = 0.5, deep: bool = False, entry: mf.FileEntry | None = None,
              report: ScanReport | None = None) -> FileInfo:
    """One file, from its index when it has a sound one, else (or when deep) from a full scan;
    `report` is a scan already made (process reads every file anyway). LogFormatError (one line) when
    the path is not an MCAP file at all: missing, empty, bad magic."""
    check_path(path)
    return _assess(Path(path), entry, gap_s, deep, report, listed=entry is not None)


def _assess(path: Path, entry: mf.FileEntry | None, gap_s: float, deep: bool, report: ScanReport | None,
            listed: bool, scan_unindexed: bool = True) -> FileInfo:
    fi = FileInfo(path, 0, False, entry=entry, listed=listed, deep=deep)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        _absent(fi)
        fi.action = plan(fi)
        return fi
    except OSError as e:
        return _unreadable(fi, f"cannot read it: {e.strerror}")
    if not stat.S_ISREG(st.st_mode):
        return _unreadable(fi, "not a regular file")
    fi.size_bytes = st.st_size
    if fi.size_bytes == 0:
        _empty(fi)
        fi.action = plan(fi)
        return fi
    try:
        with open(path, "rb") as f:
            head = f.read(len(MAGIC))
    except OSError as e:
        return _unreadable(fi, f"cannot read it: {e.strerror}")
    if len(head) < len(MAGIC):
        return _unreadable(fi, f"only {fi.size_bytes} bytes: not even an MCAP header")
    if head != MAGIC:
        fi.bad(DAMAGED, f"bad magic {head!r} at offset 0: other MCAP readers refuse the file")
    summary = _ends(fi)
    rep = report
    if rep is None and (deep or (not fi.indexed and scan_unindexed)):
        try:
            rep = scan(path, require_magic=False)
        except LogFormatError as e:
            return _unreadable(fi, str(e).removeprefix(f"{path}: "))
    if rep is not None:
        _absorb(fi, rep, summary, gap_s)
    elif summary is not None:
        _from_summary(fi, summary, gap_s)
    _against_entry(fi, deep)
    fi.action = plan(fi)
    return fi


def _unreadable(fi: FileInfo, why: str) -> FileInfo:
    fi.bad(DAMAGED, why)
    fi.walkable = False
    fi.action = plan(fi)
    return fi


def _absent(fi: FileInfo) -> None:
    e = fi.entry
    partial = fi.path.with_name(fi.path.name + PARTIAL_SUFFIX)
    if partial.exists():
        fi.on_disk = "partial"
        fi.bad(UNFINISHED, f"a repair was interrupted: only the original, kept as {partial.name}, is on disk")
    elif e is None or (e.status == mf.FILE_WRITING and e.size_bytes is None):
        fi.on_disk = "never"
        fi.bad(UNFINISHED, "announced in the manifest but never created (the recorder stopped first): nothing "
                           "was written to it")
    else:
        fi.on_disk = "gone"
        size = f"{e.size_bytes} bytes" if e.size_bytes is not None else "size unknown"
        msgs = f", {e.messages} messages" if e.messages is not None else ""
        fi.bad(MISSING, f"listed in the manifest ({e.status}, {size}{msgs}) but not on disk: all of it is lost"
                        f"{span_text(e.t_first_ns, e.t_last_ns)}")
        fi.lost.append(LostSpan(0, e.size_bytes or 0, e.t_first_ns, e.t_last_ns, "file missing"))


def _empty(fi: FileInfo) -> None:
    e = fi.entry
    if e is not None and e.status == mf.FILE_WRITING:
        fi.bad(EMPTY, "empty (0 bytes): the recorder stopped before its first sync (what it held then is lost, "
                      "time unknown)")
        return
    if e is not None and e.size_bytes:
        msgs = f" with {e.messages} messages" if e.messages is not None else ""
        fi.bad(EMPTY, f"empty (0 bytes), closed at {e.size_bytes} bytes{msgs}: all of it is lost"
                      f"{span_text(e.t_first_ns, e.t_last_ns)}")
        fi.lost.append(LostSpan(0, e.size_bytes, e.t_first_ns, e.t_last_ns, "file emptied"))
        return
    fi.bad(EMPTY, "empty (0 bytes): not an MCAP log")


def _ends(fi: FileInfo):
    """Check the footer and the summary; the summary when both are sound (fi.indexed), else None."""
    e = fi.entry
    writing = e is not None and e.status == mf.FILE_WRITING
    footer = footer_of(fi.path)
    if footer is None:
        if writing:
            fi.bad(UNFINISHED, "no footer: the recorder stopped while writing it (crash or power cut)")
        else:
            fi.bad(TRUNCATED, "no footer: the file ends early (truncated)")
        return None
    if footer.summary_start == 0:
        if e is None or e.status == mf.FILE_SEALED or writing:
            fi.bad(UNFINISHED, "no index (sealed after a write error): readable, but slow for other tools")
        else:
            fi.bad(DAMAGED, f"no index, though the manifest says it was {e.status} with one")
        return None
    summary, why = _summary(fi.path, fi.size_bytes, footer)
    if summary is None:
        fi.bad(DAMAGED, f"summary section damaged ({why}): its index cannot be trusted; the data before it is "
                        "checked chunk by chunk")
        return None
    fi.indexed = True
    return summary


def _summary(path: Path, size: int, footer):
    """(Summary, "") when the summary section is sound, else (None, why)."""
    foot = size - len(MAGIC) - _FOOTER_RECORD
    s0 = footer.summary_start
    if not len(MAGIC) + _DATA_END_RECORD <= s0 <= foot:
        return None, f"the footer places it at byte {s0}, outside the file's {size} bytes"
    try:
        with open(path, "rb") as f:
            f.seek(s0 - _DATA_END_RECORD)
            data_end = f.read(_DATA_END_RECORD)
            covered = f.read(foot + 9 + 16 - s0)  # the summary, then the footer up to its CRC field
            if footer.summary_crc and zlib.crc32(covered) != footer.summary_crc:
                return None, "CRC mismatch"
            f.seek(0)
            summary = make_reader(f).get_summary()
            library = _library(f)
    except OSError as e:
        return None, f"unreadable: {e.strerror}"
    except Exception as e:  # a summary that does not parse, whatever mcap raises for it
        return None, f"unreadable: {type(e).__name__}"
    if summary is None:
        return None, "unreadable"
    if data_end[0] != 0x0F or struct.unpack_from("<Q", data_end, 1)[0] != 4:
        return None, "no DataEnd record right before it"
    data_end_at = s0 - _DATA_END_RECORD
    ends = [ci.chunk_start_offset + ci.chunk_length + ci.message_index_length for ci in summary.chunk_indexes]
    if any(ci.chunk_start_offset < len(MAGIC) for ci in summary.chunk_indexes) or any(x > data_end_at for x in ends):
        return None, "its index points outside the data section"
    if library.startswith(_OUR_LIBRARY) and ends and max(ends) != data_end_at:
        return None, f"its index ends at byte {max(ends)}, the data section at {data_end_at} (bytes added or removed)"
    st = summary.statistics
    if st is not None and st.chunk_count != len(summary.chunk_indexes):
        return None, f"statistics count {st.chunk_count} chunks, the index {len(summary.chunk_indexes)}"
    return summary, ""


def _library(f) -> str:
    """The header's library string ('' when it does not parse)."""
    f.seek(len(MAGIC))
    head = f.read(9 + 4 + 256 + 4 + 256)
    try:
        if head[0] != 0x01:
            return ""
        (n,) = struct.unpack_from("<I", head, 9)
        (m,) = struct.unpack_from("<I", head, 13 + n)
        return head[17 + n: 17 + n + m].decode("utf-8", "replace")
    except (struct.error, IndexError):
        return ""


def _from_summary(fi: FileInfo, s, gap_s: float) -> None:
    st = s.statistics
    topic = {cid: ch.topic for cid, ch in s.channels.items()}
    fi.counts = {topic.get(c, f"channel {c}"): n for c, n in st.channel_message_counts.items()} if st else {}
    spans = [(ci.message_start_time, ci.message_end_time) for ci in s.chunk_indexes]
    if st and st.message_count:
        fi.t_first_ns, fi.t_last_ns = st.message_start_time, st.message_end_time
    fi.gaps = _gaps(spans, gap_s)
    fi.chunks = len(spans)


def _absorb(fi: FileInfo, rep: ScanReport, summary, gap_s: float) -> None:
    """What a full scan found; with a sound summary, also whether the two agree."""
    bad = {x.offset for x in rep.lost}
    if summary is not None:
        _from_summary(fi, summary, gap_s)
    else:
        fi.counts = dict(rep.counts)
        fi.t_first_ns, fi.t_last_ns = rep.t_first_ns, rep.t_last_ns
        fi.gaps = _gaps([(t0, t1) for off, t0, t1, *_ in rep.chunks if off not in bad and t0 is not None], gap_s)
        fi.chunks = len(rep.chunks)
    fi.torn_at = rep.torn_at
    fi.readable = rep.messages
    deep = summary is not None  # with a sound index, only reading the chunks could find these
    for x in rep.lost:
        fi.lost.append(x)
        fi.bad(DAMAGED, lost_text(x), deep=deep)
    if rep.orphan_messages:
        fi.bad(DAMAGED, f"{rep.orphan_messages} messages of channels whose definition was lost", deep=deep)
    if rep.torn_at is not None:
        state = UNFINISHED if fi.state == UNFINISHED else TRUNCATED
        fi.bad(state, f"torn end at byte {rep.torn_at} of {rep.size_bytes}: everything before it is readable"
                      f" ({rep.messages} messages)")
    if summary is None:
        return
    indexed = {ci.chunk_start_offset: (ci.message_start_time, ci.message_end_time, ci.chunk_length,
                                       ci.uncompressed_size) for ci in summary.chunk_indexes}
    found = {off: rest for off, *rest in rep.chunks}
    if set(found) != set(indexed):
        extra, gone = len(set(found) - set(indexed)), len(set(indexed) - set(found))
        fi.bad(DAMAGED, f"the data section does not match its index: {len(found)} chunks found, {len(indexed)} "
                        f"indexed ({extra} not in the index, {gone} not found)", deep=True)
    else:
        moved = [off for off, head in found.items() if off not in bad and tuple(head) != indexed[off]]
        if moved:
            fi.bad(DAMAGED, f"chunk at offset {moved[0]}: its header (times, sizes) differs from the index's "
                            f"({len(moved)} chunk(s))", deep=True)
    st = summary.statistics
    if st is not None and not rep.lost and rep.messages != st.message_count:
        fi.bad(DAMAGED, f"{rep.messages} messages read, the index counts {st.message_count}", deep=True)


def _against_entry(fi: FileInfo, deep: bool) -> None:
    """Compare with what the manifest says the file was when it was closed."""
    e = fi.entry
    if e is None:
        return
    finished = e.status in (mf.FILE_CLOSED, mf.FILE_SEALED, mf.FILE_REPAIRED)
    if finished and e.size_bytes is not None and fi.size_bytes != e.size_bytes:
        gone = e.size_bytes - fi.size_bytes
        if gone > 0:
            last = fi.t_last_ns if fi.t_last_ns is not None and not fi.indexed else None
            start = fi.torn_at if fi.torn_at is not None else fi.size_bytes  # the torn record is lost as well
            fi.lost.append(LostSpan(start, e.size_bytes - start, last, e.t_last_ns, "truncated"))
            fi.bad(TRUNCATED, f"{fi.size_bytes} bytes on disk, {e.size_bytes} when it was closed: the last {gone} "
                              f"bytes are gone, and all from byte {start} is unreadable{span_text(last, e.t_last_ns)}")
        else:
            fi.bad(DAMAGED, f"{fi.size_bytes} bytes on disk, {e.size_bytes} when it was closed: {-gone} bytes "
                            "added or replaced")
    elif deep and finished and (e.crc32 or e.sha256) and fi.walkable:
        crc, sha = file_digests(fi.path, sha256=bool(e.sha256))  # one read for both
        if e.crc32 and crc != e.crc32:
            fi.bad(DAMAGED, f"crc32 {crc} differs from the manifest's {e.crc32}: bytes changed since it was closed",
                   deep=True)
        if e.sha256 and sha != e.sha256:
            fi.bad(DAMAGED, "sha256 differs from the manifest's: bytes changed since it was served", deep=True)
    if fi.indexed and finished and e.messages is not None and not fi.lost and fi.messages != e.messages:
        fi.bad(DAMAGED, f"{fi.messages} messages in its index, {e.messages} in the manifest")
    if e.status == mf.FILE_WRITING and fi.indexed:
        fi.stale_entry = True
        fi.bad(UNFINISHED, "closed with its index, but the manifest entry was never completed (the recorder "
                           "stopped right after)")
    if e.status == mf.FILE_REPAIRED and e.note:
        fi.notes.append(e.note)


@dataclass
class SegmentInfo:
    path: Path
    manifest: mf.Manifest | None
    files: list[FileInfo]
    error: str = ""
    live: bool = False
    notes: list[str] = field(default_factory=list)  # segment-wide: records not written, fields nulled, drops

    @property
    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for f in self.files:
            for k, v in f.counts.items():
                out[k] = out.get(k, 0) + v
        return out

    @property
    def size_bytes(self) -> int:
        return sum(f.size_bytes for f in self.files)

    @property
    def duration_s(self) -> float:
        ts = [t for f in self.files for t in (f.t_first_ns, f.t_last_ns) if t is not None]
        return (max(ts) - min(ts)) / 1e9 if ts else 0.0

    @property
    def gaps(self) -> list[tuple[int, int]]:
        """Gaps inside files and between consecutive files."""
        out = [g for f in self.files for g in f.gaps]
        for a, b in zip(self.files, self.files[1:], strict=False):
            if a.t_last_ns is not None and b.t_first_ns is not None and b.t_first_ns - a.t_last_ns > 0.5e9:
                out.append((a.t_last_ns, b.t_first_ns))
        return sorted(out)

    @property
    def unfinished(self) -> bool:
        """Left as "recording" by a recorder that is gone: repair finishes it."""
        return self.manifest is not None and self.manifest.status == mf.STATUS_RECORDING and not self.live

    @property
    def state(self) -> str:
        states = [f.state for f in self.files] + [UNFINISHED if self.unfinished else WHOLE]
        if self.live:
            states.append(RECORDING)
        if self.error:
            states.append(DAMAGED)
        return max(states, key=_RANK.__getitem__)

    @property
    def status(self) -> str:
        """One word for `logs list`: the manifest's status when everything is whole, else the worst state."""
        state = self.state
        if state != WHOLE:
            return state
        return self.manifest.status if self.manifest else "?"

    @property
    def needs_repair(self) -> bool:
        return self.unfinished or any(f.action in (REBUILD, REFRESH, FORGET) for f in self.files)

    @property
    def lost(self) -> list[LostSpan]:
        return [x for f in self.files for x in (*f.lost, *f.repaired_lost)]

    def brief(self) -> list[str]:
        """Short phrases for `logs list`: every file that is not whole, and every loss the manifest counts."""
        out = [f.brief() for f in self.files if f.state not in (WHOLE, RECORDING)]
        out += [f"{f.path.name}: {len(f.repaired_lost)} span(s) lost before its repair" for f in self.files
                if f.repaired_lost]
        out += [f"{f.path.name} not in the manifest" for f in self.files if not f.listed]
        if self.error:
            out.append(self.error)
        m = self.manifest
        if m is None:
            return out
        out += [f"{n} {name} record(s) not written" for name, n in sorted(_counts(m.records_unwritable).items())]
        out += [f"{key} null in {n} record(s)" for key, n in sorted(_counts(m.fields_nulled).items())]
        q = _counts(m.queue_dropped)
        if q.get("records") or q.get("frames"):
            out.append(f"queue full: {q.get('records', 0)} records, {q.get('frames', 0)} frames dropped")
        if self.unfinished:
            out.append("not finished by its recorder")
        return out


def segment_info(seg: Path, gap_s: float = 0.5, deep: bool = False, scans: dict[Path, ScanReport] | None = None,
                 scan_unindexed: bool = True, locked_by_caller: bool = False) -> SegmentInfo:
    """Every file of a segment: those the manifest lists (present or not) and any others on disk.
    Never raises for what is on disk; a segment without a readable manifest is reported as such.
    locked_by_caller: the caller holds the segment's lock (repair), so it is not live."""
    seg = Path(seg)
    try:
        m: mf.Manifest | None = mf.load(seg)
        err = ""
    except ConfigError as e:
        m, err = None, str(e)
    entries = {f.name: f for f in m.files} if m else {}
    names = list(entries)
    on_disk = sorted(p.name for p in seg.glob("*.mcap"))
    names += [n for n in on_disk if n not in entries]
    names += sorted({p.name.removesuffix(PARTIAL_SUFFIX) for p in seg.glob("*.mcap" + PARTIAL_SUFFIX)} - set(names))
    live = not locked_by_caller and mf.is_live(seg)
    files = []
    for name in names:
        entry = entries.get(name)
        path = seg / name
        report = (scans or {}).get(path)
        if live and entry is not None and entry.status == mf.FILE_WRITING:
            fi = FileInfo(path, path.stat().st_size if path.exists() else 0, False, entry=entry, state=RECORDING)
            fi.notes.append("being written by a running recorder")
        else:
            try:
                fi = _assess(path, entry, gap_s, deep, report, listed=entry is not None or m is None,
                             scan_unindexed=scan_unindexed)
            except Exception as e:  # a check that fails is damage it could not describe, never "whole"
                fi = FileInfo(path, 0, False, entry=entry)
                _unreadable(fi, f"cannot be checked: {type(e).__name__}: {e}")
        if not fi.listed:
            fi.notes.append("not listed in the manifest (not written there by the recorder)")
        files.append(fi)
    si = SegmentInfo(seg, m, files, err, live)
    if m is not None:
        _manifest_notes(si, m)
    return si


def _counts(d) -> dict[str, int]:
    """A manifest's count table, whatever a hand-edited manifest holds instead."""
    if not isinstance(d, dict):
        return {}
    return {str(k): v for k, v in d.items() if isinstance(v, int)}


def _manifest_notes(si: SegmentInfo, m: mf.Manifest) -> None:
    for name, n in sorted(_counts(m.records_unwritable).items()):
        si.notes.append(f"{n} {name} record(s) could not be written at all (no valid time, or not encodable): "
                        "not in the log")
    for key, n in sorted(_counts(m.fields_nulled).items()):
        si.notes.append(f"{key} was logged as null in {n} record(s): its value could not be encoded")
    q = _counts(m.queue_dropped)
    if q.get("records") or q.get("frames"):
        si.notes.append(f"recorder queue full: {q.get('records', 0)} records and {q.get('frames', 0)} frames dropped")
    if si.unfinished:
        si.notes.append("the recorder stopped without finishing this segment (crash or power cut): "
                        "`aerodisp logs repair` finishes it")
    lost = m.repair.get("lost") if isinstance(m.repair, dict) else None
    by_name = {f.path.name: f for f in si.files}
    for name, spans in lost.items() if isinstance(lost, dict) else ():
        fi = by_name.get(name)
        if fi is None or not isinstance(spans, list):
            continue
        for d in spans:
            try:
                x = LostSpan(int(d["offset"]), int(d["length_bytes"]), d.get("t_start_ns"), d.get("t_end_ns"),
                             str(d.get("reason", "")), bool(d.get("in_data", True)))
            except (KeyError, TypeError, ValueError, AttributeError):
                continue
            fi.repaired_lost.append(x)
            fi.notes.append(f"before its repair: {lost_text(x)}")


def file_in_segment(path: Path, gap_s: float = 0.5, deep: bool = False) -> FileInfo | None:
    """The file's info with its manifest entry, when it belongs to a segment (else None)."""
    path = Path(path)
    if not (path.parent / mf.MANIFEST).exists():
        return None
    si = segment_info(path.parent, gap_s, deep)
    return next((f for f in si.files if f.path.name == path.name), None)
