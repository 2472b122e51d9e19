"""The HTTP policy every server of the product shares: Host allow-list, bearer tokens, token files."""

from __future__ import annotations

import os

import pytest

from aerodisp.config import ConfigError
from aerodisp.httpguard import (
    HostCheck,
    bearer_ok,
    is_loopback,
    read_token_file,
    require_token_beyond_loopback,
    split_host,
    write_token_file,
)


def test_loopback_names_and_addresses():
    assert all(is_loopback(h) for h in ("127.0.0.1", "127.3.4.5", "localhost", "::1", "[::1]", "LOCALHOST"))
    assert not any(is_loopback(h) for h in ("0.0.0.0", "192.168.1.2", "::", "example.com", ""))


@pytest.mark.parametrize("header,expected", [
    ("127.0.0.1:8080", ("127.0.0.1", 8080)), ("LocalHost:1", ("localhost", 1)), ("[::1]:9", ("::1", 9)),
    ("example.com", ("example.com", None)), ("a:0", None), ("a:65536", None), ("a:x", None), ("", None),
    ("a b:1", None), ("::1:80", None), ("[::1", None), ("[::1]x", None), ("a/b:1", None), ("u@h:1", None),
    ("a:" + "9" * 5000, None), ("h" * 300, None),
])
def test_split_host(header, expected):
    assert split_host(header) == expected


def test_host_check_loopback_bind():
    hc = HostCheck("127.0.0.1", 8080)
    assert hc.allows("127.0.0.1:8080") and hc.allows("localhost:8080") and hc.allows("[::1]:8080")
    assert not hc.allows("127.0.0.1:8081")  # another port: not us
    assert not hc.allows("evil.example:8080")  # DNS rebinding: a foreign name for our address
    assert not hc.allows("127.0.0.1")  # no port means 80
    assert not hc.allows(None) and not hc.allows("")


def test_host_check_wildcard_bind_allows_the_arrival_address_and_named_hosts():
    hc = HostCheck("0.0.0.0", 8080, names=["payload.local"])
    assert hc.allows("192.168.4.2:8080", local_addr="192.168.4.2")
    assert not hc.allows("192.168.4.3:8080", local_addr="192.168.4.2")
    assert hc.allows("PAYLOAD.local:8080") and not hc.allows("attacker.example:8080", local_addr="192.168.4.2")
    assert not hc.allows("0.0.0.0:8080")
    assert HostCheck("example.org", 80).allows("example.org")


def test_bearer_token():
    tok = "s3cret-token-0123456789"
    assert bearer_ok(f"Bearer {tok}", tok) and bearer_ok(f"bearer  {tok} ", tok)
    assert not bearer_ok(None, tok) and not bearer_ok("", tok) and not bearer_ok(f"Basic {tok}", tok)
    assert not bearer_ok(f"Bearer {tok}x", tok) and not bearer_ok("Bearer", tok)


def test_token_files(tmp_path):
    p = tmp_path / "token"
    tok = write_token_file(p)
    assert len(tok) >= 16 and read_token_file(p) == tok
    assert os.stat(p).st_mode & 0o777 == 0o600
    os.chmod(p, 0o644)
    with pytest.raises(ConfigError, match="readable by other users"):
        read_token_file(p)
    short = tmp_path / "short"
    short.write_text("abc\n")
    short.chmod(0o600)
    with pytest.raises(ConfigError, match="at least 16"):
        read_token_file(short)
    with pytest.raises(ConfigError, match="file not found"):
        read_token_file(tmp_path / "nope")
    with pytest.raises(ConfigError, match="not a regular file"):
        read_token_file(tmp_path)
    two = tmp_path / "two"
    two.write_text("abcdefgh ijklmnopqrs\n")
    two.chmod(0o600)
    with pytest.raises(ConfigError, match="one word"):
        read_token_file(two)


def test_binding_beyond_loopback_needs_a_token():
    require_token_beyond_loopback("127.0.0.1", None, "logs serve")
    require_token_beyond_loopback("0.0.0.0", "t" * 20, "logs serve")
    with pytest.raises(ConfigError, match="logs serve: binding 0.0.0.0 .* needs --token-file"):
        require_token_beyond_loopback("0.0.0.0", None, "logs serve")


def test_host_names_for_the_allow_list():
    from aerodisp.httpguard import is_host_name

    assert all(is_host_name(n) for n in ("payload.local", "nan", "a-b.example.", "192.168.4.2", "::1", "[::1]",
                                          "x" * 63 + ".com"))
    assert not any(is_host_name(n) for n in ("", "not a host!", "/tmp/x", "-a.com", "a-.com", "a..b", "x" * 64,
                                              "a_b.com", "é.com", "a" * 250 + ".com"))
