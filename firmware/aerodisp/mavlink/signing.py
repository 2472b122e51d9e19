"""MAVLink2 message signing (mavlink.signing_key_file): the key file, the receive-side check and
the send-side timestamps.

The key file holds one line, readable by its owner only (chmod 600), either
- exactly 64 hexadecimal digits: the 32-byte secret key itself (what SETUP_SIGNING carries and
  ArduPilot stores), or
- a passphrase of at least MIN_PASSPHRASE_CHARS printable ASCII characters, turned into the key by
  SHA-256 as MAVProxy's `signing setup PASSPHRASE` does, so one passphrase configures MAVProxy, the
  autopilot (through MAVProxy) and the payload.
A missing, empty, unreadable, shared or malformed file is a one-line ConfigError at start.

A signature is 6 bytes of SHA-256(key + frame + link id + timestamp), the timestamp in 10 us units
since 2015-01-01 UTC, strictly increasing per (link id, system, component): a replayed frame is
refused. pymavlink's own check stores a stream's timestamp before it compares the signature, so
one forged frame with a future timestamp (no key needed) would lock the genuine sender's stream out
for good; `SigningMAVLink` compares first and only then looks at (and stores) the timestamp.
"""

from __future__ import annotations

import hashlib
import hmac
import re
import stat
import threading
import time
from collections import Counter
from pathlib import Path

from aerodisp.config import ConfigError
from aerodisp.mavlink import mavlink2

MIN_PASSPHRASE_CHARS = 8
MAX_KEY_FILE_BYTES = 4096
EPOCH_2015_S = 1_420_070_400
NEW_STREAM_SLACK = 6_000_000  # 60 s in 10 us units: a new stream may start this far behind our clock
_HEX_KEY = re.compile(r"[0-9a-fA-F]{64}")


def passphrase_key(passphrase: str) -> bytes:
    """MAVProxy's passphrase_to_key: SHA-256 of the ASCII passphrase."""
    return hashlib.sha256(passphrase.encode("ascii")).digest()


def load_key(path: str | Path, what: str = "mavlink.signing_key_file") -> bytes:
    """The 32-byte signing key in `path` (format in the module docstring); ConfigError otherwise."""
    p = Path(path)
    where = f"{what} {p}"
    try:
        st = p.stat()
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError(f"{where}: not a regular file")
        if st.st_size > MAX_KEY_FILE_BYTES:
            raise ConfigError(f"{where}: {st.st_size} bytes; a key file holds one line")
        text = p.read_bytes().decode("ascii")
    except FileNotFoundError:
        raise ConfigError(f"{where}: file not found") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{where}: not ASCII text (a passphrase must be ASCII, as MAVProxy requires)") from None
    except OSError as e:
        raise ConfigError(f"{where}: cannot read: {e.strerror}") from None
    if st.st_mode & (stat.S_IRGRP | stat.S_IROTH):
        raise ConfigError(f"{where}: readable by other users (mode {stat.S_IMODE(st.st_mode):o}); chmod 600 it")
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    if len(lines) != 1:
        raise ConfigError(f"{where}: {len(lines)} non-empty lines; expected one (64 hex digits or a passphrase)")
    line = lines[0]
    if _HEX_KEY.fullmatch(line):
        key = bytes.fromhex(line)
        if key == bytes(32):
            raise ConfigError(f"{where}: an all-zero key means 'signing off' in MAVLink; use a real key")
        return key
    if not line.isprintable():
        raise ConfigError(f"{where}: the passphrase holds control characters")
    if len(line) < MIN_PASSPHRASE_CHARS:
        raise ConfigError(f"{where}: passphrase of {len(line)} characters, at least {MIN_PASSPHRASE_CHARS} needed "
                          f"(or 64 hex digits for a raw key)")
    return passphrase_key(line)


def timestamp_now() -> int:
    """The signing timestamp of the host's wall clock (10 us units since 2015-01-01 UTC), >= 0."""
    return max(0, (time.time_ns() // 10_000) - EPOCH_2015_S * 100_000)


class SigningClock:
    """Send-side timestamps shared by every encoder of one link: strictly increasing, never behind
    the wall clock (a receiver accepts a new stream only near its own clock)."""

    def __init__(self) -> None:
        self._last = 0
        self._lock = threading.Lock()

    def next(self) -> int:
        with self._lock:
            self._last = max(self._last + 1, timestamp_now())
            return self._last


def sign_outgoing(mav: mavlink2.MAVLink, key: bytes, link_id: int = 0) -> None:
    """Have a pymavlink encoder sign everything it packs (the caller sets signing.timestamp)."""
    mav.signing.secret_key = key
    mav.signing.link_id = link_id
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = timestamp_now()


class SharedEncoder(mavlink2.MAVLink):
    """A pymavlink encoder that several threads may send with. Every encoder of a link shares one
    send lock and, when signing, one timestamp clock: two encoders may speak for the same component
    (the companion's own and the downlink's), and a receiver drops a signed frame whose timestamp
    is not above the last one of its (link, system, component)."""

    def __init__(self, file, src_system: int, src_component: int, lock: threading.Lock,
                 clock: SigningClock | None, key: bytes | None):
        super().__init__(file, src_system, src_component)
        self._send_lock = lock
        self._clock = clock
        if key is not None:
            sign_outgoing(self, key)

    def send(self, mavmsg, force_mavlink1: bool = False) -> None:
        with self._send_lock:
            if self._clock is not None:
                self.signing.timestamp = self._clock.next()
            super().send(mavmsg, force_mavlink1=force_mavlink1)


class SigningMAVLink(mavlink2.MAVLink):
    """A pymavlink decoder that checks signatures in the safe order and counts the outcomes.
    Unsigned and badly signed frames still decode (`get_signed()` False): which messages must be
    signed is the receiving component's decision (the camera's commands), not the link's, since an
    autopilot may well not sign its telemetry.

    The check itself changes nothing: a frame's timestamp is stored (and counted) by `commit`, once
    the parser hands the message out. MavParser decodes some bytes twice when it rescans after a
    damaged frame, and a verified frame seen again there is not a replay; the same frame arriving
    again on the link is, because by then it was committed."""

    def __init__(self, key: bytes) -> None:
        super().__init__(None)
        self.signing.secret_key = key
        self.signing.timestamp = timestamp_now()
        self.signing.allow_unsigned_callback = lambda _mav, _msg_id: True
        self.signature_counts: Counter[str] = Counter()  # good | bad | replayed | stale_stream
        self._fault: str | None = None

    def decode(self, msgbuf: bytearray):
        self._fault = None
        m = super().decode(msgbuf)
        m._aerodisp_sig_fault = self._fault
        return m

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        digest = hashlib.sha256(self.signing.secret_key + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(digest, bytes(msgbuf[-6:])):
            self._fault = "bad"
        else:
            self._fault = self._timestamp_fault(msgbuf, srcSystem, srcComponent)
        return self._fault is None

    def _timestamp_fault(self, msgbuf, src_system: int, src_component: int) -> str | None:
        tlow, thigh = self.mav_sign_unpacker.unpack(msgbuf[-12:-6])
        timestamp = tlow + (thigh << 32)
        last = self.signing.stream_timestamps.get((msgbuf[-13], src_system, src_component))
        if last is not None and timestamp <= last:
            return "replayed"
        if last is None and timestamp + NEW_STREAM_SLACK < self.signing.timestamp:
            return "stale_stream"
        return None

    def commit(self, msg) -> None:
        """The parser hands `msg` out: a verified frame stores its stream's timestamp (a second
        frame of the same timestamp, even in the same read, is then a replay); a refused one is
        counted by why."""
        if not msg.get_signed():
            fault = getattr(msg, "_aerodisp_sig_fault", None)
            if fault is not None:
                self.signature_counts[fault] += 1
            return
        buf = msg.get_msgbuf()
        src_system, src_component = msg.get_srcSystem(), msg.get_srcComponent()
        fault = self._timestamp_fault(buf, src_system, src_component)
        if fault is not None:
            msg._signed = False
            self.signature_counts[fault] += 1
            return
        tlow, thigh = self.mav_sign_unpacker.unpack(buf[-12:-6])
        timestamp = tlow + (thigh << 32)
        self.signing.stream_timestamps[(buf[-13], src_system, src_component)] = timestamp
        self.signing.timestamp = max(self.signing.timestamp, timestamp)
        self.signature_counts["good"] += 1


def carries_signature(msg) -> bool:
    """The frame had a signature block (valid or not)."""
    try:
        return bool(msg.get_header().incompat_flags & mavlink2.MAVLINK_IFLAG_SIGNED)
    except AttributeError:
        return False
