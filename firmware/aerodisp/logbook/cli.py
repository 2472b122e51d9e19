"""`aerodisp logs list | info | verify | export | repair | serve | pull`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from aerodisp.config import ConfigError


def _err(msg: str) -> int:
    print(f"aerodisp logs: {msg}", file=sys.stderr)
    return 2


def _fmt_bytes(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return str(n)


def _gaps_text(gaps: list[tuple[int, int]]) -> str:
    if not gaps:
        return "no gaps"
    worst = max(b - a for a, b in gaps) / 1e9
    return f"{len(gaps)} gap(s), longest {worst:.2f} s"


def _cmd_list(a) -> int:
    from aerodisp.logbook.inspect import segment_info
    from aerodisp.logbook.paths import segments

    segs = segments(Path(a.path))
    if not segs:
        print(f"{a.path}: no segments")
        return 0
    print(f"{'segment':28} {'status':9} {'duration':>9} {'size':>10} {'files':>5} {'chan':>4} {'messages':>9}  gaps")
    for seg in segs:
        s = segment_info(seg, a.gap_s)
        status = s.manifest.status if s.manifest else "?"
        print(f"{seg.name:28} {status:9} {s.duration_s:8.1f}s {_fmt_bytes(s.size_bytes):>10} {len(s.files):5d} "
              f"{len(s.counts):4d} {sum(s.counts.values()):9d}  {_gaps_text(s.gaps)}"
              + (f"  ({s.error})" if s.error else ""))
    return 0


def _print_file(fi) -> None:
    span = f"{(fi.t_last_ns - fi.t_first_ns) / 1e9:.2f} s" if fi.t_first_ns is not None else "empty"
    state = "indexed" if fi.indexed else "NOT indexed (unfinished: run `aerodisp logs repair`)"
    print(f"  {fi.path.name}: {_fmt_bytes(fi.size_bytes)}, {fi.chunks} chunks, {fi.messages} messages over {span}, "
          f"{state}")
    for lost in fi.lost:
        print(f"    lost {lost.length_bytes} bytes at offset {lost.offset}: {lost.reason}" + _span(lost))
    if fi.torn_at is not None:
        print(f"    torn end at byte {fi.torn_at} of {fi.size_bytes}: recovered everything before it")
    for g0, g1 in fi.gaps:
        print(f"    gap: no data for {(g1 - g0) / 1e9:.2f} s from t={g0 / 1e9:.3f}")


def _span(lost) -> str:
    if lost.t_start_ns is None:
        return ""
    t1 = f"{lost.t_end_ns / 1e9:.3f}" if lost.t_end_ns else "?"
    return f", t={lost.t_start_ns / 1e9:.3f}..{t1} s"


def _cmd_info(a) -> int:
    from aerodisp.logbook import manifest as mf
    from aerodisp.logbook.inspect import file_info, segment_info

    p = Path(a.path)
    if p.is_file() or not p.exists():
        from aerodisp.logbook.scan import check_path

        check_path(p)
        fi = file_info(p, a.gap_s)
        print(f"{p}:")
        _print_file(fi)
        for topic, n in sorted(fi.counts.items()):
            print(f"    {topic:34} {n:8d}")
        return 0
    from aerodisp.logbook.paths import segments

    for seg in segments(p):
        s = segment_info(seg, a.gap_s)
        m = s.manifest or mf.Manifest(name=seg.name, status="?")
        print(f"{seg.name}: {m.status}, {s.duration_s:.1f} s, {_fmt_bytes(s.size_bytes)}, started: {m.reason_started}, "
              f"stopped: {m.reason_stopped or '-'}, {_gaps_text(s.gaps)}")
        for fi in s.files:
            _print_file(fi)
        for topic, n in sorted(s.counts.items()):
            rate = n / s.duration_s if s.duration_s > 0 else 0.0
            print(f"    {topic:34} {n:8d}  {rate:7.1f}/s")
    return 0


def _cmd_verify(a) -> int:
    from aerodisp.logbook import manifest as mf
    from aerodisp.logbook.digests import file_digests
    from aerodisp.logbook.paths import log_files
    from aerodisp.logbook.scan import scan

    bad = 0
    for f in log_files(Path(a.path)):
        rep = scan(f)
        problems = [f"lost chunk at offset {x.offset} ({x.length_bytes} bytes): {x.reason}{_span(x)}" for x in rep.lost]
        if rep.torn_at is not None:
            problems.append(f"torn end at byte {rep.torn_at} of {rep.size_bytes} (no footer)")
        if rep.orphan_messages:
            problems.append(f"{rep.orphan_messages} messages of channels whose definition was lost")
        try:
            entry = {e.name: e for e in mf.load(f.parent).files}.get(f.name)
        except ConfigError:
            entry = None
        if entry and (entry.crc32 or entry.sha256):
            crc, sha = file_digests(f, sha256=bool(entry.sha256))
            if entry.crc32 and crc != entry.crc32:
                problems.append(f"crc32 {crc} differs from the manifest's {entry.crc32}")
            if entry.sha256 and sha != entry.sha256:
                problems.append("sha256 differs from the manifest")
        state = "OK" if not problems else "DAMAGED"
        print(f"{f}: {state}: {rep.chunks_ok} chunks with good CRC, {rep.messages} messages")
        for p in problems:
            print(f"  {p}")
        bad += bool(problems)
    return 1 if bad else 0


def _cmd_export(a) -> int:
    from aerodisp.logbook.export import export_csv
    from aerodisp.logbook.paths import log_files

    files = log_files(Path(a.path))
    if a.out in (None, "-"):
        n, notes = export_csv(files, sys.stdout)
    else:
        with open(a.out, "w", newline="") as out:
            n, notes = export_csv(files, out)
    for note in notes:
        print(f"aerodisp logs: {note}", file=sys.stderr)
    print(f"aerodisp logs: exported {n} rows from {len(files)} file(s)", file=sys.stderr)
    return 0


def _cmd_repair(a) -> int:
    from aerodisp.config import LogbookConfig
    from aerodisp.logbook.paths import segments
    from aerodisp.logbook.repair import repair_unfinished

    segments(Path(a.path))  # the one-line error for a bad path
    cfg = LogbookConfig()
    lines = repair_unfinished(Path(a.path), cfg.chunk_size_bytes, cfg.zstd_level, damaged=a.damaged)
    for line in lines or ["nothing to repair"]:
        print(line)
    return 0


def _cmd_serve(a) -> int:
    import math

    from aerodisp.httpguard import read_token_file
    from aerodisp.logbook.offload import make_server

    d = Path(a.dir)
    if not d.is_dir():
        return _err(f"{d}: not a directory")
    if not 0 <= a.port <= 65535:
        return _err(f"--port {a.port}: not a port (0 to 65535; 0 picks a free one)")
    if not (math.isfinite(a.idle_timeout_s) and 0 < a.idle_timeout_s <= 3600):
        return _err(f"--idle-timeout-s {a.idle_timeout_s}: must be more than 0 and at most 3600")
    if not 1 <= a.max_connections <= 256:
        return _err(f"--max-connections {a.max_connections}: must be from 1 to 256")
    token = read_token_file(a.token_file) if a.token_file else None
    try:
        srv = make_server(d, a.host, a.port, token=token, idle_timeout_s=a.idle_timeout_s,
                          max_connections=a.max_connections, host_names=tuple(a.allow_host))
    except OSError as e:
        return _err(f"cannot listen on {a.host}:{a.port}: {e.strerror or e}")
    host = f"[{a.host}]" if ":" in a.host else a.host
    print(f"serving finished segments of {d} read-only on http://{host}:{srv.server_address[1]}/"
          + (f" (bearer token of {a.token_file} required)" if token else ""), flush=True)
    try:
        srv.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        srv.server_close()
    return 0


def _cmd_pull(a) -> int:
    import math

    from aerodisp.httpguard import read_token_file
    from aerodisp.logbook.pull import pull

    if not (math.isfinite(a.timeout) and a.timeout > 0):
        return _err(f"--timeout {a.timeout}: must be a number of seconds above 0")
    token = read_token_file(a.token_file) if a.token_file else None
    n = pull(a.url, Path(a.dest), a.timeout, token=token)
    print(f"{n} file(s) copied")
    return 0


def _run(a) -> int:
    from aerodisp.logbook.pull import PullError
    from aerodisp.logbook.scan import LogFormatError

    try:
        return a.logs_func(a)
    except (LogFormatError, PullError, ConfigError) as e:
        return _err(str(e))
    except OSError as e:
        return _err(f"{e.filename or ''}: {e.strerror}".lstrip(": "))


def register(subparsers) -> None:
    p = subparsers.add_parser("logs", help="list, inspect, verify, export and offload flight logs (MCAP)")
    sub = p.add_subparsers(dest="logs_cmd", metavar="ACTION", required=True)

    def add(name: str, fn, help_: str) -> argparse.ArgumentParser:
        q = sub.add_parser(name, help=help_)
        q.set_defaults(func=_run, logs_func=fn)
        return q

    q = add("list", _cmd_list, "segments with duration, size, channels, messages and gaps")
    q.add_argument("path", help="log directory")
    q.add_argument("--gap-s", type=float, default=0.5, help="report stretches without data longer than this")
    q = add("info", _cmd_info, "one segment or file in detail")
    q.add_argument("path", help="segment folder, .mcap file or log directory")
    q.add_argument("--gap-s", type=float, default=0.5)
    q = add("verify", _cmd_verify, "check every chunk's CRC, the file's CRC-32 (and sha256 once served) against the manifest; report lost spans")
    q.add_argument("path")
    q = add("export", _cmd_export, "measurement records to CSV (t_s,target,x_mm,y_mm,z_mm,valid,...)")
    q.add_argument("path")
    q.add_argument("-o", "--out", help="CSV file (default: stdout)")
    q = add("repair", _cmd_repair, "rebuild unfinished files (the recorder also does this at start)")
    q.add_argument("path", help="log directory")
    q.add_argument("--damaged", action="store_true", help="also rebuild closed files that fail verification")
    q = add("serve", _cmd_serve, "serve finished segments read-only over HTTP (Range supported; docs/offload.md)")
    q.add_argument("dir")
    q.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default: %(default)s, this machine only); any other needs --token-file")
    q.add_argument("--port", type=int, default=8080, help="TCP port (default: %(default)s; 0 picks a free one)")
    q.add_argument("--token-file", help="file holding the bearer token every request must send (mode 600); "
                                        "required beyond loopback")
    q.add_argument("--allow-host", action="append", default=[], metavar="NAME",
                   help="a name clients use for this payload in the Host header (e.g. payload.local); repeatable. "
                        "Loopback names and the address a client connected to are always allowed")
    q.add_argument("--idle-timeout-s", type=float, default=30.0,
                   help="close a connection silent this long (default: %(default)s)")
    q.add_argument("--max-connections", type=int, default=8,
                   help="connections served at once, one thread each; more get 503 (default: %(default)s)")
    q = add("pull", _cmd_pull, "copy finished segments from `logs serve`, resuming, sha256-checked (damaged files refused)")
    q.add_argument("url", help="the server, e.g. http://PAYLOAD:8080/")
    q.add_argument("dest", help="local folder; segments are copied into it by name")
    q.add_argument("--timeout", type=float, default=30.0,
                   help="seconds to wait for the server on each read (default: %(default)s; the first listing "
                        "after a flight reads every new file on the payload)")
    q.add_argument("--token-file", help="file holding the server's bearer token (mode 600)")
