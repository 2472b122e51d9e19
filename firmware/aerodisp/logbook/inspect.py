"""Summaries of segments and files for `aerodisp logs list | info | verify`.

Finished, indexed files are summarised from their summary section (statistics, chunk index),
without decompressing anything; unfinished or damaged ones are scanned record by record."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from mcap.reader import make_reader

from aerodisp.logbook import manifest as mf
from aerodisp.logbook.paths import segment_files
from aerodisp.logbook.scan import LostSpan, ScanReport, is_indexed, scan


@dataclass
class FileInfo:
    path: Path
    size_bytes: int
    indexed: bool
    counts: dict[str, int] = field(default_factory=dict)
    t_first_ns: int | None = None
    t_last_ns: int | None = None
    gaps: list[tuple[int, int]] = field(default_factory=list)  # (t_from_ns, t_to_ns) with no data
    lost: list[LostSpan] = field(default_factory=list)
    torn_at: int | None = None
    chunks: int = 0

    @property
    def messages(self) -> int:
        return sum(self.counts.values())


def _gaps(spans: list[tuple[int, int]], gap_s: float) -> list[tuple[int, int]]:
    spans = sorted(spans)
    out = []
    for (_, end), (start, _) in zip(spans, spans[1:], strict=False):
        if start - end > gap_s * 1e9:
            out.append((end, start))
    return out


def file_info(path: Path, gap_s: float = 0.5, deep: bool = False) -> FileInfo:
    """From the index when the file has one (deep=False), else (or when deep) from a full scan."""
    if not deep and is_indexed(path):
        with open(path, "rb") as f:
            s = make_reader(f).get_summary()
        st = s.statistics
        topic = {cid: ch.topic for cid, ch in s.channels.items()}
        counts = {topic[c]: n for c, n in st.channel_message_counts.items()} if st else {}
        spans = [(ci.message_start_time, ci.message_end_time) for ci in s.chunk_indexes]
        t0 = st.message_start_time if st and st.message_count else None
        t1 = st.message_end_time if st and st.message_count else None
        return FileInfo(path, path.stat().st_size, True, counts, t0, t1, _gaps(spans, gap_s), chunks=len(spans))
    spans: list[tuple[int, int]] = []
    rep: ScanReport = scan(path, lambda _s, _c, m: spans.append((m.log_time, m.log_time)))
    return FileInfo(path, rep.size_bytes, rep.indexed, dict(rep.counts), rep.t_first_ns, rep.t_last_ns,
                    _gaps(spans, gap_s), rep.lost, rep.torn_at, rep.chunks_ok + rep.chunks_bad)


@dataclass
class SegmentInfo:
    path: Path
    manifest: mf.Manifest | None
    files: list[FileInfo]
    error: str = ""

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


def segment_info(seg: Path, gap_s: float = 0.5, deep: bool = False) -> SegmentInfo:
    try:
        m = mf.load(seg)
    except Exception as e:
        m, err = None, str(e)
    else:
        err = ""
    files = []
    for p in segment_files(seg):
        try:
            files.append(file_info(p, gap_s, deep))
        except Exception as e:  # one bad file must not hide the others
            err = f"{p.name}: {e}"
    return SegmentInfo(seg, m, files, err)
