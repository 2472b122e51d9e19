"""Byte transports under a MAVLink link: UDP (bind-and-wait or send-to), serial (pyserial), and an
already open file descriptor (a pty master held by a test or a parent process).

Connection strings: aerodisp.endpoints.

A transport is opened once; `read` blocks at most `timeout_s`; a vanished port raises TransportError,
and the link decides when to `reopen`.
"""

from __future__ import annotations

import errno
import os
import select
import socket
import threading

from aerodisp.endpoints import Endpoint, parse_endpoint

UDP_MAX_BYTES = 65_535
SERIAL_READ_BYTES = 4096


class TransportError(OSError):
    """The port is gone or cannot be opened; the message is one line naming it."""


class PortInUse(TransportError):
    """udpin: another process is bound to the port (a second `aerodisp run`, mavlink-router, a GCS)."""


class Transport:
    """One byte pipe. Subclasses implement _open/_read/_write/_close."""

    def __init__(self, ep: Endpoint):
        self.ep = ep
        self._wlock = threading.Lock()
        self.is_open = False

    def open(self) -> None:
        try:
            self._open()
        except TransportError:
            raise
        except (OSError, ValueError) as e:
            raise TransportError(f"{self.ep}: cannot open: {getattr(e, 'strerror', None) or e}") from None
        self.is_open = True

    def reopen(self) -> None:
        self.close()
        self.open()

    def read(self, timeout_s: float) -> bytes:
        """Bytes that arrived within timeout_s (b'' if none). One UDP datagram per call."""
        if not self.is_open:
            raise TransportError(f"{self.ep}: not open")
        try:
            return self._read(timeout_s)
        except TransportError:
            raise
        except (OSError, ValueError) as e:
            raise TransportError(f"{self.ep}: read failed: {getattr(e, 'strerror', None) or e}") from None

    def write(self, data: bytes) -> bool:
        """Send bytes; False when there is nowhere to send them yet (udpin with no peer)."""
        if not self.is_open:
            return False
        with self._wlock:
            try:
                return self._write(data)
            except (OSError, ValueError) as e:
                raise TransportError(f"{self.ep}: write failed: {getattr(e, 'strerror', None) or e}") from None

    def close(self) -> None:
        if self.is_open:
            self.is_open = False
            try:
                self._close()
            except OSError:
                pass

    def fileno(self) -> int:
        raise NotImplementedError

    # backend hooks
    def _open(self) -> None:
        raise NotImplementedError

    def _read(self, timeout_s: float) -> bytes:
        raise NotImplementedError

    def _write(self, data: bytes) -> bool:
        raise NotImplementedError

    def _close(self) -> None:
        raise NotImplementedError


class UdpTransport(Transport):
    def __init__(self, ep: Endpoint):
        super().__init__(ep)
        self._sock: socket.socket | None = None
        self.peer: tuple[str, int] | None = (ep.host, ep.port) if ep.kind == "udpout" else None
        self.local_port = 0  # kept across reopen so an ephemeral udpin port stays the same
        self.last_addr: tuple[str, int] | None = None

    def _open(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            if self.ep.kind == "udpin":
                # No SO_REUSEADDR: with it a second process binds the same port and the two silently
                # share (or steal) the autopilot's datagrams. A UDP port has no TIME_WAIT, so a reopen
                # binds again without it.
                port = self.local_port or self.ep.port
                try:
                    s.bind((self.ep.host, port))
                except OSError as e:
                    if e.errno == errno.EADDRINUSE:
                        raise PortInUse(f"{self.ep}: port in use: another process (a second aerodisp run, "
                                        f"mavlink-router, a ground station) is bound to UDP {port}") from None
                    raise
            else:
                s.bind(("0.0.0.0" if self.ep.host not in ("127.0.0.1", "localhost") else "127.0.0.1",
                        self.local_port))
            self.local_port = s.getsockname()[1]
        except BaseException:
            s.close()
            raise
        self._sock = s

    def fileno(self) -> int:
        assert self._sock is not None
        return self._sock.fileno()

    def _read(self, timeout_s: float) -> bytes:
        assert self._sock is not None
        r, _, _ = select.select([self._sock], [], [], max(0.0, timeout_s))
        if not r:
            return b""
        try:
            data, addr = self._sock.recvfrom(UDP_MAX_BYTES)
        except ConnectionRefusedError:
            return b""  # ICMP port unreachable from an earlier send: the peer is not up yet
        self.last_addr = addr
        if self.ep.kind == "udpin" and self.peer is None:
            self.peer = addr
        return data

    def accept_peer(self) -> None:
        """udpin: reply to the sender of the last datagram. The link calls this only when that
        datagram held a frame from the autopilot, so junk or another sender cannot steal the link."""
        if self.ep.kind == "udpin" and self.last_addr is not None:
            self.peer = self.last_addr

    def _write(self, data: bytes) -> bool:
        if self.peer is None or self._sock is None:
            return False
        try:
            self._sock.sendto(data, self.peer)
        except ConnectionRefusedError:
            return False
        return True

    def _close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


class SerialTransport(Transport):
    def __init__(self, ep: Endpoint):
        super().__init__(ep)
        self._ser = None

    def _open(self) -> None:
        import serial  # pyserial; imported here so UDP-only use does not need it

        try:
            self._ser = serial.Serial(self.ep.device, self.ep.baud, timeout=0, write_timeout=1.0,
                                      exclusive=False)
        except serial.SerialException as e:
            raise TransportError(f"{self.ep}: cannot open: {e}") from None

    def fileno(self) -> int:
        return self._ser.fileno()

    def _read(self, timeout_s: float) -> bytes:
        import serial

        try:
            r, _, _ = select.select([self._ser.fileno()], [], [], max(0.0, timeout_s))
            if not r:
                return b""
            return self._ser.read(SERIAL_READ_BYTES)
        except serial.SerialException as e:
            # pyserial reports a vanished device as "readiness to read but returned no data"
            raise TransportError(f"{self.ep}: read failed: {e}") from None

    def _write(self, data: bytes) -> bool:
        import serial

        try:
            self._ser.write(data)
        except serial.SerialException as e:
            raise TransportError(f"{self.ep}: write failed: {e}") from None
        return True

    def _close(self) -> None:
        if self._ser is not None:
            self._ser.close()
            self._ser = None


class FdTransport(Transport):
    """An fd owned by someone else (not closed here). EIO on a pty master means no slave is open
    yet: treated as silence, so the link's watchdog decides, not a crash."""

    def _open(self) -> None:
        os.fstat(self.ep.fd)
        os.set_blocking(self.ep.fd, False)

    def fileno(self) -> int:
        return self.ep.fd

    def _read(self, timeout_s: float) -> bytes:
        r, _, _ = select.select([self.ep.fd], [], [], max(0.0, timeout_s))
        if not r:
            return b""
        try:
            return os.read(self.ep.fd, SERIAL_READ_BYTES)
        except BlockingIOError:
            return b""
        except OSError as e:
            if e.errno == errno.EIO:
                threading.Event().wait(min(timeout_s, 0.05))  # slave side closed: wait, do not spin
                return b""
            raise

    def _write(self, data: bytes) -> bool:
        view = memoryview(data)
        while view:
            try:
                n = os.write(self.ep.fd, view)
            except BlockingIOError:
                select.select([], [self.ep.fd], [], 0.1)
                continue
            view = view[n:]
        return True

    def _close(self) -> None:
        pass


def make_transport(conn: str) -> Transport:
    """Parse only (open later, e.g. with retries); ValueError on a bad string."""
    ep = parse_endpoint(conn)
    if ep.kind in ("udpin", "udpout"):
        return UdpTransport(ep)
    if ep.kind in ("serial", "pty"):
        return SerialTransport(ep)
    return FdTransport(ep)


def open_transport(conn: str) -> Transport:
    """Parse and open; TransportError (one line) when the port cannot be opened."""
    t = make_transport(conn)
    t.open()
    return t
