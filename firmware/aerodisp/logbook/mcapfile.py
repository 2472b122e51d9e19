"""One MCAP log file being written: zstd chunks, channels registered on first use, a timed
flush + fsync that bounds what a power cut can lose, and the CRC-32 of what was written (the
sha256 for the ground copy is computed at offload: digests)."""

from __future__ import annotations

import errno
import os
import struct
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import CompressionType, IndexType, Writer

from aerodisp import __version__
from aerodisp.logbook import mcap_shims
from aerodisp.logbook.channels import ChannelSpec
from aerodisp.logbook.digests import crc_hex

MCAP_MAGIC = b"\x89MCAP0\r\n"
LIBRARY = f"aerodisp/{__version__}"


class _CheckedFile:
    """What mcap's Writer writes to: counts every byte and runs the CRC-32 over it on its way to the
    file, so tell() needs no syscall and the file's check value is ready when it closes.

    Unbuffered: mcap hands over whole records (a finished chunk, its message indexes), so each goes
    to the kernel at once, in one write: no copy into a user-space buffer, and what a SIGKILL loses
    is only what the process still holds (queue, open chunk), never a buffer of finished chunks."""

    def __init__(self, path: Path) -> None:
        self.raw = open(path, "xb", buffering=0)  # x: never clobber an existing log
        self.crc = 0
        self.pos = 0

    def write(self, data) -> int:
        n = len(data)
        if n:
            done = self.raw.write(data)  # first: a failed write must not be counted as written
            if done < n:
                self._rest(memoryview(data), done)
            self.crc = mcap_shims.crc32(data, self.crc)
            self.pos += n
        return n

    def writev(self, parts: list) -> int:
        """Several buffers in one system call (a chunk record and its message indexes)."""
        n = sum(len(p) for p in parts)
        done = os.writev(self.raw.fileno(), parts)
        if done < n:
            self._rest(memoryview(b"".join(parts)), done)
        for p in parts:
            self.crc = mcap_shims.crc32(p, self.crc)
        self.pos += n
        return n

    def _rest(self, data: memoryview, done: int) -> None:
        """After a short write (a signal, a medium filling up): the rest, or the error."""
        while done < len(data):
            more = self.raw.write(data[done:])
            if not more:
                raise OSError(errno.ENOSPC, "short write")
            done += more

    def tell(self) -> int:
        return self.pos

    def flush(self) -> None:
        self.raw.flush()


class LogFile:
    def __init__(self, path: Path, chunk_size_bytes: int) -> None:
        self.path = path
        self._out = _CheckedFile(path)
        self._w = Writer(self._out, chunk_size=chunk_size_bytes, compression=CompressionType.ZSTD,
                         index_types=IndexType.ALL)
        fast = mcap_shims.FastAdd(self._w) if mcap_shims.speed_up(self._w) else None
        self._add = fast or self._stock_add
        self._fast = fast
        self._w.start(profile="", library=LIBRARY)
        self._schemas: dict[tuple[str, str], int] = {}
        self._channels: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self.t_first_ns: int | None = None
        self.t_last_ns: int | None = None
        self.synced_bytes = 0  # everything before this offset is on the medium, at a record boundary
        self.closed = False

    def channel(self, spec: ChannelSpec) -> int:
        cid = self._channels.get(spec.topic)
        if cid is not None:
            return cid
        key = (spec.schema_name, spec.schema_encoding)
        sid = self._schemas.get(key)
        if sid is None:
            sid = self._w.register_schema(spec.schema_name, spec.schema_encoding, spec.schema_data)
            self._schemas[key] = sid
        cid = self._w.register_channel(spec.topic, spec.message_encoding, sid, dict(spec.metadata))
        self._channels[spec.topic] = cid
        self.counts[spec.topic] = 0
        return cid

    def _stock_add(self, cid: int, t: int, data: bytes, sequence: int) -> None:
        self._w.add_message(cid, t, data, t, sequence)

    def write(self, spec: ChannelSpec, log_time_ns: int, data: bytes, sequence: int = 0) -> None:
        cid = self._channels.get(spec.topic) or self.channel(spec)
        self._add(cid, log_time_ns, data, sequence & 0xFFFFFFFF)
        self._written(spec.topic, log_time_ns)

    def write_into(self, spec: ChannelSpec, log_time_ns: int, sequence: int, size: int,
                   fill: Callable[..., None], *args: Any) -> None:
        """A message of `size` bytes that fill(view, *args) writes in place: straight into the chunk
        (images: no buffer of their own, no copy into the chunk), or into a buffer of its own on the
        stock writer. If fill raises, the message is taken back and nothing is written."""
        cid = self._channels.get(spec.topic) or self.channel(spec)
        fast = self._fast
        if fast is None:
            view = np.empty(size, np.uint8)
            fill(view, *args)
            self._stock_add(cid, log_time_ns, view, sequence & 0xFFFFFFFF)
        else:
            view = fast.reserve(cid, log_time_ns, size, sequence & 0xFFFFFFFF)
            try:
                fill(view, *args)
            except BaseException:
                fast.cancel(cid)
                raise
        self._written(spec.topic, log_time_ns)

    def _written(self, topic: str, log_time_ns: int) -> None:
        self.counts[topic] += 1
        if self.t_first_ns is None:
            self.t_first_ns = log_time_ns
        if self.t_last_ns is None or log_time_ns > self.t_last_ns:
            self.t_last_ns = log_time_ns

    @property
    def size_bytes(self) -> int:
        return self._out.pos

    def sync(self) -> None:
        """Close the chunk in progress (even if small), write it out and fsync."""
        self._w.flush()
        os.fsync(self._out.raw.fileno())
        self.synced_bytes = self._out.pos

    def close(self) -> tuple[int, str]:
        """Write index + footer, fsync, close; returns (size_bytes, CRC-32 hex of the whole file)."""
        self._w.finish()
        self._out.flush()
        os.fsync(self._out.raw.fileno())
        self._out.raw.close()
        self.closed = True
        return self._out.pos, crc_hex(self._out.crc)

    def abandon(self) -> None:
        """After a write error: drop what is buffered, cut the file back to the last synced record
        boundary and seal it with an empty summary, so every reader opens it; best effort."""
        try:
            self._out.raw.close()
        except OSError:
            pass
        self.closed = True
        seal_truncated(self.path, self.synced_bytes)


def seal_bytes() -> bytes:
    """DataEnd (crc 0 = not computed) + Footer without summary + magic: a valid end of file."""
    data_end = struct.pack("<BQI", 0x0F, 4, 0)
    footer = struct.pack("<BQQQI", 0x02, 20, 0, 0, 0)
    return data_end + footer + MCAP_MAGIC


def seal_truncated(path: Path, good_bytes: int) -> None:
    fd = os.open(path, os.O_WRONLY)
    try:
        os.ftruncate(fd, good_bytes)
        os.lseek(fd, good_bytes, os.SEEK_SET)
        os.write(fd, seal_bytes())
        os.fsync(fd)
    finally:
        os.close(fd)

