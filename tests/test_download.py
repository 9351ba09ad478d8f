"""``nerflocbench download`` against a local bucket (``http.server`` on 127.0.0.1, port 0).

The fake bucket serves a tiny tree in the public Objectron layout (index files, a few KB of
random bytes per clip file); nothing here touches the internet.
"""

from __future__ import annotations

import base64
import hashlib
import random
import socket
import threading
import urllib.parse
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest
from click.testing import CliRunner

from nerflocbench.cli import main
from nerflocbench.errors import NerfLocBenchError
from nerflocbench.io import download as dl
from nerflocbench.io.download import DownloadError, clip_files, download_clips, index_path
from nerflocbench.io.objectron import _locate

CLIPS = {"chair": ["chair/batch-1/0", "chair/batch-1/1", "chair/batch-3/7"],
         "cup": ["cup/batch-2/5", "cup/batch-2/6"]}
ALL_IDS = [cid for ids in CLIPS.values() for cid in ids]


def _tree() -> dict[str, bytes]:
    """Bucket-relative path -> bytes: train indexes of chair and cup, a test index of chair,
    and the three files of every clip (1 to 6 KB of seeded random bytes)."""
    rng = random.Random(13)
    files = {index_path(cls, "train"): ("\n".join(ids) + "\n").encode()
             for cls, ids in CLIPS.items()}
    files[index_path("chair", "test")] = b"chair/batch-3/7\n"
    for cid in ALL_IDS:
        for rel, size in zip(clip_files(cid), (1000, 3000, 6000)):
            files[rel] = rng.randbytes(size + rng.randrange(100))
    return files


class Bucket:
    """What the fake server serves and how it misbehaves; ``log`` records every request as
    (method, path, Range header)."""

    def __init__(self, files: dict[str, bytes]):
        self.files = dict(files)
        self.log: list[tuple[str, str, str | None]] = []
        self.drop: dict[str, int] = {}      # path -> requests still to cut off half-way
        self.corrupt: dict[str, int] = {}   # path -> requests still to serve flipped bytes
        self.ranges = True                  # honour Range (else always send the whole file)
        self.on_get = None                  # called with the path before each GET is served
        self.lock = threading.Lock()

    def gets(self, path: str) -> list[str | None]:
        return [rng for m, p, rng in self.log if m == "GET" and p == path]


def _handler(bucket: Bucket):
    class Handler(BaseHTTPRequestHandler):
        def log_message(self, *args):  # quiet
            pass

        def do_HEAD(self):
            self._serve(body=False)

        def do_GET(self):
            self._serve(body=True)

        def _serve(self, body: bool) -> None:
            path = urllib.parse.unquote(urllib.parse.urlsplit(self.path).path)
            path = path.removeprefix("/objectron/")
            rng = self.headers.get("Range")
            with bucket.lock:
                bucket.log.append((self.command, path, rng))
                data = bucket.files.get(path)
                drop = body and bucket.drop.get(path, 0) > 0
                corrupt = body and bucket.corrupt.get(path, 0) > 0
                if drop:
                    bucket.drop[path] -= 1
                if corrupt:
                    bucket.corrupt[path] -= 1
            if body and bucket.on_get is not None:
                bucket.on_get(path)
            if data is None:
                self.send_error(404)
                return
            etag = '"' + hashlib.md5(data).hexdigest() + '"'
            md5 = base64.b64encode(hashlib.md5(data).digest()).decode()
            start = 0
            if rng and bucket.ranges and self.headers.get("If-Range", etag) == etag:
                start = int(rng.removeprefix("bytes=").split("-")[0])
            self.send_response(206 if start else 200)
            self.send_header("Content-Length", str(len(data) - start))
            if start:
                self.send_header("Content-Range", f"bytes {start}-{len(data) - 1}/{len(data)}")
            self.send_header("ETag", etag)
            self.send_header("x-goog-hash", f"crc32c=AAAAAA==,md5={md5}")
            self.end_headers()
            if not body:
                return
            payload = data[start:]
            if corrupt:
                payload = bytes(b ^ 0xFF for b in payload)
            if drop:  # half the body, then the connection goes away
                self.wfile.write(payload[:len(payload) // 2])
                self.wfile.flush()
                self.connection.shutdown(socket.SHUT_RDWR)
                self.close_connection = True
                return
            self.wfile.write(payload)

    return Handler


@pytest.fixture
def bucket():
    """A running fake bucket: ``(Bucket, base_url)``."""
    b = Bucket(_tree())
    server = ThreadingHTTPServer(("127.0.0.1", 0), _handler(b))
    server.daemon_threads = True
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05},
                              daemon=True)
    thread.start()
    try:
        yield b, f"http://127.0.0.1:{server.server_address[1]}/objectron"
    finally:
        server.shutdown()
        server.server_close()
        thread.join(5)


@pytest.fixture(autouse=True)
def _local_only(monkeypatch):
    """Retries wait 0 s (the CLI uses the module default); a proxy in the environment never
    sees the requests to 127.0.0.1."""
    monkeypatch.setattr(dl, "DEFAULT_BACKOFF_S", 0.0)
    for name in ("no_proxy", "NO_PROXY"):
        monkeypatch.setenv(name, "127.0.0.1,localhost")


def _closed_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _parts(root: Path) -> list[Path]:
    return sorted(root.rglob("*.part"))


def _check_clip(root: Path, files: dict[str, bytes], cid: str) -> None:
    for rel in clip_files(cid):
        assert (root / rel).read_bytes() == files[rel], rel


# ----------------------------------------------------------------------------------- tests
def test_full_download_byte_for_byte(bucket, tmp_path):
    b, url = bucket
    root = tmp_path / "objectron"
    s = download_clips(root, classes="chair,cup", split="train", base_url=url, workers=3)
    assert s["clips"] == ALL_IDS
    assert s["downloaded"] == ALL_IDS and s["skipped"] == [] and s["failed"] == {}
    assert s["files"] == {"downloaded": 15, "skipped": 0, "failed": 0}
    assert s["bytes"] == sum(len(b.files[r]) for c in ALL_IDS for r in clip_files(c))
    # every file of the bucket that the run concerns, byte for byte, index files included
    want = {rel for rel in b.files if not rel.endswith("_test")}
    got = {p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()}
    assert got == want
    for rel in want:
        assert (root / rel).read_bytes() == b.files[rel], rel
    # exactly where read_clip(root, clip_id=...) looks for them
    for cid in ALL_IDS:
        video, geometry, annotation, _, _ = _locate(root, cid)
        assert {video, geometry, annotation} == {root / rel for rel in clip_files(cid)}
    # a fresh file costs one GET and no HEAD
    assert not [m for m, _, _ in b.log if m == "HEAD"]


def test_split_and_limit_select_from_the_index(bucket, tmp_path):
    b, url = bucket
    s = download_clips(tmp_path, classes=["cup", "chair"], split="train", limit=1, base_url=url)
    assert s["clips"] == ["cup/batch-2/5", "chair/batch-1/0"]
    s = download_clips(tmp_path, classes="chair", split="test", base_url=url)
    assert s["clips"] == ["chair/batch-3/7"] and s["downloaded"] == ["chair/batch-3/7"]
    assert (tmp_path / "v1/index/chair_annotations_test").read_bytes() == b"chair/batch-3/7\n"


def test_rerun_skips_everything(bucket, tmp_path):
    b, url = bucket
    download_clips(tmp_path, classes="chair,cup", base_url=url)
    b.log.clear()
    s = download_clips(tmp_path, classes="chair,cup", base_url=url)
    assert s["skipped"] == ALL_IDS and s["downloaded"] == [] and s["failed"] == {}
    assert s["files"] == {"downloaded": 0, "skipped": 15, "failed": 0} and s["bytes"] == 0
    assert {m for m, _, _ in b.log} == {"HEAD"}  # sizes compared, nothing fetched again


def test_a_file_of_another_size_is_fetched_again(bucket, tmp_path):
    b, url = bucket
    download_clips(tmp_path, ids=["cup/batch-2/6"], base_url=url)
    video = tmp_path / clip_files("cup/batch-2/6")[2]
    video.write_bytes(video.read_bytes()[:100])  # truncated by hand
    (video.parent / "video.MOV.x1y2.999.part").write_bytes(b"left by a killed process")
    s = download_clips(tmp_path, ids=["cup/batch-2/6"], base_url=url)
    assert s["downloaded"] == ["cup/batch-2/6"]
    assert s["files"] == {"downloaded": 1, "skipped": 2, "failed": 0}
    _check_clip(tmp_path, b.files, "cup/batch-2/6")


@pytest.mark.parametrize("ranges", [True, False], ids=["resume-range", "server-ignores-range"])
def test_dropped_connection_is_retried_and_completes(bucket, tmp_path, ranges):
    b, url = bucket
    b.ranges = ranges
    rel = clip_files("chair/batch-1/1")[2]
    final = tmp_path / rel
    b.drop[rel] = 1
    seen = []
    b.on_get = lambda path: seen.append(final.exists()) if path == rel else None
    s = download_clips(tmp_path, classes="chair", base_url=url, workers=2)
    assert s["failed"] == {} and s["downloaded"] == CLIPS["chair"]
    _check_clip(tmp_path, b.files, "chair/batch-1/1")
    # the retry found no partial file under the final name
    assert seen == [False, False]
    gets = b.gets(rel)
    assert len(gets) == 2 and gets[0] is None
    half = len(b.files[rel]) // 2
    assert gets[1] == f"bytes={half}-"  # asked to continue (the server may send it all)
    assert _parts(tmp_path) == []


def test_connection_dropped_every_time_fails_and_leaves_nothing(bucket, tmp_path):
    b, url = bucket
    rel = clip_files("cup/batch-2/5")[1]
    b.drop[rel] = 100
    s = download_clips(tmp_path, classes="cup", base_url=url, retries=2)
    assert list(s["failed"]) == ["cup/batch-2/5"]
    reason = s["failed"]["cup/batch-2/5"]
    assert reason.startswith(f"{rel}: ") and "(3 attempts)" in reason
    assert len(b.gets(rel)) == 3
    assert not (tmp_path / rel).exists() and _parts(tmp_path) == []
    assert s["downloaded"] == ["cup/batch-2/6"]
    # the next run completes it and skips the rest
    b.drop.clear()
    s = download_clips(tmp_path, classes="cup", base_url=url)
    assert s["downloaded"] == ["cup/batch-2/5"] and s["skipped"] == ["cup/batch-2/6"]
    assert s["files"] == {"downloaded": 1, "skipped": 5, "failed": 0}
    _check_clip(tmp_path, b.files, "cup/batch-2/5")


def test_md5_mismatch_is_retried(bucket, tmp_path):
    b, url = bucket
    rel = clip_files("chair/batch-1/0")[0]
    b.corrupt[rel] = 1
    s = download_clips(tmp_path, ids=["chair/batch-1/0"], base_url=url)
    assert s["failed"] == {}
    assert len(b.gets(rel)) == 2
    _check_clip(tmp_path, b.files, "chair/batch-1/0")


def test_404_annotation_fails_one_clip_exit_1(bucket, tmp_path):
    b, url = bucket
    missing = clip_files("chair/batch-1/1")[0]
    del b.files[missing]
    root = tmp_path / "o"
    r = CliRunner().invoke(main, ["download", "--root", str(root), "--classes", "chair,cup",
                                  "--split", "train", "--base-url", url, "--workers", "2"])
    assert r.exit_code == 1, r.output
    assert "Traceback" not in r.output
    lines = r.output.splitlines()
    assert "5 clip(s): 4 downloaded, 0 skipped, 1 failed" in r.output
    assert lines[-1] == f"failed: chair/batch-1/1: {missing}: not found (HTTP 404)"
    assert len(b.gets(missing)) == 1  # a 404 is not retried
    for cid in ALL_IDS:
        if cid != "chair/batch-1/1":
            _check_clip(root, b.files, cid)
    assert not (root / missing).exists()


def test_cli_ids_file_then_rerun_exit_0(bucket, tmp_path):
    b, url = bucket
    ids = tmp_path / "ids.txt"
    ids.write_text("# two clips\ncup/batch-2/6\n\nchair/batch-3/7\ncup/batch-2/6\n")
    args = ["download", "--root", str(tmp_path / "o"), "--ids", str(ids), "--base-url", url]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    assert r.output.splitlines()[-1].startswith("2 clip(s): 2 downloaded, 0 skipped, 0 failed")
    r = CliRunner().invoke(main, args + ["--limit", "1"])
    assert r.exit_code == 0, r.output
    assert r.output.splitlines()[-1].startswith("1 clip(s): 0 downloaded, 1 skipped, 0 failed")
    assert not (tmp_path / "o/v1").exists()  # --ids reads no index


def _one_line_error(args) -> str:
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 1, r.output
    lines = [line for line in r.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("Error: "), r.output
    return lines[0]


def test_unknown_class_is_one_line(tmp_path):
    line = _one_line_error(["download", "--root", str(tmp_path), "--classes", "chair,table",
                            "--base-url", f"http://127.0.0.1:{_closed_port()}"])
    assert line.startswith("Error: unknown class 'table': the Objectron classes are bike, book")
    with pytest.raises(DownloadError, match="unknown class 'Chair'"):
        download_clips(tmp_path, classes=["Chair"])
    assert not any(tmp_path.iterdir())  # refused before any request


def test_bad_split_and_bad_ids_are_one_line(tmp_path):
    line = _one_line_error(["download", "--root", str(tmp_path), "--classes", "cup",
                            "--split", "val"])
    assert line == "Error: unknown split 'val': the Objectron index splits are train and test"
    ids = tmp_path / "ids.txt"
    ids.write_text("chair/batch-1/0\nchair/../../etc\n")
    line = _one_line_error(["download", "--root", str(tmp_path), "--ids", str(ids)])
    assert "entry 2" in line and "is not a clip id" in line
    ids.write_text("table/batch-1/0\n")
    assert "unknown class 'table'" in _one_line_error(["download", "--root", str(tmp_path),
                                                       "--ids", str(ids)])
    r = CliRunner().invoke(main, ["download", "--root", str(tmp_path)])
    assert r.exit_code == 2 and "--classes" in r.output


def test_missing_index_is_one_line(bucket, tmp_path):
    b, url = bucket
    line = _one_line_error(["download", "--root", str(tmp_path), "--classes", "cup",
                            "--split", "test", "--base-url", url])
    assert line.startswith("Error: no index v1/index/cup_annotations_test under "
                           f"{url} (HTTP 404)")
    assert _parts(tmp_path) == [] and not (tmp_path / "v1/index/cup_annotations_test").exists()


def test_unreachable_host_is_one_line(tmp_path):
    url = f"http://127.0.0.1:{_closed_port()}/objectron"
    line = _one_line_error(["download", "--root", str(tmp_path), "--classes", "cup",
                            "--base-url", url])
    assert line.startswith("Error: cannot reach 127.0.0.1:")
    assert "connection refused" in line
    # with --ids the first clip's first file is the probe: one error, not one per clip
    with pytest.raises(DownloadError, match="cannot reach .*connection refused"):
        download_clips(tmp_path, ids=ALL_IDS, base_url=url, retries=1)
    assert _parts(tmp_path) == []


def test_dns_failure_is_one_line(tmp_path, monkeypatch):
    def no_dns(*args, **kwargs):
        raise socket.gaierror(socket.EAI_NONAME, "Name or service not known")

    monkeypatch.setattr(socket, "getaddrinfo", no_dns)  # no real lookup leaves the machine
    with pytest.raises(NerfLocBenchError) as err:
        download_clips(tmp_path, classes="cup", base_url="https://no-such-host.invalid/x",
                       retries=0)
    assert str(err.value).startswith("cannot reach no-such-host.invalid: cannot resolve the "
                                     "host name (Name or service not known)")


def test_ctrl_c_stops_the_workers_and_leaves_no_partial_file(bucket, tmp_path, monkeypatch):
    b, url = bucket
    started = threading.Event()

    def slow(path):  # every GET waits a little, so workers are busy when Ctrl-C comes
        started.set()
        threading.Event().wait(0.05)

    b.on_get = slow

    class Interrupting(dl.Progress):
        def advance(self, n=1, info=None):
            super().advance(n, info)
            if self.done == 2:
                raise KeyboardInterrupt

    monkeypatch.setattr(dl, "Progress", Interrupting)
    with pytest.raises(KeyboardInterrupt):
        download_clips(tmp_path, classes="chair,cup", base_url=url, workers=2)
    assert started.is_set()
    assert len([1 for m, _, _ in b.log if m == "GET"]) < 2 + 15  # the queue was dropped
    assert _parts(tmp_path) == []
    for rel, data in b.files.items():  # whatever is under a final name is whole
        if (tmp_path / rel).exists():
            assert (tmp_path / rel).read_bytes() == data


def test_default_base_url_is_the_public_endpoint():
    assert dl.DEFAULT_BASE_URL == "https://storage.googleapis.com/objectron"
    r = CliRunner().invoke(main, ["download", "--help"])
    assert r.exit_code == 0 and dl.DEFAULT_BASE_URL in r.output
