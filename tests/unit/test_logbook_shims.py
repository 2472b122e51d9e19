"""The mcap 1.6.0 shims: chunks really are zstd level 1 (byte-identical to zstandard's level-1
output, and not to level 3), other threads keep mcap's level 3, and the fast message path writes
exactly the bytes the stock writer writes, also for messages encoded in place in the chunk buffer
(and a message whose encoding fails is taken back without a trace)."""

from __future__ import annotations

import io
import threading

import zstandard
from mcap.records import Chunk
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from aerodisp.logbook import mcap_shims
from aerodisp.logbook.mcapfile import _CheckedFile
from aerodisp.logbook.synth import Workload


def _image_messages(n: int) -> list[bytes]:
    wl = Workload(n_targets=2, seed=3)
    return [wl.rgb_pool[i % len(wl.rgb_pool)][40 + i % 50:104 + i % 50, 60:124].tobytes() for i in range(n)]


def _write(msgs: list[bytes], fast: bool, in_place: bool = False, path=None) -> bytes:
    out = io.BytesIO() if path is None else _CheckedFile(path)  # the recorder's file: chunks go out by writev
    w = Writer(out, chunk_size=64 * 1024, compression=CompressionType.ZSTD)
    add = None
    if fast:
        assert mcap_shims.speed_up(w)
        add = mcap_shims.FastAdd(w)
    w.start()
    sid = w.register_schema("s", "jsonschema", b"{}")
    cid = w.register_channel("/img", "cdr", sid)
    for i, m in enumerate(msgs):
        t = 1_000_000_000 + i * 16_666_667
        if add and in_place:
            if i % 3 == 1:  # an encoding that fails half-way: taken back, the next message takes its place
                view = add.reserve(cid, t, len(m) + 5, 99)
                view[:3] = 7
                add.cancel(cid)
            add.reserve(cid, t, len(m), i)[:] = memoryview(m)
        elif add:
            add(cid, t, m, i)
        else:
            w.add_message(cid, t, m, t, i)
    w.finish()
    if path is None:
        return out.getvalue()
    out.raw.close()
    return path.read_bytes()


def _chunks(data: bytes) -> list[Chunk]:
    return [r for r in StreamReader(io.BytesIO(data), emit_chunks=True).records if isinstance(r, Chunk)]


def _decompressed(c: Chunk) -> bytes:
    return zstandard.ZstdDecompressor().decompress(c.data, max_output_size=c.uncompressed_size)


def _in_thread(fn):
    box = {}
    t = threading.Thread(target=lambda: box.setdefault("v", fn()))
    t.start()
    t.join()
    return box["v"]


def test_chunks_are_zstd_level_1_in_the_writer_thread_and_level_3_elsewhere():
    msgs = _image_messages(60)

    def level1_file():
        assert mcap_shims.use_level_in_this_thread(1) == 1
        return _write(msgs, fast=True)

    f1 = _in_thread(level1_file)
    f3 = _in_thread(lambda: _write(msgs, fast=True))  # a thread that never asked: mcap's level 3
    c1, c3 = _chunks(f1), _chunks(f3)
    assert len(c1) == len(c3) >= 10
    lvl1 = zstandard.ZstdCompressor(level=1)
    lvl3 = zstandard.ZstdCompressor(level=3)
    differ = 0
    for a, b in zip(c1, c3, strict=True):
        raw = _decompressed(a)
        assert raw == _decompressed(b)
        assert a.data == lvl1.compress(raw)
        assert b.data == lvl3.compress(raw)
        differ += a.data != b.data
    assert differ >= 0.8 * len(c1)  # the levels really produce different streams on image data
    size1, size3 = sum(len(c.data) for c in c1), sum(len(c.data) for c in c3)
    assert size3 < size1 < 1.15 * size3, (size1, size3)


def test_fast_message_path_writes_the_stock_writers_bytes(tmp_path):
    """The fast message path and the fast chunk finalisation (FastAdd) against mcap's own writer."""
    msgs = _image_messages(40) + [b"", b"x" * 3, b"y" * 70_000]
    stock = _in_thread(lambda: _write(msgs, fast=False))
    assert len(_chunks(stock)) >= 6
    fast = _in_thread(lambda: _write(msgs, fast=True))
    assert fast == stock
    assert mcap_shims.shim_active()
    in_place = _in_thread(lambda: _write(msgs, fast=True, in_place=True))
    assert in_place == stock
    on_disk = _in_thread(lambda: _write(msgs, fast=True, path=tmp_path / "a.mcap"))
    assert on_disk == stock


def test_chunk_crcs_from_the_fast_crc_are_zlibs():
    import zlib

    import mcap.writer

    msgs = _image_messages(30)
    f1 = _in_thread(lambda: (mcap_shims.use_level_in_this_thread(1), _write(msgs, fast=True))[1])
    assert mcap.writer.zlib.crc32 is not zlib.crc32  # the ISA-L CRC is what the writer calls
    chunks = _chunks(f1)
    assert len(chunks) >= 5
    for c in chunks:
        raw = _decompressed(c)
        assert c.uncompressed_crc == zlib.crc32(raw) != 0
    blob = bytes(range(256)) * 999 + b"tail"
    assert mcap.writer.zlib.crc32(blob) == zlib.crc32(blob)
    assert mcap.writer.zlib.crc32(blob, 12345) == zlib.crc32(blob, 12345)
