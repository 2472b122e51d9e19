"""A record-level scanner over MCAP files that tolerates what power cuts and bad cards do.

mcap's own readers stop at the first damage (and make_reader returns nothing without a footer).
This walks the record framing (opcode u8, length u64, body), checks every chunk's CRC of its
uncompressed data, skips a chunk that fails (reporting the time span it covered), re-finds the
framing after garbage by searching for the next chunk that decodes with a valid CRC, and stops
cleanly at a torn end. Record bodies are parsed with mcap's own record classes; a record outside
a chunk that does not parse is a lost span like a bad chunk. Whatever the bytes, scan() returns a
report or raises LogFormatError (not an MCAP file at all), nothing else.
"""

from __future__ import annotations

import io
import mmap
import os
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Footer, Message, Schema
from mcap.stream_reader import get_chunk_data_stream

MAGIC = b"\x89MCAP0\r\n"
_HDR = 9  # opcode u8 + length u64
_FOOTER_LEN = _HDR + 20
_OPCODES = {int(o) for o in Opcode}
_OUTSIDE_CHUNKS = (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE)
_DATA_END_LEN = _HDR + 4
_COMPRESSIONS = (b"zstd", b"lz4", b"")
_CHUNK_FIXED = 8 + 8 + 8 + 4 + 4  # times, uncompressed size, crc, compression string length
_MAX_EXPANSION = 1024  # a chunk claiming to inflate more than this (and past 256 MiB) is damaged: never allocated
_MIN_INFLATE_LIMIT = 256 * 1024 * 1024


class LogFormatError(ValueError):
    """The path is not a readable MCAP log at all; the message is one line for the user."""


@dataclass
class LostSpan:
    offset: int
    length_bytes: int
    t_start_ns: int | None
    t_end_ns: int | None
    reason: str
    in_data: bool = True  # False: in the summary section (an index lost, no message)


@dataclass
class ScanReport:
    path: str
    size_bytes: int = 0
    footer_ok: bool = False
    indexed: bool = False  # footer points at a summary section (chunk index present)
    chunks_ok: int = 0
    chunks_bad: int = 0
    messages: int = 0
    orphan_messages: int = 0  # messages whose channel record was lost
    counts: dict[str, int] = field(default_factory=dict)
    t_first_ns: int | None = None
    t_last_ns: int | None = None
    lost: list[LostSpan] = field(default_factory=list)
    torn_at: int | None = None  # byte offset where the file stops mid-record / without footer
    good_end: int = 0  # end of the last intact record of the data section
    # every chunk record met: (offset, t_start_ns, t_end_ns, record length, uncompressed size), as its header says
    chunks: list[tuple[int, int | None, int | None, int, int | None]] = field(default_factory=list)
    footer_at: int | None = None  # offset of the footer record, when the walk reached one

    @property
    def damaged(self) -> bool:
        return bool(self.lost) or self.torn_at is not None or self.orphan_messages > 0


OnMessage = Callable[[Schema | None, Channel, Message], None]


def check_path(path: Path, require_magic: bool = True) -> int:
    """Size of an MCAP file at path, or LogFormatError naming what is wrong with it (with
    require_magic=False a damaged magic is let through: the records after it may still be intact)."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise LogFormatError(f"{path}: no such file or directory") from None
    except OSError as e:
        raise LogFormatError(f"{path}: cannot open: {e.strerror}") from None
    if not os.path.isfile(path):
        raise LogFormatError(f"{path}: not a regular file")
    if st.st_size == 0:
        raise LogFormatError(f"{path}: empty file (0 bytes), not an MCAP log")
    try:
        with open(path, "rb") as f:
            head = f.read(len(MAGIC))
    except OSError as e:
        raise LogFormatError(f"{path}: cannot read: {e.strerror}") from None
    if head != MAGIC and (require_magic or len(head) < len(MAGIC)):
        raise LogFormatError(f"{path}: not an MCAP file (bad magic {head[:8]!r})")
    return st.st_size


def footer_of(path: Path) -> Footer | None:
    """The footer, if the file ends with footer + magic (a cleanly closed or sealed file)."""
    try:
        size = os.path.getsize(path)
        if size < len(MAGIC) * 2 + _FOOTER_LEN:
            return None
        with open(path, "rb") as f:
            f.seek(size - len(MAGIC) - _FOOTER_LEN)
            tail = f.read()
    except OSError:
        return None
    if tail[-len(MAGIC):] != MAGIC or tail[0] != Opcode.FOOTER or struct.unpack_from("<Q", tail, 1)[0] != 20:
        return None
    return Footer(*struct.unpack_from("<QQI", tail, _HDR))


def is_indexed(path: Path) -> bool:
    f = footer_of(path)
    return f is not None and f.summary_start != 0


def _parse_chunk(body: bytes) -> Chunk:
    return Chunk.read(ReadDataStream(io.BytesIO(body)))


def _decode_chunk(body: bytes) -> list:
    """The records of one chunk, its CRC checked; raises on any damage: the CRC, but also header fields
    the CRC does not cover (data length, uncompressed size) that disagree with what is there. Never
    allocates more than a plausible chunk (the uncompressed size is the chunk's own claim)."""
    chunk = _parse_chunk(body)
    (clen,) = struct.unpack_from("<I", body, 28)
    (data_len,) = struct.unpack_from("<Q", body, _CHUNK_FIXED + clen)
    if data_len != len(body) - (_CHUNK_FIXED + clen + 8) or len(chunk.data) != data_len:
        raise ValueError("chunk data length disagrees with the record length")
    if chunk.uncompressed_size > max(_MIN_INFLATE_LIMIT, _MAX_EXPANSION * len(chunk.data)):
        raise ValueError(f"implausible uncompressed size {chunk.uncompressed_size}")
    stream, n = get_chunk_data_stream(chunk, validate_crc=True)
    if n != chunk.uncompressed_size:
        raise ValueError(f"{n} bytes inflated, the chunk says {chunk.uncompressed_size}")
    records: list = []
    while stream.count < n:  # as mcap's breakup_chunk, and the records must fill the chunk exactly
        op, length = stream.read1(), stream.read8()
        start = stream.count
        if op == Opcode.CHANNEL:
            records.append(Channel.read(stream))
        elif op == Opcode.MESSAGE:
            records.append(Message.read(stream, length))
        elif op == Opcode.SCHEMA:
            records.append(Schema.read(stream))
        else:
            stream.read(length)
        if stream.count != start + length or stream.count > n:
            raise ValueError(f"record (opcode 0x{op:02x}) overruns its length in the chunk")
    return records


def _plausible_chunk_at(mm: mmap.mmap, pos: int, size: int) -> bool:
    if pos + _HDR + _CHUNK_FIXED > size:
        return False
    (length,) = struct.unpack_from("<Q", mm, pos + 1)
    if length < _CHUNK_FIXED + 8 or pos + _HDR + length > size:
        return False
    (clen,) = struct.unpack_from("<I", mm, pos + _HDR + 28)
    if clen > 4:
        return False
    return bytes(mm[pos + _HDR + 32: pos + _HDR + 32 + clen]) in _COMPRESSIONS


class _Scanner:
    def __init__(self, path: Path, mm: mmap.mmap, size: int, on_message: OnMessage | None) -> None:
        self.mm, self.size, self.on_message = mm, size, on_message
        self.rep = ScanReport(path=str(path), size_bytes=size)
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}

    def _add_schema(self, s: Schema) -> None:
        self.schemas.setdefault(s.id, s)

    def _add_channel(self, c: Channel) -> None:
        self.channels.setdefault(c.id, c)

    def _message(self, m: Message) -> None:
        ch = self.channels.get(m.channel_id)
        if ch is None:
            self.rep.orphan_messages += 1
            return
        r = self.rep
        r.messages += 1
        r.counts[ch.topic] = r.counts.get(ch.topic, 0) + 1
        r.t_first_ns = m.log_time if r.t_first_ns is None else min(r.t_first_ns, m.log_time)
        r.t_last_ns = m.log_time if r.t_last_ns is None else max(r.t_last_ns, m.log_time)
        if self.on_message is not None:
            self.on_message(self.schemas.get(ch.schema_id), ch, m)

    def _chunk(self, pos: int, body: bytes) -> bool:
        """Decode one chunk record; False (and a lost span) when it is damaged."""
        t0 = t1 = size = None
        if len(body) >= 24:
            t0, t1, size = struct.unpack_from("<QQQ", body, 0)
        self.rep.chunks.append((pos, t0, t1, _HDR + len(body), size))
        try:
            records = _decode_chunk(body)
        except Exception as e:  # CRC mismatch, zstd error, truncated body: all mean "chunk lost"
            self.rep.chunks_bad += 1
            self.rep.lost.append(LostSpan(pos, _HDR + len(body), t0, t1, _why(e)))
            return False
        self.rep.chunks_ok += 1
        for rec in records:
            if isinstance(rec, Schema):
                self._add_schema(rec)
            elif isinstance(rec, Channel):
                self._add_channel(rec)
            elif isinstance(rec, Message):
                self._message(rec)
        return True

    def _resync(self, pos: int) -> int | None:
        """Next offset after `pos` where a chunk with a valid CRC starts, else the data section's end
        as the footer places it (the summary after the last chunk is still worth reading), or None."""
        mm, size = self.mm, self.size
        cand = pos + 1
        while True:
            cand = mm.find(b"\x06", cand, size)
            if cand < 0:
                return self._data_end_after(pos)
            if _plausible_chunk_at(mm, cand, size):
                (length,) = struct.unpack_from("<Q", mm, cand + 1)
                try:
                    _decode_chunk(mm[cand + _HDR: cand + _HDR + length])
                    return cand
                except Exception:
                    pass
            cand += 1

    def _data_end_after(self, pos: int) -> int | None:
        """Where DataEnd sits (just before the summary the footer points at), if that is after pos."""
        mm, size = self.mm, self.size
        foot = size - len(MAGIC) - _FOOTER_LEN
        if foot <= pos or bytes(mm[size - len(MAGIC):]) != MAGIC or mm[foot] != Opcode.FOOTER:
            return None
        (summary_start,) = struct.unpack_from("<Q", mm, foot + _HDR)
        at = (summary_start or foot) - _DATA_END_LEN
        if pos < at < size and mm[at] == Opcode.DATA_END and struct.unpack_from("<Q", mm, at + 1)[0] == 4:
            return at
        return None

    def _valid_end(self, end: int) -> bool:
        """Does a plausible record start at `end` (or the file end there)? After a damaged chunk, its
        length field is only believed if so; else the next chunk is searched for."""
        if end == self.size:
            return True
        if end + _HDR > self.size or self.mm[end] not in _OPCODES:
            return False
        (length,) = struct.unpack_from("<Q", self.mm, end + 1)
        return end + _HDR + length <= self.size

    def _record(self, op: int, body: bytes, length: int) -> None:
        """One record outside a chunk; raises if it does not parse."""
        stream = ReadDataStream(io.BytesIO(body))
        if op == Opcode.SCHEMA:
            self._add_schema(Schema.read(stream))
        elif op == Opcode.CHANNEL:
            self._add_channel(Channel.read(stream))
        elif op == Opcode.MESSAGE:
            self._message(Message.read(stream, length))

    def _footer_after(self, pos: int) -> int | None:
        """The footer's offset, if the file ends with footer + magic after pos."""
        foot = self.size - len(MAGIC) - _FOOTER_LEN
        mm = self.mm
        if foot > pos and bytes(mm[self.size - len(MAGIC):]) == MAGIC and mm[foot] == Opcode.FOOTER:
            return foot
        return None

    def _at_footer(self, pos: int, op: int, length: int) -> bool:
        return op == Opcode.FOOTER and length == 20 and pos == self.size - len(MAGIC) - _FOOTER_LEN

    def run(self) -> ScanReport:
        mm, size, rep = self.mm, self.size, self.rep
        pos = len(MAGIC)
        in_data = True
        last_t = None
        while pos < size:
            if pos + _HDR > size:
                rep.torn_at = pos
                break
            op = mm[pos]
            (length,) = struct.unpack_from("<Q", mm, pos + 1)
            end = pos + _HDR + length
            if op not in _OPCODES or end > size or (op == Opcode.FOOTER and not self._at_footer(pos, op, length)):
                # framing lost: on to the next intact chunk (in the data section) or the footer (in the summary)
                nxt = self._resync(pos) if in_data else self._footer_after(pos)
                if nxt is None:
                    rep.torn_at = pos
                    break
                what = "unreadable bytes" if in_data else "unreadable summary"
                rep.lost.append(LostSpan(pos, nxt - pos, last_t if in_data else None, None,
                                         f"{what} (opcode 0x{op:02x})", in_data))
                pos = nxt
                continue
            body = mm[pos + _HDR: end]  # a copy: a memoryview would pin the mmap open if a callback raises
            if op == Opcode.CHUNK:
                if self._chunk(pos, body):
                    last_t = rep.t_last_ns
                elif not self._valid_end(end):  # its length is damaged too: find the next chunk
                    nxt = self._resync(pos)
                    rep.lost[-1].length_bytes = (size if nxt is None else nxt) - pos
                    if nxt is None:
                        rep.torn_at = pos
                        break
                    pos = nxt
                    continue
            elif op == Opcode.FOOTER:
                footer = Footer(*struct.unpack_from("<QQI", body, 0))
                rep.footer_ok = bytes(mm[end:end + len(MAGIC)]) == MAGIC
                rep.indexed = rep.footer_ok and footer.summary_start != 0
                rep.footer_at = pos
                if in_data:
                    rep.good_end = pos
                pos = end
                break
            elif op == Opcode.DATA_END:
                in_data = False
            elif op in _OUTSIDE_CHUNKS and (in_data or op != Opcode.MESSAGE):
                try:
                    self._record(op, body, length)
                except Exception as e:  # garbage with a valid opcode: as lost as a bad chunk
                    rep.lost.append(LostSpan(pos, end - pos, last_t if in_data else None, None,
                                             f"unreadable record (opcode 0x{op:02x}): {_why(e)}", in_data))
            pos = end
            if in_data:
                rep.good_end = pos
        if not rep.footer_ok and rep.torn_at is None:
            rep.torn_at = pos
        return rep


def _why(e: Exception) -> str:
    name = type(e).__name__
    if name == "CRCValidationError":
        return "CRC mismatch"
    return f"{name}: {str(e).splitlines()[0] if str(e) else 'undecodable'}"


def scan(path: str | Path, on_message: OnMessage | None = None, require_magic: bool = True) -> ScanReport:
    """Walk every record of the file; LogFormatError if it is not an MCAP file at all (with
    require_magic=False, a file whose magic is damaged is walked as well)."""
    path = Path(path)
    size = check_path(path, require_magic)
    with open(path, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        return _Scanner(path, mm, size, on_message).run()
