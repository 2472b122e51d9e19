"""Two shims over mcap 1.6.0's writer internals (pinned; on another version neither is installed and
the stock writer runs unchanged, only slower and at zstd level 3).

1. The zstd level of the chunks mcap's writer compresses.

mcap 1.6.0's `Writer._Writer__finalize_chunk` calls `zstandard.compress(chunk_data)` through the
module global `mcap.writer.zstandard`, always at level 3. Level 1 costs about half the CPU for about
2 % more bytes, so we replace that global with a shim whose `compress` uses a per-thread level:
the logbook's writer thread asks for its configured level, every other thread (and any other user
of mcap in the process) keeps mcap's level 3. Pinned to mcap 1.6.0: on another version the shim is
not installed and chunks stay at level 3 (`shim_active()` says so, the recorder reports it).
tests/unit/test_logbook_shims.py proves the chunks are byte-identical to zstandard level 1 output.

2. A faster ChunkBuilder.add_message (and message index records): one struct.pack per record
instead of a pack and a write per field plus a seek back for the length (mcap's RecordBuilder);
byte-identical output (tested), about 3x less CPU per message. Its records go into one reused
buffer (_ChunkBuffer) instead of a BytesIO per chunk: a message header is packed in place, and an
image is encoded straight into its place in the chunk (FastAdd.reserve), so its pixels are copied
once, from the frame into the chunk that zstd then reads (no message buffer, no BytesIO copy, no
growing and reallocating per chunk).

3. A faster Writer.__finalize_chunk (FastAdd installs it on its writer): the chunk record and its
message indexes packed by struct and handed to the file in one writev, instead of mcap's record
objects, a RecordBuilder per record and three writes; byte-identical (tested). It was ~95 us a
chunk, 2.5 ms per second of data.

4. The CRC-32 of every chunk (mcap.writer's module global `zlib`, used only for `crc32`): the same
IEEE CRC-32 from ISA-L (carry-less multiply, >10x zlib's speed), when `isal` is importable. It was
~4 ms of the writer's CPU per second of data; the value is identical (tested), so every reader checks it.
"""

from __future__ import annotations

import struct
import threading
import zlib
from importlib.metadata import PackageNotFoundError, version

import numpy as np
import zstandard

try:
    from isal.isal_zlib import crc32
except ImportError:  # the pinned dependency is missing: zlib's CRC, same values, slower
    crc32 = zlib.crc32

PINNED_MCAP = "1.6.0"
MCAP_DEFAULT_LEVEL = 3


class _LevelledZstd:
    """Stands in for the `zstandard` module inside mcap.writer (only `compress` is used there)."""

    def __init__(self) -> None:
        self._local = threading.local()

    def set_level(self, level: int) -> None:
        self._local.level = level
        self._local.cctx = zstandard.ZstdCompressor(level=level)

    def level(self) -> int:
        return getattr(self._local, "level", MCAP_DEFAULT_LEVEL)

    def compress(self, data: bytes, level: int | None = None) -> bytes:
        cctx = getattr(self._local, "cctx", None)
        if level is not None or cctx is None:
            return zstandard.compress(data, MCAP_DEFAULT_LEVEL if level is None else level)
        return cctx.compress(data)

    def __getattr__(self, name: str):  # anything else mcap might touch: the real module
        return getattr(zstandard, name)


class _FastCrcZlib:
    """Stands in for the `zlib` module inside mcap.writer: crc32 from ISA-L, anything else zlib's."""

    crc32 = staticmethod(crc32)

    def __getattr__(self, name: str):
        return getattr(zlib, name)


_SHIM = _LevelledZstd()
_installed = False


def _mcap_version() -> str:
    try:
        return version("mcap")
    except PackageNotFoundError:
        return "unknown"


def install() -> bool:
    """Install the shim into mcap.writer once; True when active."""
    global _installed
    if _installed:
        return True
    import mcap.writer

    if _mcap_version() != PINNED_MCAP or getattr(mcap.writer, "zstandard", None) is not zstandard:
        return False
    mcap.writer.zstandard = _SHIM
    if getattr(mcap.writer, "zlib", None) is zlib:
        mcap.writer.zlib = _FastCrcZlib()
    _installed = True
    return True


def shim_active() -> bool:
    return _installed


def use_level_in_this_thread(level: int) -> int:
    """Make chunks finalized by the calling thread use `level`; returns the level in effect."""
    if not install():
        return MCAP_DEFAULT_LEVEL
    _SHIM.set_level(level)
    return level


_MSG_HEADER = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log time, publish time
_MSG_FIXED = 2 + 4 + 8 + 8
# Chunk record up to its compressed records: opcode, record length, message start and end time, uncompressed
# size, uncompressed CRC, the compression as a length-prefixed string (4 bytes: "zstd"), records length
_CHUNK_HEAD = struct.Struct("<BQQQQII4sQ")
_CHUNK_FIXED = _CHUNK_HEAD.size - 9


class _ChunkBuffer:
    """The part of BytesIO that mcap's RecordBuilder uses (write, tell, seek, getvalue), over one
    preallocated array kept for the life of the file: a chunk's records are written in place and the
    finished chunk is handed to zstd as a view (valid until the next chunk starts)."""

    def __init__(self, capacity: int) -> None:
        self.arr = np.empty(capacity, np.uint8)  # every byte handed on is written first: no zero-fill
        self.mv = memoryview(self.arr)
        self.pos = 0
        self.hi = 0

    def _grow(self, need: int) -> None:
        arr = np.empty(max(need, 2 * len(self.arr)), np.uint8)  # rare: a message bigger than the chunk
        arr[:self.hi] = self.arr[:self.hi]
        self.arr, self.mv = arr, memoryview(arr)

    def write(self, data) -> int:
        p = self.pos
        q = p + len(data)
        if q > len(self.arr):
            self._grow(q)
        self.mv[p:q] = data
        self.pos = q
        if q > self.hi:
            self.hi = q
        return q - p

    def reserve(self, n: int) -> np.ndarray:
        """The next n bytes as a writable uint8 view, to be filled by the caller before anything else."""
        p = self.pos
        q = p + n
        if q > len(self.arr):
            self._grow(q)
        self.pos = q
        if q > self.hi:
            self.hi = q
        return self.arr[p:q]

    def tell(self) -> int:
        return self.pos

    def seek(self, offset: int, whence: int = 0) -> int:
        self.pos = offset if whence == 0 else (self.pos + offset if whence == 1 else self.hi + offset)
        return self.pos

    def getvalue(self) -> memoryview:
        return self.mv[:self.hi]

    def reset(self) -> None:
        self.pos = self.hi = 0


def _fast_chunk_builder():
    from mcap._chunk_builder import ChunkBuilder
    from mcap.data_stream import RecordBuilder
    from mcap.records import MessageIndex

    class FastMessageIndex(MessageIndex):
        """Same record, one struct.pack instead of two packs and two writes per message."""

        def write(self, stream) -> None:
            stream._buffer.write(self.pack())

        def pack(self) -> bytes:
            n = len(self.records)
            flat = [x for rec in self.records for x in rec]
            return struct.pack(f"<BQHI{2 * n}Q", 0x07, 6 + 16 * n, self.channel_id, 16 * n, *flat)

    class ChunkRecords(RecordBuilder):
        """RecordBuilder over a _ChunkBuffer: end() returns the chunk as a view and starts the next one
        in the same memory (mcap's finalize compresses and CRCs that view before anything is added)."""

        def __init__(self, capacity: int) -> None:
            self._buffer = _ChunkBuffer(capacity)

        def end(self) -> memoryview:
            view = self._buffer.getvalue()
            self._buffer.reset()
            return view

    class FastChunkBuilder(ChunkBuilder):
        def __init__(self, capacity: int) -> None:
            super().__init__()
            self.record_writer = ChunkRecords(capacity)

        def add_message(self, message) -> None:
            self.add(message.channel_id, message.sequence, message.log_time, message.publish_time, message.data)

        def _header(self, cid: int, sequence: int, t: int, publish_time: int, n: int) -> _ChunkBuffer:
            if self.num_messages == 0:
                self.message_start_time = t
                self.message_end_time = t
            else:
                if t < self.message_start_time:
                    self.message_start_time = t
                if t > self.message_end_time:
                    self.message_end_time = t
            idx = self.message_indices.get(cid)
            if idx is None:
                idx = self.message_indices[cid] = FastMessageIndex(channel_id=cid, records=[])
            buf = self.record_writer._buffer
            idx.records.append((t, buf.pos))
            self._last = (buf.pos, idx)
            self.num_messages += 1
            _MSG_HEADER.pack_into(buf.reserve(_MSG_HEADER.size), 0, 5, _MSG_FIXED + n, cid, sequence, t, publish_time)
            return buf

        def add(self, cid: int, sequence: int, t: int, publish_time: int, data) -> None:
            self._header(cid, sequence, t, publish_time, len(data)).write(data)

        def reserve(self, cid: int, sequence: int, t: int, publish_time: int, n: int) -> np.ndarray:
            return self._header(cid, sequence, t, publish_time, n).reserve(n)

        def cancel(self) -> None:
            """Take back the message just reserved (its filling failed): the chunk ends where it began."""
            pos, idx = self._last
            buf = self.record_writer._buffer
            buf.pos = buf.hi = pos
            idx.records.pop()
            self.num_messages -= 1

    return FastChunkBuilder


_FAST_BUILDER = None


def speed_up(writer) -> bool:
    """Swap a fresh mcap Writer's ChunkBuilder for the fast one; True when done."""
    global _FAST_BUILDER
    from mcap._chunk_builder import ChunkBuilder

    if _mcap_version() != PINNED_MCAP or type(getattr(writer, "_Writer__chunk_builder", None)) is not ChunkBuilder:
        return False
    if _FAST_BUILDER is None:
        _FAST_BUILDER = _fast_chunk_builder()
    chunk_size = writer._Writer__chunk_size
    writer._Writer__chunk_builder = _FAST_BUILDER(chunk_size + chunk_size // 2)  # + the message that crosses it
    return True


class FastAdd:
    """Writer.add_message without building a Message object per call: the same statistics and
    chunk bookkeeping, done directly on the (pinned) writer's state. Only valid after speed_up().
    A chunk is finished when the next message comes (or at flush/finish) rather than right after the
    message that took it over chunk_size: the same chunks, and the caller of reserve() fills its
    message before anything reads the chunk."""

    def __init__(self, writer) -> None:
        import mcap.writer
        from mcap.records import ChunkIndex
        from mcap.writer import CompressionType, IndexType

        self._w = writer
        self._stats = writer._Writer__statistics
        self._counts = self._stats.channel_message_counts
        self._builder = writer._Writer__chunk_builder
        self._buf = self._builder.record_writer._buffer
        self._chunk_size = writer._Writer__chunk_size
        self._finalize = writer._Writer__finalize_chunk
        if writer._Writer__compression == CompressionType.ZSTD and not writer._Writer__enable_data_crcs:
            self._stream = writer._Writer__stream
            self._records = writer._Writer__record_builder
            self._chunk_indices = writer._Writer__chunk_indices
            self._crcs = writer._Writer__enable_crcs
            self._message_indexes = bool(writer._Writer__index_types & IndexType.MESSAGE)
            self._mcap_writer, self._chunk_index = mcap.writer, ChunkIndex
            # an instance attribute shadows the class's method: finish() and flush() call this one too
            writer._Writer__finalize_chunk = self._finalize = self._finalize_chunk

    def _finalize_chunk(self) -> None:
        """Writer.__finalize_chunk, same bytes and same summary state, with one write."""
        b = self._builder
        if b.num_messages == 0:
            return
        self._stats.chunk_count += 1
        data = b.end()
        mw = self._mcap_writer  # its zstandard and zlib globals, as the stock method reads them: the shims
        packed = mw.zstandard.compress(data)
        crc = mw.zlib.crc32(data) if self._crcs else 0
        if self._records.count:  # records waiting outside the chunk go first, as the stock __flush does
            self._w._Writer__flush()
        start = self._stream.tell()
        parts = [_CHUNK_HEAD.pack(0x06, _CHUNK_FIXED + len(packed), b.message_start_time, b.message_end_time,
                                  len(data), crc, 4, b"zstd", len(packed)), packed]
        chunk_length = len(parts[0]) + len(packed)
        offsets: dict[int, int] = {}
        index_length = 0
        if self._message_indexes:
            for cid, index in b.message_indices.items():
                offsets[cid] = start + chunk_length + index_length
                rec = index.pack()
                parts.append(rec)
                index_length += len(rec)
        writev = getattr(self._stream, "writev", None)  # mcapfile._CheckedFile has it; a BytesIO does not
        if writev is not None:
            writev(parts)
        else:
            for part in parts:
                self._stream.write(part)
        self._chunk_indices.append(self._chunk_index(
            message_start_time=b.message_start_time, message_end_time=b.message_end_time,
            chunk_start_offset=start, chunk_length=chunk_length, message_index_offsets=offsets,
            message_index_length=index_length, compression="zstd", compressed_size=len(packed),
            uncompressed_size=len(data)))
        b.reset()

    def _count(self, cid: int, t: int) -> None:
        if self._buf.pos > self._chunk_size:
            self._finalize()
        st = self._stats
        if st.message_count == 0:
            st.message_start_time = t
        elif t < st.message_start_time:
            st.message_start_time = t
        if t > st.message_end_time:
            st.message_end_time = t
        self._counts[cid] += 1
        st.message_count += 1

    def __call__(self, cid: int, t: int, data, sequence: int) -> None:
        self._count(cid, t)
        self._builder.add(cid, sequence, t, t, data)

    def reserve(self, cid: int, t: int, n: int, sequence: int) -> np.ndarray:
        """Add a message of n bytes and return its payload as a uint8 view to fill, at once."""
        self._count(cid, t)
        return self._builder.reserve(cid, sequence, t, t, n)

    def cancel(self, cid: int) -> None:
        """Undo the last reserve() (message statistics' time range aside: it only ever widens)."""
        self._builder.cancel()
        self._counts[cid] -= 1
        self._stats.message_count -= 1
