"""`aerodisp logs list | info | verify | export | repair | serve | pull`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from aerodisp.argtypes import POSITIVE_S, bounded_int, finite_float
from aerodisp.config import ConfigError
from aerodisp.httpguard import host_name_arg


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


def _segment_gaps(s) -> str:
    """Gaps in what is readable; never "no gaps" for a segment that has lost data."""
    if not s.gaps and any(x.in_data for x in s.lost):
        return "data lost"
    return _gaps_text(s.gaps)


_SHALLOW = "sizes, footers, indexes checked; --deep reads every CRC"
_DEEP = "every chunk's CRC and each file's CRC-32 checked"


def _cmd_list(a) -> int:
    from aerodisp.logbook.inspect import segment_info
    from aerodisp.logbook.paths import segments

    segs = segments(Path(a.path))
    if not segs:
        print(f"{a.path}: no segments")
        return 0
    print(f"{'segment':28} {'status':10} {'duration':>9} {'size':>10} {'files':>5} {'chan':>4} {'messages':>9}  "
          f"gaps; damage and losses ({_DEEP if a.deep else _SHALLOW})")
    for seg in segs:
        s = segment_info(seg, a.gap_s, a.deep)
        print(f"{seg.name:28} {s.status:10} {s.duration_s:8.1f}s {_fmt_bytes(s.size_bytes):>10} {len(s.files):5d} "
              f"{len(s.counts):4d} {sum(s.counts.values()):9d}  " + "; ".join([_segment_gaps(s), *s.brief()]))
    return 0


def _print_file(fi, repair_path: str) -> None:
    from aerodisp.logbook.inspect import advice

    span = f"{(fi.t_last_ns - fi.t_first_ns) / 1e9:.2f} s" if fi.t_first_ns is not None else "empty"
    state = "indexed" if fi.indexed else "NOT indexed"
    head = "" if fi.whole else f"{fi.state.upper()}: "
    readable = f" ({fi.readable} readable)" if fi.readable is not None and fi.readable != fi.messages else ""
    print(f"  {fi.path.name}: {head}{_fmt_bytes(fi.size_bytes)}, {fi.chunks} chunks, {fi.messages} messages{readable} "
          f"over {span}, {state}")
    for line in fi.problems:
        print(f"    {line}")
    for line in fi.notes:
        print(f"    note: {line}")
    for g0, g1 in fi.gaps:
        print(f"    gap: no data for {(g1 - g0) / 1e9:.2f} s from t={g0 / 1e9:.3f}")
    tip = advice(fi, repair_path)
    if tip:
        print(f"    {tip}")


def _segment_of(p: Path) -> Path | None:
    from aerodisp.logbook import manifest as mf

    return p.parent if (p.parent / mf.MANIFEST).exists() else None


def _file_info(p: Path, gap_s: float, deep: bool):
    """The file with its manifest entry when it is in a segment; else on its own (LogFormatError for
    a path that is no MCAP file)."""
    from aerodisp.logbook.inspect import file_in_segment, file_info
    from aerodisp.logbook.scan import check_path

    if not p.exists():
        check_path(p)
    fi = file_in_segment(p, gap_s, deep) if _segment_of(p) else None
    return fi if fi is not None else file_info(p, gap_s, deep)


def _cmd_info(a) -> int:
    from aerodisp.logbook import manifest as mf
    from aerodisp.logbook.inspect import segment_info

    p = Path(a.path)
    checked = _DEEP if a.deep else _SHALLOW
    if p.is_file() or not p.exists():
        fi = _file_info(p, a.gap_s, a.deep)
        print(f"{p}: {fi.state} ({checked})")
        _print_file(fi, str(p))
        for topic, n in sorted(fi.counts.items()):
            print(f"    {topic:34} {n:8d}")
        return 0
    from aerodisp.logbook.paths import segments

    for seg in segments(p):
        s = segment_info(seg, a.gap_s, a.deep)
        m = s.manifest or mf.Manifest(name=seg.name, status="?")
        print(f"{seg.name}: {s.status}, {s.duration_s:.1f} s, {_fmt_bytes(s.size_bytes)}, started: {m.reason_started}, "
              f"stopped: {m.reason_stopped or '-'}, {_segment_gaps(s)} ({checked})")
        if s.error:
            print(f"  {s.error}")
        for line in s.notes:
            print(f"  note: {line}")
        for fi in s.files:
            _print_file(fi, str(seg))
        if s.unfinished and not any(f.action != "keep" for f in s.files):
            print(f"  repair: `aerodisp logs repair {seg}` marks it finished (its files are whole)")
        for topic, n in sorted(s.counts.items()):
            rate = n / s.duration_s if s.duration_s > 0 else 0.0
            print(f"    {topic:34} {n:8d}  {rate:7.1f}/s")
    return 0


def _verified(fi, label: str) -> bool:
    """Print one file's verdict; True when it is whole."""
    from aerodisp.logbook.inspect import RECORDING, advice

    ok = fi.whole or fi.state == RECORDING
    state = "OK" if fi.whole else fi.state.upper()
    readable = f" ({fi.readable} readable)" if fi.readable is not None and fi.readable != fi.messages else ""
    print(f"{label}: {state}: {fi.chunks} chunks, {fi.messages} messages{readable}"
          + (", every CRC good" if fi.whole else ""))
    for line in fi.problems:
        print(f"  {line}")
    for line in fi.notes:
        print(f"  note: {line}")
    tip = advice(fi, str(_segment_of(fi.path) or fi.path))
    if tip:
        print(f"  {tip}")
    return ok


def _cmd_verify(a) -> int:
    from aerodisp.logbook import manifest as mf
    from aerodisp.logbook.inspect import file_info, segment_info
    from aerodisp.logbook.paths import log_files

    p = Path(a.path)
    bad = 0
    if p.is_file() or not p.exists():
        bad += not _verified(_file_info(p, 0.5, True), str(p))
        return 1 if bad else 0
    segs = [p] if (p / mf.MANIFEST).exists() else mf.segment_dirs(p)
    if not segs:
        for f in log_files(p):  # loose .mcap files without a manifest
            bad += not _verified(file_info(f, deep=True), str(f))
        return 1 if bad else 0
    for seg in segs:
        s = segment_info(seg, deep=True)
        if s.error:
            print(f"{seg}: {s.error}")
            bad += 1
        for line in s.notes:
            print(f"{seg}: note: {line}")
        bad += s.unfinished
        for fi in s.files:
            bad += not _verified(fi, str(fi.path))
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
    notes += _not_exported(Path(a.path))
    for note in notes:
        print(f"aerodisp logs: {note}", file=sys.stderr)
    print(f"aerodisp logs: exported {n} rows from {len(files)} file(s)", file=sys.stderr)
    return 0


def _not_exported(p: Path) -> list[str]:
    """Files the manifests list that are not there to export (missing, or nothing readable left)."""
    from aerodisp.logbook.inspect import CANNOT, segment_info
    from aerodisp.logbook.paths import segments

    if p.is_file():
        return []
    out = []
    for seg in segments(p):
        for fi in segment_info(seg, scan_unindexed=False).files:
            if fi.action == CANNOT:
                out.append(f"{fi.path}: {fi.state}, not exported: {fi.problems[0]}")
    return out


def _cmd_repair(a) -> int:
    from aerodisp.config import LogbookConfig
    from aerodisp.logbook.repair import repair_path

    cfg = LogbookConfig()
    out = repair_path(Path(a.path), cfg.chunk_size_bytes, cfg.zstd_level, deep=a.damaged)
    for line in out.lines or ["nothing to repair"]:
        print(line)
    return 1 if out.unresolved else 0


def _cmd_serve(a) -> int:
    import os

    from aerodisp.httpguard import read_token_file
    from aerodisp.logbook.offload import make_server

    d = Path(a.dir)
    if not d.is_dir():
        return _err(f"{d}: not a directory")
    try:
        os.listdir(d)  # a folder it cannot read would be served as empty: say so at start instead
    except OSError as e:
        return _err(f"{d}: cannot read: {e.strerror}")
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
    from aerodisp.httpguard import read_token_file
    from aerodisp.logbook.pull import pull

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

    deep_help = "also read every chunk's CRC and each file's CRC-32 (reads every byte; default: sizes, footers, indexes)"
    q = add("list", _cmd_list, "segments with status, duration, size, channels, messages, gaps and damage")
    q.add_argument("path", help="log directory")
    q.add_argument("--gap-s", type=POSITIVE_S, default=0.5, help="report stretches without data longer than this")
    q.add_argument("--deep", action="store_true", help=deep_help)
    q = add("info", _cmd_info, "one segment or file in detail: damage, lost spans, what repair will do")
    q.add_argument("path", help="segment folder, .mcap file or log directory")
    q.add_argument("--gap-s", type=POSITIVE_S, default=0.5, help="report stretches without data longer than this")
    q.add_argument("--deep", action="store_true", help=deep_help)
    q = add("verify", _cmd_verify, "check every chunk's CRC and each file's CRC-32 against the manifest; report "
                                   "lost spans; exit 1 when anything is damaged or missing")
    q.add_argument("path")
    q = add("export", _cmd_export, "measurement records to CSV (t_s,target,x_mm,y_mm,z_mm,valid,...)")
    q.add_argument("path")
    q.add_argument("-o", "--out", help="CSV file (default: stdout)")
    q = add("repair", _cmd_repair, "rebuild what `logs info` says needs it (the recorder repairs unfinished "
                                   "files at start); exit 1 when something cannot be repaired")
    q.add_argument("path", help="log directory, segment folder or .mcap file")
    q.add_argument("--damaged", "--deep", action="store_true",
                   help="check every CRC first (as `logs info --deep`) and rebuild what fails too")
    q = add("serve", _cmd_serve, "serve finished segments read-only over HTTP (Range supported; docs/offload.md)")
    q.add_argument("dir")
    q.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default: %(default)s, this machine only); any other needs --token-file")
    q.add_argument("--port", type=bounded_int(0, 65535), default=8080, help="TCP port (default: %(default)s; 0 picks a free one)")
    q.add_argument("--token-file", help="file holding the bearer token every request must send (mode 600); "
                                        "required beyond loopback")
    q.add_argument("--allow-host", action="append", default=[], metavar="NAME", type=host_name_arg,
                   help="a name clients use for this payload in the Host header (e.g. payload.local); repeatable. "
                        "Loopback names and the address a client connected to are always allowed")
    q.add_argument("--idle-timeout-s", type=finite_float(0.0, 3600.0, lo_open=True), default=30.0,
                   help="close a connection silent this long (default: %(default)s)")
    q.add_argument("--max-connections", type=bounded_int(1, 256), default=8,
                   help="connections served at once, one thread each; more get 503 (default: %(default)s)")
    q = add("pull", _cmd_pull, "copy finished segments from `logs serve`, resuming, sha256-checked (damaged files refused)")
    q.add_argument("url", help="the server, e.g. http://PAYLOAD:8080/")
    q.add_argument("dest", help="local folder; segments are copied into it by name")
    q.add_argument("--timeout", type=POSITIVE_S, default=30.0,
                   help="seconds to wait for the server on each read (default: %(default)s; the first listing "
                        "after a flight reads every new file on the payload)")
    q.add_argument("--token-file", help="file holding the server's bearer token (mode 600)")
