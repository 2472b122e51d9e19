"""Property tests (hypothesis, the suite's fixed profile) of the log scanner and the checks built on it,
over random bytes and over a real recorded file truncated, byte-flipped, zeroed, or with chunks
duplicated or spliced: scan(), file_info() and segment_info() never raise anything but the project's
own errors (LogFormatError, ConfigError), and never report a damaged file as whole. With the segment's
manifest and deep=True, any byte changed in a closed file is found (its CRC-32 is in the manifest);
without the deep checks, any change of size is; on its own (no manifest, nothing to compare the bytes
with), a file found whole reads back exactly the messages recorded (a change zstd ignores, e.g. an
unused header bit, or one in a message index, changes no message). And `logs repair`'s plan agrees with
the state: nothing to do exactly when the file is whole."""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st
from mcap.reader import make_reader

from aerodisp.config import ConfigError, LogbookConfig
from aerodisp.logbook.inspect import KEEP, RECORDING, WHOLE, file_info, segment_info
from aerodisp.logbook.recorder import Recorder
from aerodisp.logbook.scan import LogFormatError, ScanReport, scan
from aerodisp.logbook.synth import Workload, feed_fast, session

OURS = (LogFormatError, ConfigError)


class Recording(tuple):
    """(segment folder, the file's bytes, its chunk records), shown short in hypothesis' reports."""

    def __repr__(self) -> str:
        return f"Recording({self[0]}, {len(self[1])} bytes, {len(self[2])} chunks, {len(self[3])} messages)"


@pytest.fixture(scope="module")
def real(tmp_path_factory):
    """A closed file of a real recording (16 KiB chunks: many of them), its bytes and its chunk records."""
    d = tmp_path_factory.mktemp("rec")
    cfg = replace(LogbookConfig(), reserve_mb=0.0, full_frame_hz=0.0, full_depth_hz=0.0, chunk_size_bytes=16_384)
    with Recorder(cfg, d, session()) as rec:
        feed_fast(rec, Workload(n_targets=2), 60)
    (seg,) = [p for p in d.iterdir() if p.is_dir()]
    f = seg / "part-000.mcap"
    with open(f, "rb") as fh:  # chunk records as mcap's own index gives them
        chunks = [(ci.chunk_start_offset, ci.chunk_length) for ci in make_reader(fh).get_summary().chunk_indexes]
    assert len(chunks) >= 8
    work = tmp_path_factory.mktemp("work")
    shutil.copytree(seg, work / seg.name)
    return Recording((work / seg.name, f.read_bytes(), chunks, _messages(f)))


def _messages(f: Path) -> list[tuple[str, int, int, bytes]]:
    out: list[tuple[str, int, int, bytes]] = []
    scan(f, lambda _s, ch, m: out.append((ch.topic, m.log_time, m.sequence, bytes(m.data))))
    return out


def _mutations(size: int, chunks: list[tuple[int, int]]):
    heads = st.sampled_from([o for o, _ in chunks]).flatmap(lambda o: st.integers(o, o + 9 + 40))  # chunk headers
    where = st.one_of(st.integers(0, 80), st.integers(max(0, size - 300), size - 1), heads, st.integers(0, size - 1))
    n_chunks = len(chunks)
    flip = st.tuples(st.just("flip"), st.lists(st.tuples(where, st.integers(1, 255)), min_size=1, max_size=6))
    zero = st.tuples(st.just("zero"), st.tuples(where, st.integers(1, 4096)))
    cut = st.tuples(st.just("truncate"), st.integers(0, size - 1))
    chunk = st.integers(0, n_chunks - 1)
    dup = st.tuples(st.just("duplicate"), st.tuples(chunk, chunk))
    splice = st.tuples(st.just("splice"), st.tuples(chunk, chunk))
    return st.one_of(flip, zero, cut, dup, splice)


def _apply(data: bytes, chunks: list[tuple[int, int]], m) -> tuple[bytes, list[tuple[int, int]]]:
    """The mutated bytes and the byte ranges of the original that were changed (for 'inside a chunk')."""
    kind, arg = m
    b = bytearray(data)
    if kind == "flip":
        for at, mask in arg:
            b[at] ^= mask
        return bytes(b), [(at, at + 1) for at, _ in arg]
    if kind == "zero":
        at, n = arg
        b[at:at + n] = bytes(len(b[at:at + n]))
        return bytes(b), [(at, at + n)]
    if kind == "truncate":
        return bytes(b[:arg]), [(arg, len(data))]
    i, j = arg
    (oi, li), (oj, lj) = chunks[i], chunks[j]
    if kind == "duplicate":  # chunk i stored a second time, before chunk j
        return bytes(b[:oj] + data[oi:oi + li] + b[oj:]), [(oj, len(data))]
    b[oi:oi + li] = data[oj:oj + lj]  # splice: chunk i's record replaced by chunk j's
    return bytes(b), [(oi, len(data) if li != lj else oi + li)]


def _file_info_or_ours(path: Path, deep: bool):
    try:
        return file_info(path, deep=deep)
    except OURS:
        return None


@given(data=st.data())
def test_damaged_real_file_is_never_reported_whole(real, data):
    seg, original, chunks, messages = real
    m = data.draw(_mutations(len(original), chunks))
    mutated, changed = _apply(original, chunks, m)
    f = seg / "part-000.mcap"
    f.write_bytes(mutated)
    try:
        rep = scan(f)
        assert isinstance(rep, ScanReport)
    except LogFormatError:
        pass
    whole = mutated == original
    for deep in (False, True):
        (fi,) = segment_info(seg, deep=deep).files  # never raises: the damage is its answer
        assert (fi.action == KEEP) == (fi.state in (WHOLE, RECORDING)), (fi.state, fi.action)
        if deep or len(mutated) != len(original):
            assert (fi.state == WHOLE) == whole, (m, fi.state, fi.problems)
        alone = _file_info_or_ours(f, deep)
        if deep and alone is not None and alone.state == WHOLE and not whole:
            assert _messages(f) == messages, m  # found whole on its own: then nothing it holds changed
            in_chunk_header = any(o <= a < o + 9 + 53 for a, _ in changed for o, _ in chunks)
            assert not in_chunk_header, (m, "a chunk header changed, yet whole")
    f.write_bytes(original)


@given(blob=st.binary(max_size=4096), magic=st.booleans(), footer=st.booleans())
def test_random_bytes_raise_only_our_errors_and_are_never_whole(real, tmp_path_factory, blob, magic, footer):
    seg, original, _, _ = real
    body = (original[:8] if magic else b"") + blob + (original[-8 - 29:] if footer else b"")
    f = seg / "part-000.mcap"
    f.write_bytes(body)
    try:
        try:
            scan(f)
        except LogFormatError:
            pass
        for deep in (False, True):
            fi = _file_info_or_ours(f, deep)
            assert fi is None or fi.state != WHOLE, fi
            (si_file,) = segment_info(seg, deep=deep).files
            assert si_file.state != WHOLE and si_file.action != KEEP, si_file
    finally:
        f.write_bytes(original)
