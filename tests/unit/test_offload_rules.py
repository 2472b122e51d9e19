"""The rules under offload, one by one: the Range parser against a plain reading of RFC 9110
section 14, the names the recorder makes (the only ones served and pulled), and the order in which
a request is refused (Host, then token)."""

from __future__ import annotations

from datetime import UTC, datetime

import pytest
from hypothesis import given
from hypothesis import strategies as st

from aerodisp.httpguard import HostCheck, request_refusal
from aerodisp.logbook import paths
from aerodisp.logbook.offload import RangeNotSatisfiable, byte_range


def _reference(first: int | None, last: int | None, size: int):
    """RFC 9110 14.1.1/14.1.2 for one range-spec, with Python ints: 'ignore' | 416 | (a, b)."""
    if first is None and last is None:
        return "ignore"
    if first is None:  # suffix-range
        if last == 0 or size == 0:
            return 416
        return max(0, size - last), size - 1
    if last is not None and last < first:
        return "ignore"  # invalid int-range
    if first >= size:
        return 416
    return first, min(size - 1, last if last is not None else size - 1)


def _outcome(header: str, size: int):
    try:
        r = byte_range(header, size)
    except RangeNotSatisfiable:
        return 416
    return "ignore" if r is None else r


_pos = st.one_of(st.none(), st.integers(0, 3000), st.integers(0, 10**40))


@given(size=st.integers(0, 2000), first=_pos, last=_pos, zeros=st.integers(0, 3))
def test_one_byte_range_follows_rfc_9110(size, first, last, zeros):
    spell = lambda v: "" if v is None else "0" * zeros + str(v)  # noqa: E731 (leading zeros are still DIGITs)
    assert _outcome(f"bytes={spell(first)}-{spell(last)}", size) == _reference(first, last, size)


@given(size=st.integers(1, 10**12), digits=st.integers(4301, 6000))
def test_thousands_of_digits_need_no_int_conversion(size, digits):
    big = "9" * digits  # int() of more than 4300 digits raises in Python 3.11
    assert _outcome(f"bytes={big}-", size) == 416
    assert _outcome(f"bytes=0-{big}", size) == (0, size - 1)
    assert _outcome(f"bytes=-{big}", size) == (0, size - 1)
    assert _outcome(f"bytes={big}-1", size) == "ignore"


@pytest.mark.parametrize("header", ["bytes=0-1,2-3", "bytes=0-1,", "bytes=abc", "bytes=1-2-3", "bytes= 1-2",
                                    "bytes=1 -2", "bytes=+1-2", "bytes=0x1-2", "bytes=١-٢", "bytes=1-٢", "items=1-2",
                                    "bytes", "=1-2", "bytes=-", ""])
def test_anything_but_one_valid_bytes_range_is_ignored(header):
    assert _outcome(header, 1000) == "ignore"


def test_absent_range_is_the_whole_file():
    assert byte_range(None, 10) is None


def test_names_the_recorder_makes_are_accepted():
    t = datetime(2025, 6, 12, 10, 15, 0, tzinfo=UTC)
    for seq in (1, 42, 9999, 10000, 123456789):
        assert paths.is_segment_name(paths.segment_name(seq, t))
    for i in (0, 7, 999, 1000, 123456):
        assert paths.is_log_file_name(paths.log_file_name(i))


@pytest.mark.parametrize("name", ["0001_20250101T000000Z/..", "../0001_20250101T000000Z", "0001_20250101T000000Z\n",
                                  "0001_20250101T000000Z\x00", "001_20250101T000000Z", "0001-20250101T000000Z",
                                  "٠٠٠١_20250101T000000Z", "0001_20250101T000000Z.mcap", "", None, 1, b"0001_x"])
def test_other_segment_names_are_refused(name):
    assert not paths.is_segment_name(name)


@pytest.mark.parametrize("name", ["part-000.mcap/", "part-00.mcap", "part-000.MCAP", "part-000.mcap.part",
                                  "manifest.json", "../part-000.mcap", "part-000.mcap\x00", "part-٠٠٠.mcap",
                                  "part-000.mcap\n", None, 0])
def test_other_file_names_are_refused(name):
    assert not paths.is_log_file_name(name)


_NAMEISH = st.sampled_from(["0001_20250101T000000Z", "part-000.mcap", "0001_", "T000000Z", "part-", ".mcap", ""])


@given(st.tuples(st.one_of(_NAMEISH, st.text(max_size=12)), st.sampled_from(["/", "\\", "\x00", "..", "\n", "/../"]),
                 st.one_of(_NAMEISH, st.text(max_size=12))).map("".join))
def test_no_name_with_a_separator_dot_dot_or_nul_passes(name):
    assert not paths.is_segment_name(name) and not paths.is_log_file_name(name)


def test_request_refusal_checks_host_first_then_the_token():
    hc = HostCheck("127.0.0.1", 8080)
    tok = "t" * 24
    assert request_refusal(hc, ["127.0.0.1:8080"], "127.0.0.1", None, None) is None
    assert request_refusal(hc, ["127.0.0.1:8080"], "127.0.0.1", tok, f"Bearer {tok}") is None
    assert request_refusal(hc, ["127.0.0.1:8080"], "127.0.0.1", tok, None)[0] == 401
    assert request_refusal(hc, ["127.0.0.1:8080"], "127.0.0.1", tok, f"Bearer {tok[:-1]}")[0] == 401
    assert request_refusal(hc, ["evil.example:8080"], "127.0.0.1", tok, f"Bearer {tok}")[0] == 421
    assert request_refusal(hc, ["127.0.0.1:8081"], "127.0.0.1", None, None)[0] == 421
    for hosts in ([], ["127.0.0.1:8080", "127.0.0.1:8080"], [""], ["a b:8080"], ["127.0.0.1:80800"]):
        assert request_refusal(hc, hosts, "127.0.0.1", tok, f"Bearer {tok}")[0] == 400, hosts
