"""`aerodisp ground`: the operator's terminal view of the downlink.

Listens where ground stations listen (udpin:127.0.0.1:14550 by default; any pymavlink connection
string works, e.g. a radio's serial port), sends a GCS HEARTBEAT once a second (ArduPilot only
forwards to links that have spoken) and prints each decoded summary, health line and event.
Everything that came over the air (event texts, target and value names) is printed through
`visible`: a control character or an ANSI escape from the payload (or anyone else on the radio's
channel) shows as `\x1b`, it does not recolour, move or rewrite the operator's terminal.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any, TextIO

from aerodisp.argtypes import POSITIVE_S, bounded_int, finite_float
from aerodisp.httpguard import host_name_arg
from aerodisp.messages import Event, Summary

SEVERITY_NAMES = ("EMERG", "ALERT", "CRIT", "ERROR", "WARN", "NOTICE", "INFO", "DEBUG")


def register(sub: Any) -> None:
    p = sub.add_parser("ground", help="terminal live view of the payload's summaries, health and events")
    p.add_argument("--connect", default="udpin:127.0.0.1:14550",
                   help="pymavlink connection to listen on (default udpin:127.0.0.1:14550)")
    p.add_argument("--duration", type=POSITIVE_S, default=None, help="stop after this many seconds")
    p.add_argument("--system", type=bounded_int(1, 255), default=255,
                   help="this ground station's MAVLink system id (default: %(default)s; the payload takes "
                        "commands only from its mavlink.gcs_systems, default 245 and 255)")
    p.add_argument("--web", metavar="[HOST:]PORT", default=None,
                   help="also serve the live view to a browser: PORT alone listens on 127.0.0.1 (port 0 = any "
                        "free port); HOST:PORT beyond loopback (e.g. 0.0.0.0:8080) needs --token-file")
    p.add_argument("--token-file", default=None,
                   help="with --web: a file whose first line is the token every request must carry "
                        "(Authorization: Bearer, or a browser's login at /login); mode 600")
    p.add_argument("--web-name", action="append", default=[], metavar="NAME", type=host_name_arg,
                   help="with --web: a host name this view is reached by (e.g. ground.local), accepted in the "
                        "Host header besides the loopback names and the address bound; repeatable")
    p.add_argument("--signing-key-file", default=None, metavar="FILE",
                   help="sign what the ground sends (MAVLink2) with this key: the payload's mavlink.signing_key_file "
                        "(64 hex digits or a passphrase, chmod 600); needed when the payload requires signed commands")
    p.add_argument("--quiet", action="store_true", help="with --web: print only the URL, not every summary")
    p.add_argument("--sse-renew-s", type=finite_float(0.05, 3600.0), default=15.0,
                   help="with --web: end each live event stream after this many seconds (the page reconnects "
                        "and loses nothing)")
    p.set_defaults(func=run)


def visible(text: str) -> str:
    """`text` as it may go to a terminal: backslashes doubled and every non-printable character
    (controls, ESC, DEL, C1, bidi overrides, line separators) as \\xNN / \\uNNNN, so what is shown
    is what was sent, unambiguously, and nothing in it acts on the terminal."""
    if text.isprintable() and "\\" not in text:
        return text
    out = []
    for c in text:
        if c == "\\":
            out.append("\\\\")
        elif c.isprintable():
            out.append(c)
        else:
            o = ord(c)
            out.append(f"\\x{o:02x}" if o < 0x100 else f"\\u{o:04x}" if o < 0x10000 else f"\\U{o:08x}")
    return "".join(out)


def _fmt(v: float | None, width: int = 7, prec: int = 2) -> str:
    return f"{'-':>{width}}" if v is None else f"{v:{width}.{prec}f}"


def format_summary(s: Summary) -> str:
    lines = [f"--- summary t={s.t_mono_ns / 1e9:10.1f} s, window {s.window_s:.0f} s"]
    h = s.health
    if h is not None:
        sync = "-" if h.sync_uncertainty_ns is None else f"{h.sync_uncertainty_ns / 1e3:.0f} us"
        free = "-" if h.storage_free_bytes is None else f"{h.storage_free_bytes / 2**30:.1f} GiB"
        lines.append(f"health: fps {h.camera_fps:.1f} frames {h.frames} drops {h.drops} latency {h.latency_ms:.1f} ms "
                     f"link {h.link_state} (rx errors {h.link_rx_errors}) sync {sync} free {free} "
                     f"{'REC' if h.recording else 'idle'} locked {h.targets_locked}/{h.targets_total}")
    lines.append(f"{'target':<12} {'lock':<9} {'x mm':>7} {'y mm':>7} {'z mm':>7} | {'rms x':>7} {'rms y':>7} "
                 f"{'rms z':>7} | {'f x Hz':>7} {'f y Hz':>7} {'f z Hz':>7}")
    for t in s.targets:
        lines.append(f"{visible(t.name):<12} {t.lock:<9} " + " ".join(_fmt(v) for v in t.latest_mm) + " | "
                     + " ".join(_fmt(v) for v in t.rms_mm) + " | " + " ".join(_fmt(v) for v in t.dominant_hz))
    return "\n".join(lines)


def format_item(item: Any) -> str:
    from aerodisp.ground.decode import CameraSeen, NamedValue

    if isinstance(item, Summary):
        return format_summary(item)
    if isinstance(item, Event):
        sev = SEVERITY_NAMES[item.severity] if 0 <= item.severity < len(SEVERITY_NAMES) else str(item.severity)
        return f"[{sev}] {visible(item.source)}: {visible(item.text)}"
    if isinstance(item, NamedValue):
        return f"value {visible(item.source)} {visible(item.name)} = {item.value:.3f}"
    if isinstance(item, CameraSeen):
        return f"camera found: system {item.system_id} component {item.component_id}"
    return repr(item)


def listen(connect: str, duration_s: float | None, out: TextIO, system_id: int = 255,
           signing_key_file: str | None = None) -> int:
    from aerodisp.ground.decode import GroundDecoder
    from aerodisp.ground.link import open_link, print_listening
    from aerodisp.timebase import now_ns

    link = open_link(connect, system_id, signing_key_file)
    if link is None:
        return 2
    conn = link.conn
    print_listening(link, connect, out)
    dec = GroundDecoder()
    t_end = None if duration_s is None else time.monotonic() + duration_s
    t_hb = 0.0
    try:
        while t_end is None or time.monotonic() < t_end:
            if time.monotonic() - t_hb >= 1.0:
                t_hb = time.monotonic()
                link.heartbeat()
            msg = conn.recv_match(blocking=True, timeout=0.2)
            if msg is None:
                continue
            for item in dec.feed(msg, now_ns()):
                print(format_item(item), file=out, flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        link.close()
    if dec.errors:
        print(f"decode errors: {dict(dec.errors)}", file=out, flush=True)
    print(f"summaries: {dec.summaries} ({dec.partial_summaries} partial)", file=out, flush=True)
    return 0


def run(args: argparse.Namespace) -> int:
    # a name the terminal's encoding cannot show comes out as \\xNN, never as a crash of the view
    sys.stdout.reconfigure(errors="backslashreplace")
    if args.web is None and (args.token_file is not None or args.web_name):
        print("aerodisp ground: --token-file and --web-name go with --web", file=sys.stderr)
        return 2
    if args.web is not None:
        from aerodisp.ground.web import serve

        return serve(args.connect, args.web, args.duration, sys.stdout, args.system, args.quiet, args.sse_renew_s,
                     args.token_file, args.web_name, args.signing_key_file)
    return listen(args.connect, args.duration, sys.stdout, args.system, args.signing_key_file)
