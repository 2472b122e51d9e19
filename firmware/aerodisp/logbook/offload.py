"""The payload's side of offload (`aerodisp logs serve`): finished segments served read-only over
HTTP; the ground copies them with `aerodisp logs pull` (logbook/pull.py). Protocol, limits and
auth: docs/offload.md.

    GET /segments.json            finished segments and their files (name, size_bytes, sha256, crc32,
                                  and "damaged": why, with sha256 null, for a file that is not whole)
    GET /<segment>/manifest.json  a finished segment's manifest
    GET /<segment>/part-NNN.mcap  a closed, whole file; "Range: bytes=N-" / "bytes=N-M" / "bytes=-N" gives 206

What is served: only names the recorder makes (paths.is_segment_name / is_log_file_name), only a
segment folder, manifest and file that are themselves what they claim (a real folder, a regular
file with one link: never a symbolic link, FIFO or device, checked on the descriptor that is then
read, so a name swapped in between is not followed), and only files that still match their manifest
entry. A segment still being written is neither listed nor served.

The recorder writes only a CRC-32 of each file (no sha256 in flight: 5 % of the writer's CPU). The
first listing reads each closed file once, checks it against the CRC-32 and caches its sha256 in
the manifest with the file's mtime (atomic replace). A later listing trusts the cache only while
the file's size and mtime are those it was computed at; otherwise it reads the file again, and a
file that no longer matches its CRC-32 or cached sha256 is listed as damaged (and not served).
"""

from __future__ import annotations

import errno
import json
import os
import re
import stat
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from http.server import BaseHTTPRequestHandler
from pathlib import Path

from aerodisp.config import ConfigError
from aerodisp.httpguard import BoundedHTTPServer, HostCheck, request_refusal, require_token_beyond_loopback
from aerodisp.logbook import manifest as mf
from aerodisp.logbook import paths
from aerodisp.logbook.digests import stream_digests

INDEX = "/segments.json"
DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8080
DEFAULT_IDLE_TIMEOUT_S = 30.0
DEFAULT_MAX_CONNECTIONS = 8
MAX_MANIFEST_BYTES = 16 * 1024 * 1024  # a manifest of thousands of files is < 1 MiB

_DIR_FLAGS = os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC
_FILE_FLAGS = os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC  # NONBLOCK: a FIFO swapped in cannot hang us


class NotServable(Exception):
    """Why a name in the log directory is not served (one line)."""


# ---- opening what the log directory holds, never following a link -------------------------------

def _kind(mode: int) -> str:
    if stat.S_ISLNK(mode):
        return "a symbolic link (never followed)"
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    return "not a regular file"


def _lstat(name: str, dir_fd: int) -> os.stat_result:
    try:
        return os.stat(name, dir_fd=dir_fd, follow_symlinks=False)
    except FileNotFoundError:
        raise NotServable("missing") from None
    except OSError as e:
        raise NotServable(f"unreadable: {e.strerror}") from None


def _open_checked(name: str, dir_fd: int, flags: int, want_dir: bool) -> int:
    """A descriptor of `name` in `dir_fd` that is a real folder (want_dir) or a regular file with
    one link, the same inode its lstat saw: what is read is what was checked."""
    st = _lstat(name, dir_fd)
    ok = stat.S_ISDIR(st.st_mode) if want_dir else stat.S_ISREG(st.st_mode)
    if not ok:
        raise NotServable("not a folder" if want_dir and not stat.S_ISLNK(st.st_mode) else _kind(st.st_mode))
    if not want_dir and st.st_nlink != 1:
        raise NotServable(f"{st.st_nlink} hard links to it (the recorder makes one)")
    try:
        fd = os.open(name, flags, dir_fd=dir_fd)
    except OSError as e:
        raise NotServable("swapped for a symbolic link" if e.errno in (errno.ELOOP, errno.ENOTDIR)
                          else f"unreadable: {e.strerror}") from None
    now = os.fstat(fd)
    if (now.st_dev, now.st_ino) != (st.st_dev, st.st_ino):
        os.close(fd)
        raise NotServable("replaced while being opened")
    return fd


def _open_file(name: str, dir_fd: int):
    return os.fdopen(_open_checked(name, dir_fd, _FILE_FLAGS, want_dir=False), "rb")


@contextmanager
def _segment_fd(log_dir: Path, name: str) -> Iterator[int]:
    if not paths.is_segment_name(name):
        raise NotServable("not a segment name the recorder makes")
    try:
        root = os.open(log_dir, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)  # the configured directory: may be a link
    except OSError as e:
        raise NotServable(f"log directory unreadable: {e.strerror}") from None
    try:
        fd = _open_checked(name, root, _DIR_FLAGS, want_dir=True)
    finally:
        os.close(root)
    try:
        yield fd
    finally:
        os.close(fd)


def _read_manifest(seg_fd: int, where: Path) -> mf.Manifest:
    with _open_file(mf.MANIFEST, seg_fd) as f:
        raw = f.read(MAX_MANIFEST_BYTES + 1)
    if len(raw) > MAX_MANIFEST_BYTES:
        raise NotServable(f"manifest larger than {MAX_MANIFEST_BYTES} bytes")
    try:
        return mf.parse(raw.decode("utf-8"), where)
    except (UnicodeDecodeError, ConfigError) as e:
        raise NotServable(f"manifest unreadable: {e}") from None


def _save_manifest(seg_fd: int, m: mf.Manifest) -> None:
    """mf.save, relative to the segment's descriptor and creating its temporary file afresh (a link
    planted under the temporary name is removed, not written through)."""
    tmp = mf.MANIFEST + ".tmp"
    try:
        os.unlink(tmp, dir_fd=seg_fd)
    except FileNotFoundError:
        pass
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644, dir_fd=seg_fd)
    with os.fdopen(fd, "w") as f:
        f.write(m.to_json())
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, mf.MANIFEST, src_dir_fd=seg_fd, dst_dir_fd=seg_fd)
    os.fsync(seg_fd)


def _servable(m: mf.Manifest) -> dict[str, mf.FileEntry]:
    """Closed files with a name the recorder makes: their size and a check value are known."""
    return {f.name: f for f in m.files
            if paths.is_log_file_name(f.name) and (f.sha256 or f.crc32) and isinstance(f.size_bytes, int)}


# ---- the log directory, checked --------------------------------------------------------------------

class LogStore:
    """The finished segments of one log directory, each file checked against its manifest entry."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = Path(log_dir)
        self._locks: dict[str, threading.Lock] = {}
        self._locks_lock = threading.Lock()
        # (dev, ino, size, mtime_ns) -> (crc32, sha256) read while the manifest could not be rewritten
        self._memo: dict[tuple[int, int, int, int], tuple[str, str]] = {}

    def segment_names(self) -> list[str]:
        """Segment folders (real folders with a recorder-made name), oldest first."""
        try:
            with os.scandir(self.log_dir) as it:
                names = [e.name for e in it if paths.is_segment_name(e.name) and e.is_dir(follow_symlinks=False)]
        except OSError:
            return []
        return sorted(names, key=lambda n: int(n.split("_", 1)[0]))

    @contextmanager
    def segment(self, name: str) -> Iterator[int]:
        with _segment_fd(self.log_dir, name) as fd:
            yield fd

    def check(self, seg_fd: int, name: str) -> tuple[mf.Manifest, dict[str, str]]:
        """The segment's manifest, with the sha256 of every whole closed file (computed and cached
        where missing or no longer trusted), and {file: why} for the files that are not whole."""
        with self._lock(name):
            m = _read_manifest(seg_fd, self.log_dir / name / mf.MANIFEST)
            damaged: dict[str, str] = {}
            if not m.finished:
                return m, damaged
            changed = False
            for entry in _servable(m).values():
                try:
                    changed |= self._check_file(seg_fd, entry)
                except NotServable as e:
                    damaged[entry.name] = str(e)
                except OSError as e:  # EIO from a failing card, say
                    damaged[entry.name] = f"unreadable: {e.strerror}"
            if changed:
                try:
                    _save_manifest(seg_fd, m)
                except OSError:
                    pass  # a read-only medium: served all the same, and the memo spares the next listing the read
            return m, damaged

    def _lock(self, name: str) -> threading.Lock:
        with self._locks_lock:
            return self._locks.setdefault(name, threading.Lock())

    def _check_file(self, seg_fd: int, entry: mf.FileEntry) -> bool:
        """Raise NotServable unless the file matches its entry; cache its sha256 and the mtime it
        was computed at in `entry`; True when the entry changed."""
        with _open_file(entry.name, seg_fd) as f:
            st = os.fstat(f.fileno())
            if st.st_size != entry.size_bytes:
                raise NotServable(f"size {st.st_size} bytes differs from the manifest's {entry.size_bytes}")
            if entry.sha256 and entry.digest_mtime_ns == st.st_mtime_ns:
                return False
            key = (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)
            digests = self._memo.get(key)
            if digests is None:
                digests = stream_digests(f)
                after = os.fstat(f.fileno())
                if (after.st_size, after.st_mtime_ns) != (st.st_size, st.st_mtime_ns):
                    raise NotServable("changed while being read")
        crc, sha = digests
        if entry.crc32 and crc != entry.crc32:
            raise NotServable(f"crc32 {crc} differs from the manifest's {entry.crc32} "
                              f"(damaged on the card since it was closed)")
        if entry.sha256 and sha != entry.sha256:
            raise NotServable("sha256 differs from the one computed when it was first listed (changed since)")
        self._memo[key] = digests
        entry.sha256, entry.digest_mtime_ns = sha, st.st_mtime_ns
        return True

    def listing(self) -> list[dict]:
        out = []
        for name in self.segment_names():
            try:
                with self.segment(name) as fd:
                    m, damaged = self.check(fd, name)
            except (NotServable, OSError):
                continue  # not a segment we can vouch for (a link, no manifest, unreadable): not listed
            if not m.finished:
                continue
            files = []
            for f in _servable(m).values():
                d = {"name": f.name, "size_bytes": f.size_bytes, "sha256": f.sha256, "crc32": f.crc32}
                if f.name in damaged:
                    d["sha256"], d["damaged"] = None, damaged[f.name]
                files.append(d)
            out.append({"name": name, "status": m.status, "files": files})
        return out


# ---- Range (RFC 9110 section 14) ------------------------------------------------------------------

class RangeNotSatisfiable(Exception):
    pass


_RANGE = re.compile(r"bytes=([0-9]*)-([0-9]*)", re.ASCII | re.IGNORECASE)


def _digits_key(digits: str) -> tuple[int, str]:
    """Orders digit strings as the numbers they spell, without int() (5000 digits would raise)."""
    d = digits.lstrip("0") or "0"
    return len(d), d


def _at_most(digits: str, cap: int) -> int:
    return cap if _digits_key(digits) > _digits_key(str(cap)) else int(digits)


def byte_range(value: str | None, size: int) -> tuple[int, int] | None:
    """The (first, last) byte a GET's Range header asks for; None when the header is to be ignored and
    the whole file sent (absent, not one valid bytes range: RFC 9110 lets a server ignore a set of
    several); RangeNotSatisfiable when no byte of it lies in the file (416)."""
    if value is None:
        return None
    m = _RANGE.fullmatch(value.strip())
    if m is None:
        return None
    first, last = m.groups()
    if not first:
        if not last:
            return None  # "bytes=-": not a range
        n = _at_most(last, size)
        if n == 0 or size == 0:
            raise RangeNotSatisfiable
        return size - n, size - 1
    if last and _digits_key(last) < _digits_key(first):
        return None  # an invalid int-range: ignored
    start = _at_most(first, size)
    if start >= size:
        raise RangeNotSatisfiable
    end = _at_most(last, size - 1) if last else size - 1
    return start, end


# ---- HTTP ---------------------------------------------------------------------------------------------

class _Handler(BaseHTTPRequestHandler):
    store: LogStore
    host_check: HostCheck
    token: str | None
    timeout: float  # seconds a connection may stay silent (StreamRequestHandler applies it to the socket)
    server_version = "aerodisp-logs/1"

    def version_string(self) -> str:  # the base class adds the Python version: nobody's business
        return self.server_version

    def log_message(self, format: str, *args) -> None:  # noqa: A002 (the base class's name): quiet
        pass

    def _send(self, code: int, body: bytes | str = b"", ctype: str = "text/plain; charset=utf-8",
              extra: dict[str, str] | None = None, head_only: bool = False) -> None:
        if isinstance(body, str):
            body = (body + "\n").encode()
        self.send_response(code)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Connection", "close")
        for k, v in (extra or {}).items():
            self.send_header(k, v)
        self.end_headers()
        if not head_only:
            self.wfile.write(body)

    def _refused(self, head_only: bool) -> bool:
        local = self.connection.getsockname()[0]
        why = request_refusal(self.host_check, self.headers.get_all("Host") or [], local, self.token,
                              self.headers.get("Authorization"))
        if why is None:
            return False
        extra = {"WWW-Authenticate": 'Bearer realm="aerodisp-logs"'} if why[0] == 401 else None
        self._send(why[0], why[1], extra=extra, head_only=head_only)
        return True

    def do_GET(self) -> None:
        if not self._refused(head_only=False):
            self._route(head_only=False)

    def do_HEAD(self) -> None:
        if not self._refused(head_only=True):
            self._route(head_only=True)

    def _read_only(self) -> None:
        if not self._refused(head_only=False):
            self._send(405, "read-only: GET and HEAD only", extra={"Allow": "GET, HEAD"})

    do_POST = do_PUT = do_DELETE = do_PATCH = do_OPTIONS = do_TRACE = do_CONNECT = _read_only

    def _route(self, head_only: bool) -> None:
        path = self.path.split("?", 1)[0]
        if path in ("/", INDEX):
            body = json.dumps(self.store.listing()).encode()
            self._send(200, body, "application/json", head_only=head_only)
            return
        parts = path.split("/")
        if len(parts) != 3 or parts[0] or not paths.is_segment_name(parts[1]):
            self._send(404, "not found", head_only=head_only)
            return
        seg_name, fname = parts[1], parts[2]
        if fname != mf.MANIFEST and not paths.is_log_file_name(fname):
            self._send(404, "not found", head_only=head_only)
            return
        try:
            with self.store.segment(seg_name) as seg_fd:
                self._segment_item(seg_fd, seg_name, fname, head_only)
        except NotServable as e:
            self._send(404, f"{seg_name}: not served: {e}", head_only=head_only)

    def _segment_item(self, seg_fd: int, seg_name: str, fname: str, head_only: bool) -> None:
        m, damaged = self.store.check(seg_fd, seg_name)
        if not m.finished:
            self._send(409, "segment still being written", head_only=head_only)
            return
        if fname == mf.MANIFEST:
            self._send(200, m.to_json().encode(), "application/json", head_only=head_only)
            return
        entry = _servable(m).get(fname)
        if entry is None:
            self._send(404, "no such closed file in this segment", head_only=head_only)
            return
        if fname in damaged:
            self._send(409, f"{seg_name}/{fname}: damaged: {damaged[fname]}", head_only=head_only)
            return
        try:
            f = _open_file(fname, seg_fd)
        except NotServable as e:
            self._send(409, f"{seg_name}/{fname}: {e}", head_only=head_only)
            return
        with f:
            st = os.fstat(f.fileno())
            if (st.st_size, st.st_mtime_ns) != (entry.size_bytes, entry.digest_mtime_ns):
                self._send(409, f"{seg_name}/{fname}: changed since it was checked; list again", head_only=head_only)
                return
            self._file(f, entry, head_only)

    def _file(self, f, entry: mf.FileEntry, head_only: bool) -> None:
        size = entry.size_bytes
        rng = None
        if not head_only and self._range_applies(entry):  # Range is defined for GET only
            try:
                rng = byte_range(self.headers.get("Range"), size)
            except RangeNotSatisfiable:
                self._send(416, "range not satisfiable", extra={"Content-Range": f"bytes */{size}"})
                return
        start, end = rng if rng else (0, size - 1)
        self.send_response(206 if rng else 200)
        self.send_header("Content-Type", "application/octet-stream")
        self.send_header("Accept-Ranges", "bytes")
        self.send_header("ETag", f'"{entry.sha256}"')
        self.send_header("Content-Length", str(end - start + 1))
        self.send_header("Connection", "close")
        if rng:
            self.send_header("Content-Range", f"bytes {start}-{end}/{size}")
        self.end_headers()
        if head_only or end < start:
            return
        sent = self.connection.sendfile(f, offset=start, count=end - start + 1)
        if sent != end - start + 1:
            self.close_connection = True  # the file shrank under us: the client sees a short body

    def _range_applies(self, entry: mf.FileEntry) -> bool:
        """Range unless there is an If-Range that is not this file's ETag (RFC 9110 section 13.1.5)."""
        if_range = self.headers.get("If-Range")
        return if_range is None or if_range.strip() == f'"{entry.sha256}"'


def make_server(log_dir: Path, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, *, token: str | None = None,
                idle_timeout_s: float = DEFAULT_IDLE_TIMEOUT_S, max_connections: int = DEFAULT_MAX_CONNECTIONS,
                host_names: tuple[str, ...] = ()) -> BoundedHTTPServer:
    """The offload server, bound (serve_forever() to run it). ConfigError beyond loopback without a
    token; OSError when the address cannot be bound."""
    require_token_beyond_loopback(host, token, "logs serve")
    handler = type("Handler", (_Handler,), {"store": LogStore(Path(log_dir)), "token": token,
                                            "timeout": idle_timeout_s})
    srv = BoundedHTTPServer((host, port), handler, max_connections, label="aerodisp logs serve")
    handler.host_check = HostCheck(host, srv.server_address[1], host_names)
    return srv
