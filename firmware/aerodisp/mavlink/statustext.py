"""STATUSTEXT on air: chunking of long texts (MAVLink2 `id` / `chunk_seq`), a token-bucket rate
limit so an event storm cannot eat the radio, and byte accounting per message type.

Shared by the camera component (why a command was denied) and the downlink (events).
"""

from __future__ import annotations

from collections import Counter
from typing import Any

from aerodisp.timebase import NS_PER_S, now_ns

STATUSTEXT_CHARS = 50  # the text field of STATUSTEXT
MAX_CHUNKS = 4  # longer texts are cut: 200 characters is already a paragraph on a radio link


def chunk_text(text: str, max_chunks: int = MAX_CHUNKS) -> list[bytes]:
    """Split `text` into STATUSTEXT fields. ASCII only (ground stations render nothing else
    reliably). A text that is an exact multiple of 50 gets an empty closing chunk, because a
    receiver only knows the sequence ended when a chunk contains a NUL."""
    raw = " ".join(text.split()).encode("ascii", errors="replace")
    limit = STATUSTEXT_CHARS * max_chunks - 1  # the last chunk keeps room for its closing NUL
    if len(raw) > limit:
        raw = raw[: limit - 3] + b"..."
    if len(raw) <= STATUSTEXT_CHARS:
        return [raw]
    parts = [raw[i : i + STATUSTEXT_CHARS] for i in range(0, len(raw), STATUSTEXT_CHARS)]
    if len(parts[-1]) == STATUSTEXT_CHARS:
        parts.append(b"")
    return parts


class CountingSender:
    """Sends pymavlink messages through one encoder and counts wire bytes per message type
    (header, payload after MAVLink2 zero trimming, CRC and signature, exactly as packed)."""

    def __init__(self, mav: Any) -> None:
        self.mav = mav
        self.bytes_sent: Counter[str] = Counter()
        self.messages_sent: Counter[str] = Counter()

    def send(self, msg: Any) -> int:
        self.mav.send(msg)
        n = len(msg.get_msgbuf())
        name = msg.get_type()
        self.bytes_sent[name] += n
        self.messages_sent[name] += 1
        return n


class StatusTexter:
    """Rate-limited STATUSTEXT: a bucket of `burst` texts refilled at `per_s`; a text that finds
    the bucket empty is dropped and counted (never queued: a stale alarm misleads)."""

    def __init__(self, sender: CountingSender, per_s: float = 1.0, burst: int = 5) -> None:
        self.sender = sender
        self.per_s = per_s
        self.burst = float(burst)
        self._tokens = float(burst)
        self._t_last_ns: int | None = None
        self._next_id = 1
        self.sent = 0
        self.dropped = 0

    def _refill(self, t_ns: int) -> None:
        if self._t_last_ns is not None and t_ns > self._t_last_ns:
            self._tokens = min(self.burst, self._tokens + (t_ns - self._t_last_ns) / NS_PER_S * self.per_s)
        if self._t_last_ns is None or t_ns > self._t_last_ns:
            self._t_last_ns = t_ns

    def send(self, severity: int, text: str, t_mono_ns: int | None = None) -> bool:
        """Send one text now; False when rate-limited."""
        self._refill(now_ns() if t_mono_ns is None else t_mono_ns)
        if self._tokens < 1.0:
            self.dropped += 1
            return False
        self._tokens -= 1.0
        severity = min(7, max(0, int(severity)))
        parts = chunk_text(text)
        text_id = 0
        if len(parts) > 1:
            text_id = self._next_id
            self._next_id = self._next_id % 65535 + 1
        for seq, part in enumerate(parts):
            self.sender.send(self.sender.mav.statustext_encode(severity, part, text_id, seq))
        self.sent += 1
        return True
