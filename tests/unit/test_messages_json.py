"""The catalogue's JSON encoding (the log's): every record type round-trips exactly, non-finite
floats become null, bytes go as base64, and the text is what the generic to_dict path means."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from aerodisp import messages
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


def _nan_free(v):
    """What a record means once NaN is 'not measured' (None), tuples compared as tuples."""
    if isinstance(v, float) and v != v:
        return None
    if isinstance(v, list | tuple):
        return type(v)(_nan_free(x) for x in v)
    return v


@pytest.mark.parametrize("rec", list(_samples()), ids=lambda r: type(r).__name__)
def test_every_record_round_trips_and_means_what_the_generic_path_means(rec):
    data = messages.encode_json(rec)
    assert json.loads(data) == json.loads(json.dumps(messages.to_dict(rec), allow_nan=False))
    back = messages.decode_json(type(rec), data)
    assert messages.to_dict(back) == messages.to_dict(rec)  # to_dict maps NaN to None on both sides
    assert b"NaN" not in data and b"Infinity" not in data


def test_every_catalogue_type_is_covered():
    assert {type(r) for r in _samples()} >= set(messages.CATALOGUE)


def test_floats_are_exact_and_non_finite_values_are_null():
    x = 0.1 + 0.2  # 0.30000000000000004: shortest round-trip text, not a rounded one
    rec = messages.TimeSyncSample(1, 2, 3, 4, x, 5)
    assert messages.encode_json(rec).count(b"0.30000000000000004") == 1
    assert messages.decode_json(messages.TimeSyncSample, messages.encode_json(rec)).drift_ppm == x
    for bad in (math.inf, -math.inf, _NAN):
        assert json.loads(messages.encode_json(messages.TimeSyncSample(1, 2, 3, 4, bad)))["drift_ppm"] is None


def test_numpy_scalars_and_bytes():
    rec = messages.TargetSample("t", "locked", np.float64(1.25), np.float32(2.5), None, None, None, 0.9, 1.0)
    d = json.loads(messages.encode_json(rec))
    assert (d["u_px"], d["v_px"]) == (1.25, 2.5)
    raw = messages.RawMavlink(5, "rx", bytes(range(7)))
    assert json.loads(messages.encode_json(raw))["data"] == "AAECAwQFBg=="
    assert messages.decode_json(messages.RawMavlink, messages.encode_json(raw)).data == bytes(range(7))


def test_a_value_outside_the_catalogue_is_refused_by_name():
    with pytest.raises(TypeError, match="complex"):
        messages.encode_json(messages.Event(1, 4, "x", 1j))


@pytest.mark.parametrize("rec", list(_samples()), ids=lambda r: type(r).__name__)
def test_the_lenient_encoding_of_a_good_record_is_the_same_bytes(rec):
    assert messages.encode_json_lenient(rec) == (messages.encode_json(rec), [])


def test_lenient_encoding_nulls_only_what_orjson_refuses_and_names_it():
    class Opaque:
        pass

    _, meas = Workload(n_targets=3).frame(7, 123_456_789_000)
    meas.telemetry.utc_ns = 2**70  # past 64 bits
    meas.targets[0].name = Opaque()
    meas.targets[2].name = Opaque()
    meas.method = "bad \udc80 surrogate"
    with pytest.raises(TypeError):
        messages.encode_json(meas)
    data, bad = messages.encode_json_lenient(meas)
    assert [p for p, _ in bad] == ["targets[].name", "targets[].name", "method", "telemetry.utc_ns"]
    assert "64-bit" in dict(bad)["telemetry.utc_ns"] and "surrogates" in dict(bad)["method"]
    d = json.loads(data)
    assert d["telemetry"]["utc_ns"] is None and d["method"] is None
    assert [t["name"] for t in d["targets"]] == [None, "t1", None]
    back = messages.decode_json(messages.Measurement, data)  # the rest exactly as encoded
    meas.telemetry.utc_ns = meas.method = meas.targets[0].name = meas.targets[2].name = None
    assert messages.to_dict(back) == messages.to_dict(meas)


def test_a_cycle_is_cut_not_recursed_forever():
    a = messages.Summary(1, 1.0)
    a.targets = [a]  # nonsense nobody should build; the log's writer must survive it
    data, bad = messages.encode_json_lenient(a)
    assert data is not None and any(why == "nested too deep" for _, why in bad)
