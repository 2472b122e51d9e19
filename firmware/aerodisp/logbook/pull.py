"""The ground's side of offload (`aerodisp logs pull URL DEST`): copy every finished segment that
`logs serve` lists into DEST, resuming a partial copy with Range, checking each file's sha256.

The listing is untrusted input. All of it is checked before anything is written: every segment and
file name must be one the recorder makes (paths.is_segment_name / is_log_file_name: no separator,
no dot-dot, nothing absolute), sizes non-negative ints of at most MAX_FILE_BYTES, sha256 64 hex
digits, no name twice, and the whole copy must fit in DEST's free space. A refused listing is one
line and nothing written. Then each file is copied on its own: one that is damaged on the payload,
fails its sha256 or is cut short is named and skipped while the others are copied, and the pull
fails at the end naming them all. No more than the listed size is ever written for a file.
"""

from __future__ import annotations

import http.client
import json
import os
import shutil
import stat
import urllib.error
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit

from aerodisp.config import ConfigError
from aerodisp.logbook import manifest as mf
from aerodisp.logbook import paths
from aerodisp.logbook.digests import sha256_file
from aerodisp.logbook.offload import INDEX, MAX_MANIFEST_BYTES

MAX_INDEX_BYTES = 64 * 1024 * 1024
MAX_FILE_BYTES = 1 << 36  # 64 GiB: the recorder rotates files below 4 GiB (LogbookConfig.rotate_max_bytes)
_BLOCK = 1024 * 1024
_HEX = frozenset("0123456789abcdef")


class PullError(RuntimeError):
    """One line for the user: which URL or file failed and why."""


class _FileFailed(Exception):
    """One file not copied; the others go on."""


@dataclass(frozen=True)
class RemoteFile:
    name: str
    size_bytes: int
    sha256: str | None  # None when the payload lists it as damaged
    damaged: str


@dataclass(frozen=True)
class RemoteSegment:
    name: str
    files: tuple[RemoteFile, ...]


def _clean(text: object, limit: int = 200) -> str:
    """Untrusted text for one line of our output: printable, bounded."""
    s = "".join(c if c.isprintable() else "?" for c in str(text))
    return s if len(s) <= limit else s[:limit] + "..."


# ---- the listing -------------------------------------------------------------------------------------

def parse_index(raw: bytes, where: str) -> list[RemoteSegment]:
    """The served listing, checked whole; PullError naming the first thing wrong."""
    try:
        index = json.loads(raw)
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError):
        raise PullError(f"{where}: not JSON (is this `aerodisp logs serve`?)") from None
    if not isinstance(index, list):
        raise PullError(f"{where}: not a segment listing (a JSON list of segments)")
    segments, seen = [], set()
    for i, seg in enumerate(index):
        if not isinstance(seg, dict) or not isinstance(seg.get("files"), list):
            raise PullError(f"{where}: segment #{i} is not an object with a list of files")
        name = seg.get("name")
        if not paths.is_segment_name(name):
            raise PullError(f"{where}: segment #{i}: name {_clean(repr(name), 80)} is not a segment name "
                            f"the recorder makes (NNNN_YYYYMMDDTHHMMSSZ); nothing copied")
        if name in seen:
            raise PullError(f"{where}: segment {name} listed twice; nothing copied")
        seen.add(name)
        segments.append(RemoteSegment(name, tuple(_parse_file(f, f"{where}: {name}") for f in seg["files"])))
        if len({f.name for f in segments[-1].files}) != len(segments[-1].files):
            raise PullError(f"{where}: {name}: a file listed twice; nothing copied")
    return segments


def _parse_file(f: object, where: str) -> RemoteFile:
    if not isinstance(f, dict):
        raise PullError(f"{where}: a file entry is not an object")
    name = f.get("name")
    if not paths.is_log_file_name(name):
        raise PullError(f"{where}: file name {_clean(repr(name), 80)} is not a log file name the recorder "
                        f"makes (part-NNN.mcap); nothing copied")
    size = f.get("size_bytes")
    if type(size) is not int or not 0 <= size <= MAX_FILE_BYTES:
        raise PullError(f"{where}/{name}: size_bytes {_clean(repr(size), 40)} is not a size from 0 to "
                        f"{MAX_FILE_BYTES}; nothing copied")
    sha, damaged = f.get("sha256"), f.get("damaged")
    if sha is not None and not (isinstance(sha, str) and len(sha) == 64 and set(sha) <= _HEX):
        raise PullError(f"{where}/{name}: sha256 {_clean(repr(sha), 80)} is not 64 hex digits; nothing copied")
    if damaged is not None and not isinstance(damaged, str):
        raise PullError(f"{where}/{name}: 'damaged' is not text; nothing copied")
    if sha is None and not damaged:
        damaged = "no sha256 served"
    return RemoteFile(name, size, None if damaged else sha, _clean(damaged) if damaged else "")


# ---- HTTP ---------------------------------------------------------------------------------------------

class _NoRedirect(urllib.request.HTTPRedirectHandler):
    """`logs serve` never redirects; following one would carry the bearer token to another host."""

    def redirect_request(self, req, fp, code, msg, headers, newurl):
        return None


class _Client:
    def __init__(self, base_url: str, token: str | None, timeout_s: float) -> None:
        self.base = _base_url(base_url)
        self.timeout_s = timeout_s
        self.headers = {"Authorization": f"Bearer {token}"} if token else {}
        # no proxies from the environment: the payload is on the local link, and a proxy would see the token
        self._opener = urllib.request.build_opener(urllib.request.ProxyHandler({}), _NoRedirect)

    def get(self, path: str, headers: dict[str, str] | None = None) -> http.client.HTTPResponse:
        url = self.base + path
        req = urllib.request.Request(url, headers={**self.headers, **(headers or {})})
        try:
            return self._opener.open(req, timeout=self.timeout_s)
        except urllib.error.HTTPError as e:
            e.close()
            hint = " (the server needs `pull --token-file`, or the token is wrong)" if e.code == 401 else ""
            raise PullError(f"{url}: HTTP {e.code} {_clean(e.reason, 80)}{hint}") from None
        except urllib.error.URLError as e:
            raise PullError(f"{url}: {_clean(e.reason)}") from None
        except (OSError, http.client.HTTPException, ValueError) as e:
            raise PullError(f"{url}: {_clean(e) or type(e).__name__}") from None

    def read(self, path: str, limit: int, what: str) -> bytes:
        url = self.base + path
        with self.get(path) as r:
            try:
                raw = r.read(limit + 1)
            except (OSError, http.client.HTTPException) as e:
                raise PullError(f"{url}: {_clean(e) or type(e).__name__}") from None
        if len(raw) > limit:
            raise PullError(f"{url}: {what} larger than {limit} bytes")
        return raw


def _base_url(url: str) -> str:
    try:
        u = urlsplit(url)
        u.port  # noqa: B018 (raises ValueError for a port that is not a number in range)
    except ValueError as e:
        raise PullError(f"{_clean(url, 80)}: not a URL ({_clean(e, 80)})") from None
    if u.scheme not in ("http", "https") or not u.hostname:
        raise PullError(f"{_clean(url, 80)}: not an http:// URL of `aerodisp logs serve` "
                        f"(e.g. http://PAYLOAD:8080/)")
    if u.query or u.fragment:
        raise PullError(f"{_clean(url, 80)}: a query or fragment has no place in the server's URL")
    return url.rstrip("/")


# ---- copying -------------------------------------------------------------------------------------------

def _regular_size(p: Path) -> int | None:
    """The size of a regular file (not followed if a link), None when there is none."""
    try:
        st = p.lstat()
    except FileNotFoundError:
        return None
    if not stat.S_ISREG(st.st_mode):
        raise _FileFailed(f"{p} exists and is not a regular file; left alone")
    return st.st_size


def pull_file(client: _Client, path: str, dest: Path, size: int, sha256: str) -> str:
    """Copy one file, resuming a previous .part; "have" | "resumed" | "copied", else _FileFailed."""
    if _regular_size(dest) == size and sha256_file(dest) == sha256:
        return "have"
    part = dest.with_name(dest.name + ".part")
    have = _regular_size(part) or 0
    if have > size:
        part.unlink()
        have = 0
    how = "resumed" if have else "copied"
    if have < size:
        have = _fetch(client, path, part, size, have)
        how = "resumed" if have else "copied"
    got = sha256_file(part)
    if got != sha256:
        part.unlink()
        raise _FileFailed(f"sha256 mismatch after copy ({got[:12]} != {sha256[:12]}), partial copy removed")
    os.replace(part, dest)
    return how


def _fetch(client: _Client, path: str, part: Path, size: int, have: int) -> int:
    """Append to `part` the bytes from `have` on (or all of them when the server ignores the range);
    returns where the copy started. Never writes beyond `size`."""
    try:
        r = client.get(path, {"Range": f"bytes={have}-"} if have else None)
    except PullError as e:
        raise _FileFailed(str(e).split(": ", 1)[-1]) from None
    with r:
        if have and r.status == 206:
            want = f"bytes {have}-{size - 1}/{size}"
            if (r.headers.get("Content-Range") or "").strip() != want:
                raise _FileFailed(f"server answered range {_clean(r.headers.get('Content-Range'), 60)!r}, "
                                  f"asked for {want}")
        elif r.status == 200:
            have = 0  # the server ignored the range: start over
        else:
            raise _FileFailed(f"unexpected HTTP {r.status}")
        expect = size - have
        length = r.headers.get("Content-Length")
        if length is not None and (not length.strip().isdigit() or int(length) != expect):
            raise _FileFailed(f"server announced {_clean(length, 30)} bytes, the listing says {expect}; not copied")
        flags = os.O_WRONLY | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC | (os.O_APPEND if have else os.O_TRUNC)
        with os.fdopen(os.open(part, flags, 0o644), "wb") as f:
            left = expect
            try:
                while left > 0 and (block := r.read(min(_BLOCK, left))):
                    f.write(block)
                    left -= len(block)
                extra = r.read(1) if left == 0 else b""
            except (OSError, http.client.HTTPException) as e:
                extra, err = b"", e
            else:
                err = None
            f.flush()
            os.fsync(f.fileno())
    if extra:
        part.unlink()
        raise _FileFailed(f"the server sent more than the {size} bytes listed; copy removed")
    if left:
        why = f" ({_clean(err, 80) or type(err).__name__})" if err else ""
        raise _FileFailed(f"cut short at {size - left} of {size} bytes{why}; partial copy kept, "
                          f"pull again to resume")
    return have


def _size_or_zero(p: Path) -> int:
    try:
        return p.stat().st_size
    except OSError:
        return 0


def _bytes_needed(dest: Path, segments: list[RemoteSegment]) -> int:
    """What the copy adds to DEST: whole files not there yet, less what partial copies already hold."""
    need = 0
    for seg in segments:
        for f in seg.files:
            local = dest / seg.name / f.name
            if f.sha256 is None or _size_or_zero(local) == f.size_bytes:
                continue
            part = _size_or_zero(local.with_name(f.name + ".part"))
            need += f.size_bytes - (part if part <= f.size_bytes else 0)
    return need


def _free_bytes(dest: Path) -> int:
    p = dest.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return shutil.disk_usage(p).free


def _local_segment(dest: Path, name: str) -> Path:
    local = dest / name
    if local.is_symlink() or (local.exists() and not local.is_dir()):
        raise _FileFailed(f"{local} exists and is not a folder; left alone")
    local.mkdir(exist_ok=True)
    return local


def pull(base_url: str, dest: Path, timeout_s: float = 30.0, log: Callable[[str], None] = print,
         token: str | None = None) -> int:
    """Copy every finished segment the payload serves; returns the number of files copied.
    PullError (one line) when the listing is refused (nothing written) or, at the end, naming every
    file not copied."""
    client = _Client(base_url, token, timeout_s)
    segments = parse_index(client.read(INDEX, MAX_INDEX_BYTES, "segment listing"), client.base + INDEX)
    need, free = _bytes_needed(dest, segments), _free_bytes(dest)
    if need > free:
        raise PullError(f"{dest}: the listing needs {need} bytes, {free} are free; nothing copied")
    dest.mkdir(parents=True, exist_ok=True)
    copied = 0
    failed: list[str] = []
    for seg in segments:
        try:
            local = _local_segment(dest, seg.name)
        except _FileFailed as e:
            failed.append(f"{seg.name} ({e})")
            log(f"{seg.name}: NOT copied: {e}")
            continue
        complete = True
        for f in seg.files:
            what = f"{seg.name}/{f.name}"
            try:
                if f.sha256 is None:
                    raise _FileFailed(f"damaged on the payload: {f.damaged}")
                how = pull_file(client, f"/{what}", local / f.name, f.size_bytes, f.sha256)
            except _FileFailed as e:
                complete = False
                failed.append(f"{what} ({e})")
                log(f"{what}: NOT copied: {e}")
                continue
            copied += how != "have"
            log(f"{what}: {how} ({f.size_bytes} bytes, sha256 ok)")
        if complete:
            try:
                _copy_manifest(client, seg.name, local)
            except PullError as e:
                failed.append(f"{seg.name}/{mf.MANIFEST} ({e})")
                log(f"{seg.name}/{mf.MANIFEST}: NOT copied: {e}")
    if failed:
        raise PullError(f"{client.base}: {len(failed)} file(s) not copied: {'; '.join(failed)}; "
                        f"{copied} other file(s) copied")
    return copied


def _copy_manifest(client: _Client, seg: str, local: Path) -> None:
    """Last of a segment: its manifest's presence in DEST says every file of it is here and whole."""
    path = f"/{seg}/{mf.MANIFEST}"
    raw = client.read(path, MAX_MANIFEST_BYTES, "manifest")
    try:
        text = raw.decode("utf-8")
        mf.parse(text, client.base + path)
    except (UnicodeDecodeError, ConfigError) as e:
        raise PullError(f"{client.base}{path}: not a segment manifest ({_clean(e, 120)})") from None
    mf.write_atomic(local / mf.MANIFEST, text)
