"""MAVLink connection strings: what `mavlink.autopilot`, the simulated autopilot's links and the
ground's `--connect` accept, parsed once (a leaf: the config checks them without the transports).

Connection strings (used by `mavlink.autopilot` and the simulated autopilot's links):

    udpin:HOST:PORT        bind HOST:PORT and wait; replies go to the address the autopilot's frames come
                           from (what mavlink-router and ArduPilot SERIALx-over-network do). PORT 0 = ephemeral.
    udpout:HOST:PORT       send to HOST:PORT from an ephemeral local port; read replies on that port
    serial:DEVICE[:BAUD]   pyserial, e.g. serial:/dev/serial0:921600 (BAUD default 115200)
    pty:DEVICE             a pseudo-terminal slave opened with pyserial (the baud rate means nothing there)
    fd:N                   an open file descriptor (e.g. a pty master), read and written with os.read/os.write
"""

from __future__ import annotations

from dataclasses import dataclass

DEFAULT_BAUD = 115_200


@dataclass(frozen=True)
class Endpoint:
    kind: str  # udpin | udpout | serial | pty | fd
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = DEFAULT_BAUD
    fd: int = -1

    def __str__(self) -> str:
        if self.kind in ("udpin", "udpout"):
            return f"{self.kind}:{self.host}:{self.port}"
        if self.kind == "fd":
            return f"fd:{self.fd}"
        if self.kind == "serial":
            return f"serial:{self.device}:{self.baud}"
        return f"{self.kind}:{self.device}"


def parse_endpoint(text: str) -> Endpoint:
    """Parse a connection string; ValueError with one line saying what is wrong."""
    kind, sep, rest = text.partition(":")
    if not sep or not rest:
        raise ValueError(f"connection {text!r}: expected udpin:HOST:PORT, udpout:HOST:PORT, "
                         "serial:DEVICE[:BAUD], pty:DEVICE or fd:N")
    if kind in ("udpin", "udpout"):
        host, sep, port_s = rest.rpartition(":")
        if not sep or not host:
            raise ValueError(f"connection {text!r}: expected {kind}:HOST:PORT")
        try:
            port = int(port_s)
        except ValueError:
            raise ValueError(f"connection {text!r}: port {port_s!r} is not a number") from None
        if not 0 <= port <= 65535 or (kind == "udpout" and port == 0):
            raise ValueError(f"connection {text!r}: port {port} out of range")
        return Endpoint(kind, host=host, port=port)
    if kind == "serial":
        device, sep, baud_s = rest.rpartition(":")
        if not sep:
            device, baud_s = rest, str(DEFAULT_BAUD)
        try:
            baud = int(baud_s)
        except ValueError:
            raise ValueError(f"connection {text!r}: baud {baud_s!r} is not a number") from None
        if baud <= 0:
            raise ValueError(f"connection {text!r}: baud must be > 0")
        return Endpoint("serial", device=device, baud=baud)
    if kind == "pty":
        return Endpoint("pty", device=rest)
    if kind == "fd":
        try:
            return Endpoint("fd", fd=int(rest))
        except ValueError:
            raise ValueError(f"connection {text!r}: fd {rest!r} is not a number") from None
    raise ValueError(f"connection {text!r}: unknown kind {kind!r} (udpin, udpout, serial, pty, fd)")
