"""Offload over HTTP: the payload serves its finished segments read-only (`aerodisp logs serve`),
the ground copies them (`aerodisp logs pull`) with resume (Range) and a sha256 check against the
manifest. A segment still being written is neither listed nor served.

    GET /segments.json            finished segments and their files (name, size_bytes, sha256)
    GET /<segment>/manifest.json  a finished segment's manifest
    GET /<segment>/<file>.mcap    a closed file; "Range: bytes=N-" / "bytes=N-M" gives 206
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import urllib.error
import urllib.request
from collections.abc import Callable
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

from aerodisp.logbook import manifest as mf

INDEX = "/segments.json"
_BLOCK = 1024 * 1024


def finished_segments(log_dir: Path) -> list[mf.Manifest]:
    out = []
    for seg in mf.segment_dirs(log_dir):
        try:
            m = mf.load(seg)
        except Exception:
            continue
        if m.finished:
            out.append(m)
    return out


def _servable(m: mf.Manifest) -> dict[str, mf.FileEntry]:
    return {f.name: f for f in m.files if f.sha256 and f.size_bytes is not None}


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
            index = [{"name": m.name, "status": m.status,
                      "files": [{"name": f.name, "size_bytes": f.size_bytes, "sha256": f.sha256}
                                for f in _servable(m).values()]} for m in finished_segments(self.log_dir)]
            self._send(200, json.dumps(index).encode(), "application/json", head_only=head_only)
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


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(_BLOCK):
            h.update(block)
    return h.hexdigest()


def pull_file(url: str, dest: Path, size: int, sha256: str, timeout_s: float = 30.0) -> str:
    """Copy one file, resuming a previous .part; returns "have" | "resumed" | "copied"."""
    if dest.exists() and dest.stat().st_size == size and _sha256(dest) == sha256:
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
    got = _sha256(part)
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
    for seg in index:
        name = seg["name"]
        if "/" in name or name in (".", ".."):
            raise PullError(f"{base}{INDEX}: bad segment name {name!r}")
        local = dest / name
        local.mkdir(exist_ok=True)
        for f in seg["files"]:
            how = pull_file(f"{base}/{name}/{f['name']}", local / f["name"], f["size_bytes"], f["sha256"], timeout_s)
            copied += how != "have"
            log(f"{name}/{f['name']}: {how} ({f['size_bytes']} bytes, sha256 ok)")
        with _get(f"{base}/{name}/{mf.MANIFEST}", timeout_s) as r:
            mf.write_atomic(local / mf.MANIFEST, r.read().decode())  # last: its presence means complete
    return copied
