"""httpguard's browser-facing helpers: same-origin test, JSON media type, page tokens, sessions."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from aerodisp.httpguard import PageTokens, Sessions, cookie_values, media_type, same_origin, secret_equal


@pytest.mark.parametrize("origin,host,expected", [
    ("http://127.0.0.1:8080", "127.0.0.1:8080", True), ("http://LOCALHOST:8080", "localhost:8080", True),
    ("http://[::1]:8080", "[::1]:8080", True), ("http://example.org", "example.org:80", True),
    ("http://127.0.0.1:8081", "127.0.0.1:8080", False),  # another port: another origin
    ("http://localhost:8080", "127.0.0.1:8080", False),  # another name: another origin
    ("https://127.0.0.1:8080", "127.0.0.1:8080", False), ("null", "127.0.0.1:8080", False),
    (None, "127.0.0.1:8080", False), ("", "127.0.0.1:8080", False), ("http://127.0.0.1:8080", None, False),
    ("http://127.0.0.1:8080/path", "127.0.0.1:8080", False), ("http://u@127.0.0.1:8080", "127.0.0.1:8080", False),
    ("http://evil.example:8080", "127.0.0.1:8080", False),
])
def test_same_origin(origin, host, expected):
    assert same_origin(origin, host) is expected


def test_media_type():
    assert media_type("Application/JSON; charset=utf-8") == "application/json"
    assert media_type(None) == "" and media_type("text/plain") == "text/plain"


def test_page_tokens_are_fresh_signed_and_bound_to_their_process():
    a, b = PageTokens(), PageTokens()
    toks = [a.issue() for _ in range(50)]
    assert len(set(toks)) == 50 and all(a.valid(t) for t in toks)
    assert not any(b.valid(t) for t in toks)  # another server's (another process's) tokens are worthless
    t = toks[0]
    nonce, mac = t.split(".")
    assert not a.valid(nonce + "." + mac[:-1] + ("0" if mac[-1] != "0" else "1"))
    assert not a.valid(nonce + "x." + mac) and not a.valid(nonce) and not a.valid("") and not a.valid(None)
    assert not a.valid(t + "." + "0" * 200)


@given(st.text(max_size=80))
def test_page_tokens_reject_anything_not_issued(s):
    assert not PageTokens().valid(s)


def test_sessions_cookie_attributes_bounded_and_constant_time_checked():
    s = Sessions("sid", max_sessions=3)
    cookies = [s.new() for _ in range(4)]
    for c in cookies:
        attrs = [a.strip() for a in c.split(";")]
        assert attrs[0].startswith("sid=") and {"HttpOnly", "SameSite=Strict", "Path=/"} <= set(attrs)
    values = [c.split(";")[0] for c in cookies]
    assert not s.valid(values[0])  # the oldest was forgotten: at most 3 kept
    assert all(s.valid(v) for v in values[1:]) and s.count() == 3
    assert s.valid(f"other=1; {values[3]}; x=y") and s.valid(f"sid=bogus; {values[3]}")
    assert not s.valid("sid=bogus") and not s.valid(None) and not s.valid("") and not s.valid("other=" + values[3][4:])
    assert cookie_values('a=1; b="2"; a=3', "a") == ["1", "3"] and cookie_values('b="2"', "b") == ["2"]


def test_secret_equal():
    assert secret_equal("abc", "abc") and not secret_equal("abd", "abc") and not secret_equal(None, "abc")
    assert not secret_equal("", "abc")
