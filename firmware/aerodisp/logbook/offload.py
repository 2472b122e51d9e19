"""Offload over HTTP: the payload serves its finished segments read-only (`aerodisp logs serve`),
the ground copies them (`aerodisp logs pull`) with resume (Range) and a sha256 check. A segment
still being written is neither listed nor served.

The recorder writes only a CRC-32 of each file into the manifest (no sha256 in flight: it was 5 %
of the writer's CPU). The server adds the sha256 the first time a finished segment is listed or
its manifest asked for, in the same read checking the file against its CRC-32 (a file damaged on
the card since it was closed is listed with "damaged" and no sha256, and pull refuses it), and
caches it in the manifest (atomic replace), so the second listing reads nothing.

    GET /segments.json            finished segments and their files (name, size_bytes, sha256, crc32)
    GET /<segment>/manifest.json  a finished segment's manifest
    GET /<segment>/<file>.mcap    a closed file; "Range: bytes=N-" / "bytes=N-M" gives 206
"""

from __future__ import annotations

import json
import os
import shutil
import threading
import urllib.error
import urllib.request
from collections.abc import Callable
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

from aerodisp.logbook import manifest as mf
from aerodisp.logbook.digests import file_digests, sha256_file

INDEX = "/segments.json"
_BLOCK = 1024 * 1024


def _servable(m: mf.Manifest) -> dict[str, mf.FileEntry]:
    """Closed files: their size and a check value are known."""
    return {f.name: f for f in m.files if (f.sha256 or f.crc32) and f.size_bytes is not None}


_SHA_LOCK = threading.Lock()  # one hashing pass and one manifest update at a time, whatever the requests
_SHA_MEMO: dict[tuple[str, int, int], str] = {}  # when the manifest cannot be rewritten (read-only medium)


def _digest_problem(path: Path, entry: mf.FileEntry) -> tuple[str | None, str]:
    """(sha256, "") of a file that still matches its manifest entry, else (None, what is wrong)."""
    try:
        st = path.stat()
        key = (str(path), st.st_size, st.st_mtime_ns)
        if key in _SHA_MEMO:
            return _SHA_MEMO[key], ""
        if st.st_size != entry.size_bytes:
            return None, f"size {st.st_size} differs from the manifest's {entry.size_bytes}"
        crc, sha = file_digests(path)
    except OSError as e:
        return None, f"unreadable: {e.strerror}"
    if entry.crc32 and crc != entry.crc32:
        return None, f"crc32 {crc} differs from the manifest's {entry.crc32} (damaged on the card since it was closed)"
    _SHA_MEMO[key] = sha
    return sha, ""


def ensure_sha256(seg_dir: Path) -> tuple[mf.Manifest, dict[str, str]]:
    """A finished segment's manifest with the sha256 of every closed file, computed for those that lack
    it (checked against their CRC-32 in the same read) and cached in the manifest; returns it and
    {file: why} for files that no longer match their manifest entry."""
    with _SHA_LOCK:
        m = mf.load(seg_dir)  # re-read under the lock: another request may have cached it meanwhile
        damaged: dict[str, str] = {}
        changed = False
        if not m.finished:
            return m, damaged
        for name, entry in _servable(m).items():
            if entry.sha256:
                continue
            sha, why = _digest_problem(seg_dir / name, entry)
            if sha is None:
                damaged[name] = why
                continue
            entry.sha256 = sha
            changed = True
        if changed:
            try:
                mf.save(seg_dir, m)
            except OSError:
                pass  # served all the same; _SHA_MEMO spares the next listing the read
        return m, damaged


def _index(log_dir: Path) -> list[dict]:
    out = []
    for seg in mf.segment_dirs(log_dir):
        try:
            m, damaged = ensure_sha256(seg)
        except Exception:
            continue
        if not m.finished:
            continue
        files = []
        for f in _servable(m).values():
            d = {"name": f.name, "size_bytes": f.size_bytes, "sha256": f.sha256, "crc32": f.crc32}
            if f.name in damaged:
                d["sha256"], d["damaged"] = None, damaged[f.name]
            files.append(d)
        out.append({"name": m.name, "status": m.status, "files": files})
    return out


class _Handler(BaseHTTPRequestHandler):
    log_dir: Path
    server_version = "aerodisp-logs/1"

    def log_message(self, format: str, *args) -> None:  # quiet: the payload's journal is not for this
        pass

    def _send(self, code: int, body: bytes = b"", ctype: str = "text/plain; charset=utf-8",
              extra: dict[str, str] | None = None, head_only: bool = False) -> None:
        self.send_response(code)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        for k, v in (extra or {}).items():
            self.send_header(k, v)
        self.end_headers()
        if not head_only:
            self.wfile.write(body)

    def do_HEAD(self) -> None:
        self._serve(head_only=True)

    def do_GET(self) -> None:
        self._serve(head_only=False)

    def _serve(self, head_only: bool) -> None:
        path = self.path.split("?", 1)[0]
        if path in ("/", INDEX):
            self._send(200, json.dumps(_index(self.log_dir)).encode(), "application/json", head_only=head_only)
            return
        parts = path.strip("/").split("/")
        if len(parts) != 2 or any(p in ("", ".", "..") or "\\" in p for p in parts):
            self._send(404, b"not found\n", head_only=head_only)
            return
        seg_name, fname = parts
        seg = self.log_dir / seg_name
        try:
            m = mf.load(seg)
        except Exception:
            self._send(404, b"no such segment\n", head_only=head_only)
            return
        if not m.finished:
            self._send(409, b"segment still being written\n", head_only=head_only)
            return
        if fname == mf.MANIFEST:
            m, _ = ensure_sha256(seg)
            self._send(200, m.to_json().encode(), "application/json", head_only=head_only)
            return
        entry = _servable(m).get(fname)
        if entry is None:
            self._send(404, b"no such file in this segment\n", head_only=head_only)
            return
        self._file(seg / fname, entry.size_bytes, head_only)

    def _file(self, path: Path, size: int, head_only: bool) -> None:
        start, end = 0, size - 1
        code = HTTPStatus.OK
        rng = self.headers.get("Range")
        if rng:
            try:
                unit, spec = rng.split("=", 1)
                a, b = spec.split("-", 1)
                if unit.strip() != "bytes" or "," in spec:
                    raise ValueError
                start = int(a) if a else size - int(b)
                end = int(b) if (a and b) else size - 1
            except ValueError:
                self._send(416, b"bad range\n", extra={"Content-Range": f"bytes */{size}"}, head_only=head_only)
                return
            if start < 0 or start > end or start >= size:
                self._send(416, b"range not satisfiable\n", extra={"Content-Range": f"bytes */{size}"},
                           head_only=head_only)
                return
            end = min(end, size - 1)
            code = HTTPStatus.PARTIAL_CONTENT
        self.send_response(code)
        self.send_header("Content-Type", "application/octet-stream")
        self.send_header("Accept-Ranges", "bytes")
        self.send_header("Content-Length", str(end - start + 1))
        if code == HTTPStatus.PARTIAL_CONTENT:
            self.send_header("Content-Range", f"bytes {start}-{end}/{size}")
        self.end_headers()
        if head_only:
            return
        with open(path, "rb") as f:
            f.seek(start)
            left = end - start + 1
            while left > 0:
                block = f.read(min(_BLOCK, left))
                if not block:
                    break
                self.wfile.write(block)
                left -= len(block)


def make_server(log_dir: Path, host: str = "0.0.0.0", port: int = 8080) -> ThreadingHTTPServer:
    handler = type("Handler", (_Handler,), {"log_dir": Path(log_dir)})
    srv = ThreadingHTTPServer((host, port), handler)
    srv.daemon_threads = True
    return srv


class PullError(RuntimeError):
    """One line for the user: which URL or file failed and why."""


def _get(url: str, timeout_s: float, headers: dict[str, str] | None = None):
    req = urllib.request.Request(url, headers=headers or {})
    try:
        return urllib.request.urlopen(req, timeout=timeout_s)
    except urllib.error.HTTPError as e:
        raise PullError(f"{url}: HTTP {e.code} {e.reason}") from None
    except (urllib.error.URLError, OSError) as e:
        raise PullError(f"{url}: {getattr(e, 'reason', e)}") from None


def pull_file(url: str, dest: Path, size: int, sha256: str, timeout_s: float = 30.0) -> str:
    """Copy one file, resuming a previous .part; returns "have" | "resumed" | "copied"."""
    if dest.exists() and dest.stat().st_size == size and sha256_file(dest) == sha256:
        return "have"
    part = dest.with_name(dest.name + ".part")
    have = part.stat().st_size if part.exists() else 0
    if have > size:
        part.unlink()
        have = 0
    how = "copied"
    if have < size:
        headers = {"Range": f"bytes={have}-"} if have else {}
        with _get(url, timeout_s, headers) as r:
            if have and r.status != HTTPStatus.PARTIAL_CONTENT:
                have = 0  # the server ignored the range: start over
            mode = "ab" if have else "wb"
            how = "resumed" if have else "copied"
            with open(part, mode) as f:
                shutil.copyfileobj(r, f, _BLOCK)
                f.flush()
                os.fsync(f.fileno())
    got = sha256_file(part)
    if got != sha256 or part.stat().st_size != size:
        part.unlink()
        raise PullError(f"{url}: sha256 mismatch after copy ({got[:12]} != {sha256[:12]}), partial copy removed")
    os.replace(part, dest)
    return how


def pull(base_url: str, dest: Path, timeout_s: float = 30.0, log: Callable[[str], None] = print) -> int:
    """Copy every finished segment the payload serves; returns the number of files copied."""
    base = base_url.rstrip("/")
    with _get(base + INDEX, timeout_s) as r:
        try:
            index = json.loads(r.read())
        except json.JSONDecodeError:
            raise PullError(f"{base}{INDEX}: not a segment index") from None
    dest.mkdir(parents=True, exist_ok=True)
    copied = 0
    refused: list[str] = []
    for seg in index:
        name = seg["name"]
        if "/" in name or name in (".", ".."):
            raise PullError(f"{base}{INDEX}: bad segment name {name!r}")
        local = dest / name
        local.mkdir(exist_ok=True)
        complete = True
        for f in seg["files"]:
            if not f.get("sha256"):
                complete = False
                refused.append(f"{name}/{f['name']}")
                log(f"{name}/{f['name']}: NOT copied: {f.get('damaged') or 'no sha256 served'}")
                continue
            how = pull_file(f"{base}/{name}/{f['name']}", local / f["name"], f["size_bytes"], f["sha256"], timeout_s)
            copied += how != "have"
            log(f"{name}/{f['name']}: {how} ({f['size_bytes']} bytes, sha256 ok)")
        if complete:
            with _get(f"{base}/{name}/{mf.MANIFEST}", timeout_s) as r:
                mf.write_atomic(local / mf.MANIFEST, r.read().decode())  # last: its presence means complete
    if refused:
        raise PullError(f"{base}: {len(refused)} file(s) damaged on the payload, not copied ({', '.join(refused)}); "
                        f"{copied} other file(s) copied")
    return copied
