"""Offload over real HTTP on 127.0.0.1 (ephemeral port): `logs serve` lists and serves only
finished segments, honours Range, refuses writes, computes each closed file's sha256 on first
listing (checked against the CRC-32 the recorder wrote) and caches it in the manifest; `logs pull`
copies with a sha256 check, resumes a partial copy with a Range request, never fetches a segment
still being written, and refuses a file damaged on the card since it was closed."""

from __future__ import annotations

import hashlib
import json
import threading
import urllib.error
import urllib.request
from dataclasses import replace

import pytest

from aerodisp.cli import main
from aerodisp.config import LogbookConfig
from aerodisp.logbook import offload, pull
from aerodisp.logbook.recorder import Recorder
from aerodisp.logbook.synth import Workload, feed_fast, session


@pytest.fixture
def payload(tmp_path):
    """Two finished segments and one still recording, served on an ephemeral port."""
    d = tmp_path / "payload"
    cfg = replace(LogbookConfig(), reserve_mb=0.0, record_on_start=False, full_frame_hz=0.0)
    rec = Recorder(cfg, d, session())
    wl = Workload(n_targets=2)
    for _ in range(2):
        rec.start_segment("t")
        feed_fast(rec, wl, 60)
        rec.stop_segment("t")
    rec.start_segment("live")
    feed_fast(rec, wl, 30)
    srv = offload.make_server(d, "127.0.0.1", 0)
    ranges: list[str] = []
    orig = srv.RequestHandlerClass._file

    def spy(self, *args):
        ranges.append(self.headers.get("Range") or "")
        orig(self, *args)

    srv.RequestHandlerClass._file = spy
    t = threading.Thread(target=srv.serve_forever, daemon=True)
    t.start()
    yield d, f"http://127.0.0.1:{srv.server_address[1]}", rec, ranges
    srv.shutdown()
    srv.server_close()
    rec.close()


def test_pull_copies_finished_segments_verified_and_skips_the_live_one(payload, tmp_path, capsys):
    d, url, rec, ranges = payload
    live = rec.storage().segment
    dest = tmp_path / "ground"
    assert main(["logs", "pull", url, str(dest)]) == 0
    assert "2 file(s) copied" in capsys.readouterr().out
    got = sorted(p.name for p in dest.iterdir())
    assert len(got) == 2 and live not in got
    for name in got:
        for f in (d / name).glob("*.mcap"):
            assert (dest / name / f.name).read_bytes() == f.read_bytes()
        assert (dest / name / "manifest.json").read_text() == (d / name / "manifest.json").read_text()
    # the live segment is refused even when asked for by name
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(f"{url}/{live}/part-000.mcap", timeout=5)
    assert e.value.code == 409
    with pytest.raises(urllib.error.HTTPError) as e:  # read-only
        urllib.request.urlopen(urllib.request.Request(f"{url}/{got[0]}/part-000.mcap", data=b"x", method="PUT"),
                               timeout=5)
    assert e.value.code in (405, 501)
    assert main(["logs", "pull", url, str(dest)]) == 0  # again: nothing to copy
    assert "0 file(s) copied" in capsys.readouterr().out


def test_pull_resumes_with_range_and_checks_sha256(payload, tmp_path):
    d, url, _rec, ranges = payload
    dest = tmp_path / "ground"
    pull.pull(url, dest, log=lambda _m: None)
    seg = sorted(p for p in dest.iterdir())[0]
    f = seg / "part-000.mcap"
    full = f.read_bytes()
    # an interrupted copy: the first 40 % on disk as .part
    f.unlink()
    (seg / "part-000.mcap.part").write_bytes(full[: len(full) * 2 // 5])
    ranges.clear()
    lines: list[str] = []
    pull.pull(url, dest, log=lines.append)
    assert f.read_bytes() == full and not (seg / "part-000.mcap.part").exists()
    assert ranges == [f"bytes={len(full) * 2 // 5}-"]
    assert any("resumed" in ln for ln in lines)
    # a corrupt partial copy is caught by the sha256 and removed, the copy fails with one line
    f.unlink()
    (seg / "part-000.mcap.part").write_bytes(b"\0" * 1000)
    with pytest.raises(pull.PullError, match="sha256 mismatch"):
        pull.pull(url, dest, log=lambda _m: None)
    assert not (seg / "part-000.mcap.part").exists()
    pull.pull(url, dest, log=lambda _m: None)  # and the next pull gets it right
    assert hashlib.sha256(f.read_bytes()).hexdigest() == hashlib.sha256(full).hexdigest()


def test_range_requests(payload):
    d, url, _rec, _ = payload
    seg = sorted(p for p in d.iterdir() if p.is_dir())[0]
    data = (seg / "part-000.mcap").read_bytes()
    req = urllib.request.Request(f"{url}/{seg.name}/part-000.mcap", headers={"Range": "bytes=100-199"})
    with urllib.request.urlopen(req, timeout=5) as r:
        assert r.status == 206 and r.headers["Content-Range"] == f"bytes 100-199/{len(data)}"
        assert r.read() == data[100:200]
    req = urllib.request.Request(f"{url}/{seg.name}/part-000.mcap", headers={"Range": f"bytes={len(data)}-"})
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(req, timeout=5)
    assert e.value.code == 416
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(f"{url}/{seg.name}/../../etc/passwd", timeout=5)
    assert e.value.code == 404


def test_pull_from_nowhere_is_one_line(tmp_path, capsys):
    assert main(["logs", "pull", "http://127.0.0.1:9/", str(tmp_path / "x"), "--timeout", "2"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "127.0.0.1:9" in err, err


def _index(url: str) -> list[dict]:
    with urllib.request.urlopen(f"{url}/segments.json", timeout=10) as r:
        return json.loads(r.read())


def test_sha256_is_computed_on_first_listing_and_cached_in_the_manifest(payload):
    d, url, _rec, _ = payload
    segs = sorted(p for p in d.iterdir() if p.is_dir() and json.loads((p / "manifest.json").read_text())["status"]
                  == "complete")
    assert len(segs) == 2
    for seg in segs:  # as the recorder left them: CRC-32 only
        assert all(f["sha256"] is None and len(f["crc32"]) == 8
                   for f in json.loads((seg / "manifest.json").read_text())["files"])
    index = _index(url)
    assert [s["name"] for s in index] == [p.name for p in segs]
    for s_ in index:
        cached = {f["name"]: f for f in json.loads((d / s_["name"] / "manifest.json").read_text())["files"]}
        for f in s_["files"]:
            want = hashlib.sha256((d / s_["name"] / f["name"]).read_bytes()).hexdigest()
            assert f["sha256"] == want == cached[f["name"]]["sha256"] and "damaged" not in f
    mtimes = [(p / "manifest.json").stat().st_mtime_ns for p in segs]
    assert _index(url) == index  # the second listing reads the cache: manifests untouched
    assert [(p / "manifest.json").stat().st_mtime_ns for p in segs] == mtimes


def test_a_file_damaged_on_the_card_is_listed_as_such_and_refused_by_pull(payload, tmp_path, capsys):
    d, url, _rec, _ = payload
    seg = sorted(p for p in d.iterdir() if p.is_dir())[0]
    f = seg / "part-000.mcap"
    data = bytearray(f.read_bytes())
    data[len(data) // 2] ^= 0x01  # one bit flipped on the card after the file was closed
    f.write_bytes(bytes(data))
    (entry,) = [x for x in _index(url) if x["name"] == seg.name][0]["files"]
    assert entry["sha256"] is None and "crc32" in entry["damaged"] and "differs" in entry["damaged"]
    assert json.loads((seg / "manifest.json").read_text())["files"][0]["sha256"] is None  # nothing cached
    dest = tmp_path / "ground"
    assert main(["logs", "pull", url, str(dest)]) == 2
    cap = capsys.readouterr()
    err = cap.err.strip()
    assert len(err.splitlines()) == 1 and f"{seg.name}/part-000.mcap" in err and "1 other file(s) copied" in err, err
    assert not (dest / seg.name / "manifest.json").exists() and not (dest / seg.name / "part-000.mcap").exists()
    other = sorted(p for p in d.iterdir() if p.is_dir())[1]
    assert (dest / other.name / "part-000.mcap").read_bytes() == (other / "part-000.mcap").read_bytes()
    assert main(["logs", "verify", str(f)]) == 1
    assert "crc32" in capsys.readouterr().out


def test_a_manifest_from_before_digest_mtime_still_loads_and_its_cached_sha256_is_rechecked(payload, capsys):
    d, url, _rec, _ = payload
    seg_a, seg_b = sorted(p for p in d.iterdir() if p.is_dir()
                          and json.loads((p / "manifest.json").read_text())["status"] == "complete")
    _index(url)  # caches sha256 and the mtime it was computed at
    true_sha = {}
    for seg, sha in ((seg_a, None), (seg_b, "0" * 64)):  # as the previous server wrote them: no digest_mtime_ns
        m = json.loads((seg / "manifest.json").read_text())
        for f in m["files"]:
            true_sha[seg.name] = f["sha256"]
            assert f.pop("digest_mtime_ns") == (seg / f["name"]).stat().st_mtime_ns
            f["sha256"] = sha or f["sha256"]
        (seg / "manifest.json").write_text(json.dumps(m))
    assert main(["logs", "verify", str(seg_a)]) == 0  # the old form loads for every reader
    capsys.readouterr()
    listed = {s["name"]: s["files"][0] for s in _index(url)}
    assert listed[seg_a.name]["sha256"] == true_sha[seg_a.name] and "damaged" not in listed[seg_a.name]
    assert listed[seg_b.name]["sha256"] is None and "sha256 differs" in listed[seg_b.name]["damaged"]
    stamped = json.loads((seg_a / "manifest.json").read_text())["files"][0]
    assert stamped["digest_mtime_ns"] == (seg_a / "part-000.mcap").stat().st_mtime_ns  # re-checked, stamped again
