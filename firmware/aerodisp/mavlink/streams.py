"""MAVLink helpers shared by the payload link and the simulated autopilot: a tolerant frame parser,
the telemetry streams and how to ask for them, and a per-message rate meter.

ArduPilot sends nothing but HEARTBEAT on a new link until asked. SET_MESSAGE_INTERVAL is preferred
(REQUEST_DATA_STREAM rates are saved permanently by Copter and Plane); REQUEST_DATA_STREAM is the
fallback for an autopilot that answers UNSUPPORTED or never answers.
"""

from __future__ import annotations

import collections
import math
import threading
from dataclasses import dataclass

from aerodisp.mavlink import mavlink2

# The telemetry the payload uses, and the REQUEST_DATA_STREAM group ArduPilot puts each in.
STREAM_IDS: dict[str, int] = {
    "ATTITUDE": mavlink2.MAVLINK_MSG_ID_ATTITUDE,
    "ATTITUDE_QUATERNION": mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    "LOCAL_POSITION_NED": mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "GLOBAL_POSITION_INT": mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "SYSTEM_TIME": mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME,
}
STREAM_NAMES: dict[int, str] = {v: k for k, v in STREAM_IDS.items()}
DATA_STREAM_GROUP: dict[str, int] = {
    "ATTITUDE": mavlink2.MAV_DATA_STREAM_EXTRA1,
    "ATTITUDE_QUATERNION": mavlink2.MAV_DATA_STREAM_EXTRA1,
    "LOCAL_POSITION_NED": mavlink2.MAV_DATA_STREAM_POSITION,
    "GLOBAL_POSITION_INT": mavlink2.MAV_DATA_STREAM_POSITION,
    "SYSTEM_TIME": mavlink2.MAV_DATA_STREAM_EXTRA3,
}

_RESYNC_REASONS = ("CRC", "length", "incompat", "unpack", "Unable")
_MAGIC_V2, _MAGIC_V1 = bytes([mavlink2.PROTOCOL_MARKER_V2]), bytes([mavlink2.PROTOCOL_MARKER_V1])


class MavParser:
    """pymavlink decoding that never raises and never loses sync for long.

    pymavlink's robust mode drops a whole declared frame length on a bad CRC, which on a serial
    line swallows the good frame after a truncated one; here the bytes after the bad frame's first
    byte are scanned again (as the C library's parser does), and every error is counted.

    With a signing key, signatures are checked (aerodisp.mavlink.signing.SigningMAVLink): every
    frame still decodes, and `msg.get_signed()` says whether it carried a valid signature."""

    def __init__(self, signing_key: bytes | None = None) -> None:
        self._signing = signing_key is not None
        if signing_key is None:
            self._mav = mavlink2.MAVLink(None)
        else:
            from aerodisp.mavlink.signing import SigningMAVLink

            self._mav = SigningMAVLink(signing_key)
        self._mav.robust_parsing = True
        self.good = 0
        self.bad_crc = 0  # bad CRC, bad length, bad flags: damaged or truncated frames
        self.bad_prefix = 0  # runs of bytes that are not a frame start
        self.unknown = 0  # message ids outside the dialect

    @property
    def errors(self) -> int:
        return self.bad_crc + self.bad_prefix + self.unknown

    def signature_counts(self) -> dict[str, int]:
        """Received signatures by outcome (empty without a key)."""
        return dict(getattr(self._mav, "signature_counts", {}))

    def reset(self) -> None:
        """Forget a partial frame (at a datagram boundary: UDP never splits frames)."""
        m = self._mav
        if m.buf_len():
            self.bad_crc += 1
        m.buf = bytearray()
        m.buf_index = 0
        m.expected_length = mavlink2.HEADER_LEN_V1 + 2

    def feed(self, data: bytes) -> list:
        out: list = []
        pending = data
        budget = len(data) + self._mav.buf_len() + 16  # bounded: every rescan consumes >= 1 byte
        while budget > 0:
            budget -= 1
            try:
                msgs = self._mav.parse_buffer(pending) or []
            except Exception:  # noqa: BLE001 - any decoder failure is bad data, never a crash
                self.bad_crc += 1
                self.reset()
                return out
            pending = None
            for i, m in enumerate(msgs):
                tp = m.get_type()
                if tp == "BAD_DATA":
                    if m.reason == "Bad prefix":
                        self.bad_prefix += 1
                        continue
                    self.bad_crc += 1
                    if any(r in m.reason for r in _RESYNC_REASONS) and len(m.data) > 1:
                        pending = self._rescan(bytes(m.data), msgs[i + 1:])
                        break
                elif tp.startswith("UNKNOWN_"):
                    # no CRC check is possible for an id outside the dialect: if another frame
                    # start lies inside it, it may be a damaged header that swallowed a good frame
                    self.unknown += 1
                    raw = bytes(m.get_msgbuf())
                    if _MAGIC_V2 in raw[1:] or _MAGIC_V1 in raw[1:]:
                        pending = self._rescan(raw, msgs[i + 1:])
                        break
                else:
                    self.good += 1
                    out.append(m)
                    if self._signing:
                        self._mav.commit(m)
                        start = _frame_start_in_bad_signature(m)
                        if start is not None:
                            pending = self._rescan(bytes(m.get_msgbuf())[start - 1:], msgs[i + 1:])
                            break
            if pending is None:
                return out
        return out

    def _rescan(self, bad: bytes, later_msgs: list) -> bytes:
        """Bytes to parse again: the bad frame minus its first byte, the frames decoded after it
        (they came from bytes it may have swallowed), and everything still buffered."""
        later = b"".join(bytes(x.get_msgbuf()) for x in later_msgs)
        rest = bytes(self._mav.buf[self._mav.buf_index:])
        m = self._mav
        m.buf = bytearray()
        m.buf_index = 0
        m.expected_length = mavlink2.HEADER_LEN_V1 + 2
        return bad[1:] + later + rest


def _frame_start_in_bad_signature(m) -> int | None:
    """Where a frame start lies inside the signature block of a frame whose signature failed, or
    None. A frame cut short inside its signature still passes its CRC (which ends before the
    signature), so it takes the next frame's first bytes as its last ones: those are scanned again."""
    if getattr(m, "_aerodisp_sig_fault", None) != "bad":
        return None
    raw = bytes(m.get_msgbuf())
    block = len(raw) - mavlink2.MAVLINK_SIGNATURE_BLOCK_LEN
    for k in range(max(block, 1), len(raw)):
        if raw[k] in (mavlink2.PROTOCOL_MARKER_V2, mavlink2.PROTOCOL_MARKER_V1):
            return k
    return None


class RateMeter:
    """Arrival rate per message name over a sliding window: (n - 1) / span of the arrivals.
    Marked from the rx thread, read from the timer thread and status(): locked."""

    def __init__(self, window_s: float = 3.0):
        self.window_ns = int(window_s * 1e9)
        self._t: dict[str, collections.deque[int]] = {}
        self._lock = threading.Lock()

    def mark(self, name: str, t_ns: int) -> None:
        with self._lock:
            d = self._t.get(name)
            if d is None:
                d = self._t[name] = collections.deque()
            d.append(t_ns)
            while d and d[0] < t_ns - self.window_ns:
                d.popleft()

    def _rate(self, d: collections.deque[int], now_ns: int) -> float:
        if not d or d[-1] < now_ns - self.window_ns:
            return 0.0
        times = [t for t in d if t >= now_ns - self.window_ns]
        if len(times) < 3 or times[-1] - times[0] < 200_000_000:
            return 0.0  # a burst (e.g. ACKs of a request round) is not a rate
        return (len(times) - 1) / ((times[-1] - times[0]) / 1e9)

    def rate_hz(self, name: str, now_ns: int) -> float:
        with self._lock:
            d = self._t.get(name)
            return self._rate(d, now_ns) if d is not None else 0.0

    def rates(self, now_ns: int) -> dict[str, float]:
        with self._lock:
            out = {k: round(self._rate(d, now_ns), 2) for k, d in self._t.items()}
        return {k: v for k, v in out.items() if v > 0}

    def heard_within(self, name: str, now_ns: int, span_ns: int) -> bool:
        """Some `name` arrived in the last span_ns."""
        with self._lock:
            d = self._t.get(name)
            return bool(d) and now_ns - d[-1] <= span_ns

    def clear(self) -> None:
        with self._lock:
            self._t.clear()


def interval_us(hz: float) -> int:
    """SET_MESSAGE_INTERVAL param2: interval in us, -1 disables."""
    return -1 if hz <= 0 else int(round(1e6 / hz))


def send_set_message_interval(mav, target_system: int, target_component: int, msg_id: int, hz: float) -> None:
    mav.command_long_send(target_system, target_component, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                          float(msg_id), float(interval_us(hz)), 0, 0, 0, 0, 0)


def send_request_data_stream(mav, target_system: int, target_component: int, streams_hz: dict[str, float]) -> None:
    """One REQUEST_DATA_STREAM per group, at the highest rate asked of its members."""
    groups: dict[int, float] = {}
    for name, hz in streams_hz.items():
        g = DATA_STREAM_GROUP[name]
        groups[g] = max(groups.get(g, 0.0), hz)
    for g, hz in sorted(groups.items()):
        mav.request_data_stream_send(target_system, target_component, g, max(1, math.ceil(hz)), 1 if hz > 0 else 0)


@dataclass
class _Want:
    hz: float
    requested_ns: int = 0
    sends: int = 0


SLOW_STREAM_HZ = 2.0  # at or below: a 3 s rate window holds too few arrivals; delivered = heard lately


class StreamRequester:
    """Asks for exactly the configured streams and keeps asking until they arrive near their rate.

    A stream counts as delivered when its measured rate is >= 70 % of the asked rate. ACKs of
    SET_MESSAGE_INTERVAL do not say which message they answer, so the measured rate is the truth;
    the ACK results only decide between SET_MESSAGE_INTERVAL and the REQUEST_DATA_STREAM fallback."""

    RETRY_NS = 1_000_000_000
    GRACE_NS = 1_500_000_000
    RETRY_MAX_NS = 8_000_000_000
    NO_ACK_ROUNDS = 3

    def __init__(self, streams_hz: dict[str, float]):
        unknown = [n for n in streams_hz if n not in STREAM_IDS]
        if unknown:
            raise ValueError(f"unknown stream(s) {', '.join(unknown)} (known: {', '.join(STREAM_IDS)})")
        self.streams_hz = {k: v for k, v in streams_hz.items() if v > 0}
        self._want = {k: _Want(v) for k, v in self.streams_hz.items()}
        self.use_interval = True
        self.acks_accepted = 0
        self.acks_refused = 0
        self.requests_sent = 0
        self._rounds_without_ack = 0

    def reset(self, now_ns: int) -> None:
        """After an autopilot reboot or a reconnect: everything must be asked for again, except what
        was asked within GRACE_NS (the link talked again, then the reboot was detected: one round of
        requests, not two; a request that did not take is repeated by `due` as usual)."""
        self._want = {k: w if w.sends and now_ns - w.requested_ns < self.GRACE_NS else _Want(w.hz)
                      for k, w in self._want.items()}
        self._rounds_without_ack = 0

    def forget(self) -> None:
        """Everything asked so far went nowhere (the autopilot moved to a new address): ask again."""
        self._want = {k: _Want(v) for k, v in self.streams_hz.items()}
        self._rounds_without_ack = 0

    def on_ack(self, command: int, result: int) -> None:
        if command != mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
            return
        self._rounds_without_ack = 0
        if result == mavlink2.MAV_RESULT_ACCEPTED:
            self.acks_accepted += 1
        elif result in (mavlink2.MAV_RESULT_UNSUPPORTED, mavlink2.MAV_RESULT_DENIED, mavlink2.MAV_RESULT_FAILED):
            self.acks_refused += 1
            if self.acks_accepted == 0:
                self.use_interval = False

    def due(self, now_ns: int, rates: RateMeter) -> list[str]:
        """Streams to (re)request now."""
        out = []
        for name, w in self._want.items():
            if w.sends and (rates.rate_hz(name, now_ns) >= 0.7 * w.hz or
                            (w.hz <= SLOW_STREAM_HZ and rates.heard_within(name, now_ns, int(2.5e9 / w.hz)))):
                continue
            # retries back off (x2 per request, up to RETRY_MAX_NS): ArduPilot accepts LOCAL_POSITION_NED
            # but sends none until its EKF has an origin, 10-30 s after boot
            wait_ns = min(max(self.GRACE_NS, int(3e9 / w.hz)) << max(w.sends - 1, 0), self.RETRY_MAX_NS)
            if w.sends and now_ns - w.requested_ns < wait_ns:
                continue
            out.append(name)
        return out

    def tick(self, now_ns: int, rates: RateMeter, mav, target_system: int, target_component: int = 1) -> list[str]:
        names = self.due(now_ns, rates)
        if not names:
            return names
        if self.use_interval and self.acks_accepted == 0:
            self._rounds_without_ack += 1
            if self._rounds_without_ack > self.NO_ACK_ROUNDS:
                self.use_interval = False
        if self.use_interval:
            for n in names:
                send_set_message_interval(mav, target_system, target_component, STREAM_IDS[n], self._want[n].hz)
        else:
            send_request_data_stream(mav, target_system, target_component, {n: self._want[n].hz for n in names})
        for n in names:
            self._want[n].requested_ns = now_ns
            self._want[n].sends += 1
        self.requests_sent += len(names)
        return names

