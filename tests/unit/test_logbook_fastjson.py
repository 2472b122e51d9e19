"""The logbook's fast JSON encoder writes exactly what messages.encode_json writes, for every
record type of the catalogue, including None, NaN, bytes, nested records and lists."""

from __future__ import annotations

import math

import pytest

from aerodisp import messages
from aerodisp.logbook import fastjson
from aerodisp.logbook.synth import Workload

_NAN = math.nan


def _samples():
    wl = Workload(n_targets=3)
    _, meas = wl.frame(7, 123_456_789_000)
    meas.targets[1].z_mm = _NAN
    meas.targets[2].u_px = None
    meas.board_reproj_px = _NAN
    yield meas
    yield messages.Measurement(1, 2)
    yield wl.mavlink(3, 99)
    yield messages.RawMavlink(5, "tx", b"")
    yield messages.SimTruth(1, 2, (1.0, _NAN, 3.0), (1.0, 0.0, 0.0, 0.0),
                            [messages.TruthTarget("a", 1.0, 2.0, _NAN)])
    yield messages.TimeSyncSample(1, 2, 3, 4, _NAN, 5, True, False)
    yield messages.Event(1, 4, "logbook", "disk \u00e9 \"low\"\n")
    h = messages.Health(1, 59.9, 100, 1, 2.5, "up", storage_free_bytes=None, targets_locked=3)
    yield h
    yield messages.Summary(1, 10.0, [messages.TargetSummary("a", "locked", (1.0, None, _NAN), (0.1, 0.2, 0.3),
                                                            (None, None, 0.5))], h)
    yield messages.SessionInfo(1, "0.1", "[a]\nb = 1\n", "", "", "sim", "0001_x")
    yield messages.Event(1, 4, "x", 7)  # wrong type at runtime: same output as the generic encoder
    yield messages.TimeSyncSample(_NAN, 2, 3, 4)  # NaN in an int field: falls back, same output


@pytest.mark.parametrize("rec", list(_samples()), ids=lambda r: type(r).__name__)
def test_byte_identical_to_the_catalogue_encoder(rec):
    assert fastjson.encode_json(rec) == messages.encode_json(rec)


def test_every_catalogue_type_is_covered():
    assert {type(r) for r in _samples()} >= set(messages.CATALOGUE)


def test_infinity_is_refused_like_the_catalogue_encoder():
    rec = messages.TimeSyncSample(1, 2, 3, 4, math.inf)
    with pytest.raises(ValueError):
        messages.encode_json(rec)
    with pytest.raises(ValueError):
        fastjson.encode_json(rec)


def test_direct_text_path_is_the_one_taken_for_catalogue_records():
    for rec in _samples():
        if type(rec) is messages.Event and not isinstance(rec.text, str):
            continue  # wrong type at runtime: the dict path decides
        if type(rec) is messages.TimeSyncSample and rec.t_mono_ns != rec.t_mono_ns:
            continue
        assert fastjson._tany(rec).encode() == messages.encode_json(rec)
