"""The simulated autopilot: real MAVLink2 (ardupilotmega) that behaves like ArduPilot where the
payload depends on it.

- HEARTBEAT at 1 Hz on every link, unprompted; nothing else until asked: SET_MESSAGE_INTERVAL
  (GET_MESSAGE_INTERVAL reports it back), MAV_CMD_REQUEST_MESSAGE, REQUEST_DATA_STREAM; intervals
  are per link, as ArduPilot keeps them per channel.
- ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED, GLOBAL_POSITION_INT and SYSTEM_TIME from the same
  UavTrajectory the simulated camera renders (t_s = (t_mono_ns - epoch_ns) / 1e9). Each message is
  sampled at the host instant its time_boot_ms denotes exactly (a whole millisecond of the boot
  clock), so truth for a message is the trajectory at to_mono(time_boot_ms).
- A boot clock of its own: t_boot_ns = (t_mono_ns - boot_mono_ns) * (1 + drift_ppm * 1e-6).
- A 400 Hz main loop: received messages wait for the next loop pass (0-2.5 ms), TIMESYNC replies
  are stamped then, as ArduPilot's are.
- Routing like ArduPilot's MAVLink_routing: it learns which (system, component) talks on which link,
  forwards a message only to links with a matching learned route (broadcasts to every link that has
  spoken), never back to where it came from; it ACKs only commands addressed to itself.
- Optional jitter: each sent packet is delayed by 0..jitter_ms, order kept.
- reboot(): the boot clock restarts at 0, stream intervals and routes are forgotten.
"""

from __future__ import annotations

import collections
import json
import math
import random
import select
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from aerodisp.mavlink import mavlink2
from aerodisp.mavlink.streams import DATA_STREAM_GROUP, STREAM_IDS, MavParser
from aerodisp.mavlink.transport import Transport, TransportError, UdpTransport, make_transport
from aerodisp.sim.uav import UavParams, UavTrajectory
from aerodisp.timebase import now_ns

EARTH_RADIUS_M = 6_378_137.0
LOOP_HZ = 400.0
# Commands handled by the simulated autopilot itself.
_CMD_SET_INTERVAL = mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
_CMD_GET_INTERVAL = mavlink2.MAV_CMD_GET_MESSAGE_INTERVAL
_CMD_REQUEST_MESSAGE = mavlink2.MAV_CMD_REQUEST_MESSAGE


@dataclass(frozen=True)
class SimAutopilotParams:
    companion: str = "udpout:127.0.0.1:14560"
    gcs: str | None = "udpout:127.0.0.1:14550"
    uav: UavParams = field(default_factory=UavParams)
    seed: int = 1
    epoch_ns: int | None = None  # trajectory t = 0; default: now at construction
    system_id: int = 1
    component_id: int = mavlink2.MAV_COMP_ID_AUTOPILOT1
    boot_age_s: float = 5.0
    drift_ppm: float = 20.0
    jitter_ms: float = 0.0
    gps_time: bool = True
    home_lat_deg: float = 44.9745  # a bridge over the Mississippi in Minneapolis
    home_lon_deg: float = -93.2356
    home_alt_m: float = 250.0
    reboot_at_s: tuple[float, ...] = ()  # seconds after start
    truth_out: str | None = None
    loop_hz: float = LOOP_HZ
    message_interval: bool = True  # False: answer SET_MESSAGE_INTERVAL with UNSUPPORTED (old firmware)


class Outbox:
    """Packets of one link, each delayed by 0..jitter, never reordered."""

    def __init__(self, jitter_ns: int, rnd: random.Random):
        self.q: collections.deque[tuple[int, bytes]] = collections.deque()
        self.jitter_ns = jitter_ns
        self.rnd = rnd
        self._last_due = 0

    def put(self, data: bytes) -> None:
        t = now_ns()
        due = t + (int(self.rnd.uniform(0, self.jitter_ns)) if self.jitter_ns else 0)
        due = max(due, self._last_due)
        self._last_due = due
        self.q.append((due, data))

    def next_due(self) -> int | None:
        return self.q[0][0] if self.q else None


class _QueueFile:
    def __init__(self, box: Outbox):
        self.box = box

    def write(self, buf) -> None:
        self.box.put(bytes(buf))


class SimLink:
    def __init__(self, name: str, transport: Transport, ap: SimAutopilot):
        self.name = name
        self.t = transport
        self.parser = MavParser()
        self.box = Outbox(int(ap.p.jitter_ms * 1e6), ap.rnd)
        self.mav = mavlink2.MAVLink(_QueueFile(self.box), ap.p.system_id, ap.p.component_id)
        self.intervals: dict[int, list[int]] = {}  # msg id -> [interval_ns, next_due_ns]
        self.routes: set[tuple[int, int]] = set()
        self.rx: list = []
        self.tx_packets = 0

    def flush(self, now: int) -> None:
        while self.box.q and self.box.q[0][0] <= now:
            _, data = self.box.q.popleft()
            try:
                if self.t.write(data):
                    self.tx_packets += 1
            except TransportError:
                pass  # a peer that is gone loses the packet, as a radio would


class SimAutopilot:
    def __init__(self, p: SimAutopilotParams):
        self.p = p
        self.rnd = random.Random(p.seed * 7919 + 17)
        self.traj = UavTrajectory(p.uav, p.seed)
        t0 = now_ns()
        self.epoch_ns = p.epoch_ns if p.epoch_ns is not None else t0
        self.start_ns = t0
        self.boot_mono_ns = t0 - int(p.boot_age_s * 1e9)
        self._k = 1.0 + p.drift_ppm * 1e-6
        self.links: list[SimLink] = []
        self._stop = threading.Event()
        self._reboot_flag = False  # set from a signal handler: plain flags, no lock
        self._stop_flag = False
        self._reboots_left = sorted(p.reboot_at_s)
        self.reboots = 0
        self.timesync_replies = 0
        self.acks: collections.Counter[tuple[int, int]] = collections.Counter()  # (command, result)
        self.forwarded = 0
        self.armed = False
        self._thread: threading.Thread | None = None
        self._next_hb = t0
        try:
            for name, conn in (("companion", p.companion), ("gcs", p.gcs)):
                if conn:
                    t = make_transport(conn)
                    t.open()
                    self.links.append(SimLink(name, t, self))
        except (TransportError, ValueError):
            for lk in self.links:
                lk.t.close()
            raise
        self._truth("boot")

    # --------------------------------------------------------------------- clock
    def boot_ns(self, t_mono_ns: int) -> int:
        return int((t_mono_ns - self.boot_mono_ns) * self._k)

    def mono_of_boot_ns(self, t_boot_ns: int) -> int:
        return self.boot_mono_ns + int(round(t_boot_ns / self._k))

    def true_offset_ns(self, t_mono_ns: int) -> int:
        """t_boot - t_mono at host time t_mono_ns: what the payload's time sync estimates."""
        return self.boot_ns(t_mono_ns) - t_mono_ns

    def link(self, name: str) -> SimLink:
        return next(lk for lk in self.links if lk.name == name)

    def local_port(self, name: str) -> int:
        t = self.link(name).t
        return t.local_port if isinstance(t, UdpTransport) else 0

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> SimAutopilot:
        self._thread = threading.Thread(target=self.run, name="sim-autopilot", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for lk in self.links:
            lk.t.close()

    def request_stop(self) -> None:
        self._stop_flag = True

    def request_reboot(self) -> None:
        """Thread- and signal-safe: the main loop reboots at its next pass."""
        self._reboot_flag = True

    def reboot(self) -> None:
        now = now_ns()
        self.boot_mono_ns = now
        self.armed = False
        for lk in self.links:
            lk.intervals.clear()
            lk.routes.clear()
        self.reboots += 1
        self._truth("reboot")

    def run(self, duration_s: float | None = None) -> None:
        period = int(1e9 / self.p.loop_hz)
        next_tick = now_ns()
        end = None if duration_s is None else now_ns() + int(duration_s * 1e9)
        while not (self._stop_flag or self._stop.is_set()):
            now = now_ns()
            if end is not None and now >= end:
                break
            dues = [d for d in (lk.box.next_due() for lk in self.links) if d is not None]
            wake = min([next_tick, *dues])
            self._wait_rx(max(0.0, (wake - now) / 1e9))
            now = now_ns()
            for lk in self.links:
                lk.flush(now)
            if now >= next_tick:
                next_tick += period
                if next_tick < now:  # fell behind (machine busy): keep the phase, skip passes
                    next_tick = now + period - (now - next_tick) % period
                self._main_loop(now)

    def _wait_rx(self, timeout_s: float) -> None:
        fds = {}
        for lk in self.links:
            if lk.t.is_open:
                fds[lk.t.fileno()] = lk
        try:
            r, _, _ = select.select(list(fds), [], [], min(timeout_s, 0.05))
        except (OSError, ValueError):
            r = []
        for fd in r:
            lk = fds[fd]
            try:
                data = lk.t.read(0.0)
            except TransportError:
                continue
            if data:
                lk.rx.extend(lk.parser.feed(data))
                if isinstance(lk.t, UdpTransport):
                    lk.parser.reset()
                    if lk.rx:
                        lk.t.accept_peer()

    # ------------------------------------------------------------------ main loop
    def _main_loop(self, now: int) -> None:
        if self._reboots_left and now >= self.start_ns + int(self._reboots_left[0] * 1e9):
            self._reboots_left.pop(0)
            self.reboot()
        if self._reboot_flag:
            self._reboot_flag = False
            self.reboot()
        for lk in self.links:
            msgs, lk.rx = lk.rx, []
            for m in msgs:
                self._receive(lk, m, now)
        if now >= self._next_hb:
            self._next_hb += 1_000_000_000
            for lk in self.links:
                self._heartbeat(lk)
        sample = None
        for lk in self.links:
            for mid, iv in lk.intervals.items():
                if now < iv[1]:
                    continue
                iv[1] += iv[0]
                if iv[1] < now:
                    iv[1] = now + iv[0]
                sample = sample or self._sample(now)
                self._send_stream(lk, mid, sample)

    def _sample(self, now: int) -> dict:
        """The trajectory at the whole boot millisecond just passed."""
        boot_ms = self.boot_ns(now) // 1_000_000
        t_stamp = self.mono_of_boot_ns(boot_ms * 1_000_000)
        st = self.traj.state((t_stamp - self.epoch_ns) / 1e9)
        unix_us = (time.time_ns() - (now_ns() - t_stamp)) // 1000 if self.p.gps_time else 0
        return {"boot_ms": int(boot_ms), "st": st, "unix_us": int(unix_us)}

    def _send_stream(self, lk: SimLink, mid: int, s: dict) -> None:
        st, ms, mav = s["st"], s["boot_ms"] & 0xFFFFFFFF, lk.mav
        if mid == mavlink2.MAVLINK_MSG_ID_ATTITUDE:
            r, p_, y = (float(v) for v in st.euler_rad)
            mav.attitude_send(ms, r, p_, y, *(float(v) for v in st.rates_rad_s))
        elif mid == mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            q = [float(v) for v in st.q_wxyz]
            mav.attitude_quaternion_send(ms, *q, *(float(v) for v in st.rates_rad_s))
        elif mid == mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            mav.local_position_ned_send(ms, *(float(v) for v in st.pos_ned_m), *(float(v) for v in st.vel_ned_m_s))
        elif mid == mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            lat, lon, alt = self.ned_to_lla(st.pos_ned_m)
            v = st.vel_ned_m_s
            hdg = int(round(math.degrees(st.euler_rad[2]) % 360 * 100)) % 36000
            mav.global_position_int_send(ms, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
                                         int(round(-st.pos_ned_m[2] * 1000)), int(round(v[0] * 100)),
                                         int(round(v[1] * 100)), int(round(v[2] * 100)), hdg)
        elif mid == mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME:
            mav.system_time_send(s["unix_us"], ms)

    def ned_to_lla(self, ned_m) -> tuple[float, float, float]:
        """Flat earth around home: fine over the few metres a hovering UAV moves."""
        n, e, d = (float(x) for x in ned_m)
        lat = self.p.home_lat_deg + math.degrees(n / EARTH_RADIUS_M)
        lon = self.p.home_lon_deg + math.degrees(e / (EARTH_RADIUS_M * math.cos(math.radians(self.p.home_lat_deg))))
        return lat, lon, self.p.home_alt_m - d

    # -------------------------------------------------------------- receive side
    def _receive(self, lk: SimLink, m, now: int) -> None:
        src = (m.get_srcSystem(), m.get_srcComponent())
        if src != (self.p.system_id, self.p.component_id):
            lk.routes.add(src)
        names = m.get_fieldnames()
        tsys = getattr(m, "target_system", 0) if "target_system" in names else 0
        tcomp = getattr(m, "target_component", 0) if "target_component" in names else 0
        for other in self.links:
            if other is lk or not other.routes:
                continue
            if tsys == 0 or any(s == tsys and (tcomp == 0 or c == tcomp) for s, c in other.routes):
                other.mav.file.write(m.get_msgbuf())
                self.forwarded += 1
        if tsys not in (0, self.p.system_id) or tcomp not in (0, self.p.component_id):
            return
        tp = m.get_type()
        if tp == "TIMESYNC" and m.tc1 == 0:
            lk.mav.timesync_send(self.boot_ns(now), m.ts1)
            self.timesync_replies += 1
        elif tp == "COMMAND_LONG" and tsys == self.p.system_id:
            self._command(lk, m, now)
        elif tp == "COMMAND_INT" and tsys == self.p.system_id:
            self._ack(lk, m, mavlink2.MAV_RESULT_UNSUPPORTED)
        elif tp == "REQUEST_DATA_STREAM" and tsys == self.p.system_id:
            self._data_stream(lk, m, now)

    def _heartbeat(self, lk: SimLink) -> None:
        base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
        state = mavlink2.MAV_STATE_ACTIVE if self.armed else mavlink2.MAV_STATE_STANDBY
        lk.mav.heartbeat_send(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, base, 5, state)

    def _ack(self, lk: SimLink, m, result: int) -> None:
        lk.mav.command_ack_send(m.command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent())
        self.acks[(m.command, result)] += 1

    def _command(self, lk: SimLink, m, now: int) -> None:
        cmd, p1, p2 = m.command, m.param1, m.param2
        msg_id = int(p1) if math.isfinite(p1) else -1
        if cmd == _CMD_SET_INTERVAL:
            if not self.p.message_interval:
                self._ack(lk, m, mavlink2.MAV_RESULT_UNSUPPORTED)
            elif msg_id not in STREAM_IDS.values() or not math.isfinite(p2):
                self._ack(lk, m, mavlink2.MAV_RESULT_FAILED)
            else:
                if p2 > 0:
                    lk.intervals[msg_id] = [int(p2 * 1000), now]
                else:  # -1 disables; 0 is "default rate", which here (as with SRx = 0) is off
                    lk.intervals.pop(msg_id, None)
                self._ack(lk, m, mavlink2.MAV_RESULT_ACCEPTED)
        elif cmd == _CMD_GET_INTERVAL:
            if msg_id not in STREAM_IDS.values():
                lk.mav.message_interval_send(max(msg_id, 0) & 0xFFFF, 0)  # 0: not available
            else:
                iv = lk.intervals.get(msg_id)
                lk.mav.message_interval_send(msg_id, -1 if iv is None else iv[0] // 1000)
            self._ack(lk, m, mavlink2.MAV_RESULT_ACCEPTED)
        elif cmd == _CMD_REQUEST_MESSAGE:
            if msg_id in STREAM_IDS.values():
                self._ack(lk, m, mavlink2.MAV_RESULT_ACCEPTED)
                self._send_stream(lk, msg_id, self._sample(now))
            elif msg_id == mavlink2.MAVLINK_MSG_ID_HEARTBEAT:
                self._ack(lk, m, mavlink2.MAV_RESULT_ACCEPTED)
                self._heartbeat(lk)
            elif msg_id == mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                self._ack(lk, m, mavlink2.MAV_RESULT_ACCEPTED)
                self._send_version(lk)
            else:
                self._ack(lk, m, mavlink2.MAV_RESULT_FAILED)
        elif cmd == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM and p1 in (0.0, 1.0):
            self.armed = p1 == 1.0
            self._ack(lk, m, mavlink2.MAV_RESULT_ACCEPTED)
            for other in self.links:  # the new state goes out at once, as ArduPilot's next heartbeat would
                self._heartbeat(other)
        elif cmd == mavlink2.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN and p1 == 1.0:  # reboot the autopilot
            self._ack(lk, m, mavlink2.MAV_RESULT_ACCEPTED)
            self.request_reboot()
        elif cmd == mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:  # the older way ground stations ask
            self._ack(lk, m, mavlink2.MAV_RESULT_ACCEPTED)
            self._send_version(lk)
        else:
            self._ack(lk, m, mavlink2.MAV_RESULT_UNSUPPORTED)

    def _send_version(self, lk: SimLink) -> None:
        """AUTOPILOT_VERSION as ArduCopter 4.7-dev fills it (MAVSDK and QGC ask on connect)."""
        caps = (mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET)
        version = (4 << 24) | (7 << 16) | (0 << 8) | 0  # 4.7.0, FIRMWARE_VERSION_TYPE_DEV = 0
        lk.mav.autopilot_version_send(caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
                                      0x5A17_0000_0000_0000 | self.p.system_id)

    def _data_stream(self, lk: SimLink, m, now: int) -> None:
        ids = [STREAM_IDS[n] for n, g in DATA_STREAM_GROUP.items()
               if m.req_stream_id in (g, mavlink2.MAV_DATA_STREAM_ALL)]
        for mid in ids:
            if m.start_stop and m.req_message_rate > 0:
                lk.intervals[mid] = [int(1e9 / m.req_message_rate), now]
            else:
                lk.intervals.pop(mid, None)

    # ---------------------------------------------------------------------- truth
    def truth_at(self, t_mono_ns: int) -> dict:
        """What a test compares with: boot time, offset and the trajectory state at t_mono_ns."""
        st = self.traj.state((t_mono_ns - self.epoch_ns) / 1e9)
        return {"t_boot_ns": self.boot_ns(t_mono_ns), "offset_ns": self.true_offset_ns(t_mono_ns),
                "q_wxyz": np.asarray(st.q_wxyz), "pos_ned_m": np.asarray(st.pos_ned_m)}

    def _truth(self, event: str) -> None:
        if not self.p.truth_out:
            return
        rec = {"event": event, "t_mono_ns": now_ns(), "boot_mono_ns": self.boot_mono_ns,
               "drift_ppm": self.p.drift_ppm, "epoch_ns": self.epoch_ns, "seed": self.p.seed,
               "system_id": self.p.system_id,
               "ports": {lk.name: (lk.t.local_port if isinstance(lk.t, UdpTransport) else 0) for lk in self.links}}
        with Path(self.p.truth_out).open("a") as f:
            f.write(json.dumps(rec) + "\n")
