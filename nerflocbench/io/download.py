"""Fetch Objectron clips from the public bucket over HTTPS into the layout :func:`read_clip` reads.

For a clip id such as ``chair/batch-24/33`` the bucket (and the local root) hold::

    videos/<id>/video.MOV
    videos/<id>/geometry.pbdata
    annotations/<id>.pbdata

and the lists of ids are ``v1/index/<class>_annotations_<split>`` (one id a line). A root filled by
:func:`download_clips` therefore reads with ``read_clip(root, clip_id=...)``. The index files are
kept at the same relative paths; they list every clip of the class, also those a ``limit`` left
out (the summary's ``clips`` are the ids asked for).

How a file is fetched (:func:`download_clips` does this for every file, index files included):

- **Never a partial file under the final name.** The body goes to a temporary file in the same
  folder, named uniquely per process and call (``<name>.<random>.<pid>.part``); it is renamed onto
  the final name (``os.replace``, atomic) only once its byte count equals the size the server
  announced (``Content-Length``, or the total of ``Content-Range``) and, where the server sends
  one (Google Cloud Storage's ``x-goog-hash: md5=...``), its MD5 matches. A failed or interrupted
  download removes its temporary file; a process killed outright leaves a ``*.part`` file that
  no reader takes for the real one (delete it at leisure).
- **Skipping complete files.** A file already present under its final name is checked with one
  ``HEAD`` request: it is skipped when its size equals the ``Content-Length`` the server announces
  now, and downloaded again (replacing it atomically) otherwise. The index files list ids only,
  no sizes, so the server's answer is the only authority. A file not present yet costs no ``HEAD``.
- **Retries.** A refused or dropped connection, a DNS failure, a timeout (``timeout`` seconds
  without a byte), a short body, an MD5 mismatch, HTTP 408, 429 or 5xx is retried ``retries``
  times after ``backoff * 2**k`` seconds (k = 0, 1, ...). A retry
  continues from the bytes already received with ``Range`` (and ``If-Range`` on the first
  reply's ``ETag``, so a changed object restarts from byte 0); a server that ignores ``Range``
  simply sends the whole file again. Other HTTP errors (404, 403, ...) fail at once.
- A reply without ``Content-Length`` (the bucket always sends one) is taken as whole when its
  body ends cleanly (for a chunked body, with its final chunk); a ``HEAD`` without one never
  lets a file be skipped.

Errors: a bad class, split or clip id, an unreachable host (DNS failure, connection refused; the
first request of a run tells) and a missing index raise :class:`DownloadError`, one line. A clip
whose files cannot all be fetched is reported in the summary's ``failed`` (id -> reason) and the
other clips go on.
"""

from __future__ import annotations

import base64
import hashlib
import http.client
import os
import re
import socket
import ssl
import tempfile
import threading
import urllib.error
import urllib.parse
import urllib.request
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

from .. import __version__
from ..errors import NerfLocBenchError
from ..progress import Progress
from .objectron import GEOMETRY_NAME, OBJECTRON_CLASSES, VIDEO_NAME, read_index

#: The public HTTPS endpoint of the ``gs://objectron`` bucket.
DEFAULT_BASE_URL = "https://storage.googleapis.com/objectron"
#: The index splits of the public bucket.
SPLITS = ("train", "test")
#: Parallel downloads (threads) unless told otherwise.
DEFAULT_WORKERS = 4
#: Retries of one request after a transient failure (so ``DEFAULT_RETRIES + 1`` attempts).
DEFAULT_RETRIES = 3
#: Wait before the first retry, seconds; it doubles with every further retry.
DEFAULT_BACKOFF_S = 0.5
#: Socket timeout of every connect and read, seconds.
DEFAULT_TIMEOUT_S = 60.0
#: Bytes read from the socket at a time.
_CHUNK_BYTES = 1 << 20

_PART = re.compile(r"^[A-Za-z0-9_-][A-Za-z0-9_.-]*$")


class DownloadError(NerfLocBenchError):
    """A download that cannot go on: a bad class, split or clip id, an unreachable host, a
    missing index."""


# ------------------------------------------------------------------------- arguments, paths
def parse_classes(classes: str | Iterable[str]) -> tuple[str, ...]:
    """The Objectron classes named by ``classes`` (``"chair,cup"`` or an iterable), in the
    order given, without repeats.

    Raises:
        DownloadError: none named, or a name that is not one of the nine classes.
    """
    items = classes.split(",") if isinstance(classes, str) else list(classes)
    out: list[str] = []
    for item in items:
        name = str(item).strip()
        if not name:
            continue
        if name not in OBJECTRON_CLASSES:
            raise DownloadError(f"unknown class {name!r}: the Objectron classes are "
                                f"{', '.join(OBJECTRON_CLASSES)}")
        if name not in out:
            out.append(name)
    if not out:
        raise DownloadError(f"no class given: name some of {', '.join(OBJECTRON_CLASSES)}")
    return tuple(out)


def check_split(split: str) -> str:
    """``split`` if it is ``"train"`` or ``"test"``.

    Raises:
        DownloadError: any other value.
    """
    if split not in SPLITS:
        raise DownloadError(f"unknown split {split!r}: the Objectron index splits are "
                            f"{' and '.join(SPLITS)}")
    return split


def check_clip_id(clip_id: str, where: str = "") -> str:
    """``clip_id`` stripped, if it looks like ``<class>/batch-<i>/<j>`` with one of the nine
    classes (each part letters, digits, ``_ - .``; never ``..``).

    Raises:
        DownloadError: anything else (``where`` prefixes the message, e.g. ``"ids.txt line 3: "``).
    """
    cid = str(clip_id).strip().strip("/")
    parts = cid.split("/")
    if len(parts) != 3 or not all(_PART.match(p) and p != ".." for p in parts):
        raise DownloadError(f"{where}{clip_id!r} is not a clip id (they look like "
                            f"'chair/batch-24/33')")
    if parts[0] not in OBJECTRON_CLASSES:
        raise DownloadError(f"{where}clip {cid}: unknown class {parts[0]!r}: the Objectron "
                            f"classes are {', '.join(OBJECTRON_CLASSES)}")
    return cid


def index_path(cls: str, split: str) -> str:
    """The index file of ``cls`` and ``split``, relative to the bucket (and to the root)."""
    return f"v1/index/{cls}_annotations_{split}"


def clip_files(clip_id: str) -> tuple[str, str, str]:
    """The three files of a clip, relative to the bucket (and to the root): annotation,
    geometry, video (smallest first)."""
    return (f"annotations/{clip_id}.pbdata", f"videos/{clip_id}/{GEOMETRY_NAME}",
            f"videos/{clip_id}/{VIDEO_NAME}")


def read_ids(path: Path | str) -> list[str]:
    """The clip ids of a file, one a line (blank lines and ``#`` comments ignored), checked with
    :func:`check_clip_id`, without repeats, in file order.

    Raises:
        DownloadError: an unreadable file, a bad line, or no id at all.
    """
    try:
        ids = read_index(path)
    except NerfLocBenchError as exc:
        raise DownloadError(str(exc)) from None
    return _checked_ids(ids, f"{path}")


def _checked_ids(ids: Iterable[str], where: str) -> list[str]:
    out, seen = [], set()
    for n, cid in enumerate(ids, start=1):
        cid = check_clip_id(cid, f"{where}: entry {n}: ")
        if cid not in seen:
            seen.add(cid)
            out.append(cid)
    if not out:
        raise DownloadError(f"{where}: no clip ids")
    return out


def _url(base_url: str, rel: str) -> str:
    return base_url.rstrip("/") + "/" + urllib.parse.quote(rel)


# ------------------------------------------------------------------------------ one request
class _FetchError(Exception):
    """One file could not be fetched. ``transient``: worth retrying; ``connect``: no connection
    was made at all (DNS, refused, unreachable); ``status``: the HTTP status, if any."""

    def __init__(self, reason: str, transient: bool, connect: bool = False,
                 status: int | None = None):
        super().__init__(reason)
        self.reason, self.transient, self.connect, self.status = reason, transient, connect, status


class _Cancelled(Exception):
    """The run was interrupted (Ctrl-C); workers stop between chunks."""


@dataclass
class _Options:
    timeout: float
    retries: int
    backoff: float
    stop: threading.Event = field(default_factory=threading.Event)


def _describe(exc: BaseException | str) -> str:
    """A short reason for a network error."""
    if isinstance(exc, str):
        return exc
    if isinstance(exc, socket.gaierror):
        return f"cannot resolve the host name ({exc.strerror or exc})"
    if isinstance(exc, ConnectionRefusedError):
        return "connection refused"
    if isinstance(exc, ConnectionResetError):
        return "connection reset"
    if isinstance(exc, (TimeoutError, socket.timeout)):
        return "timed out"
    if isinstance(exc, http.client.IncompleteRead):
        return "connection closed early"
    if isinstance(exc, http.client.RemoteDisconnected):
        return "server closed the connection"
    if isinstance(exc, ssl.SSLError):
        return f"TLS error ({exc.reason or exc})"
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror[:1].lower() + exc.strerror[1:]
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def _open(url: str, opts: _Options, method: str = "GET", headers: dict | None = None):
    """``urlopen`` with errors as :class:`_FetchError`."""
    hdrs = {"Accept-Encoding": "identity", "User-Agent": f"nerflocbench/{__version__}"}
    hdrs.update(headers or {})
    req = urllib.request.Request(url, method=method, headers=hdrs)
    try:
        return urllib.request.urlopen(req, timeout=opts.timeout)
    except urllib.error.HTTPError as exc:
        exc.close()
        transient = exc.code in (408, 429) or exc.code >= 500
        reason = "not found (HTTP 404)" if exc.code == 404 else f"HTTP {exc.code} {exc.reason}"
        raise _FetchError(reason, transient, status=exc.code) from None
    except urllib.error.URLError as exc:  # no connection: DNS, refused, unreachable, TLS
        cert = isinstance(exc.reason, ssl.SSLCertVerificationError)
        raise _FetchError(_describe(exc.reason), transient=not cert, connect=True) from None
    except (OSError, http.client.HTTPException) as exc:  # connected, but no usable reply
        raise _FetchError(_describe(exc), transient=True) from None


def _with_retries(fn, opts: _Options):
    """``fn()``, retried on transient :class:`_FetchError` with exponential backoff."""
    attempt = 0
    while True:
        if opts.stop.is_set():
            raise _Cancelled()
        try:
            return fn()
        except _FetchError as exc:
            if not exc.transient or attempt >= opts.retries:
                if attempt:
                    exc.reason = f"{exc.reason} ({attempt + 1} attempts)"
                raise
            if opts.stop.wait(opts.backoff * 2 ** attempt):
                raise _Cancelled() from None
            attempt += 1


def _content_length(resp) -> int | None:
    value = resp.headers.get("Content-Length")
    try:
        return int(value) if value is not None else None
    except ValueError:
        return None


def _goog_md5(resp) -> bytes | None:
    """The object's MD5 from ``x-goog-hash`` (Google Cloud Storage), or None."""
    for value in resp.headers.get_all("x-goog-hash") or []:
        for item in value.split(","):
            key, _, digest = item.strip().partition("=")
            if key.lower() == "md5":
                try:
                    return base64.b64decode(digest)
                except ValueError:
                    return None
    return None


def _head_size(url: str, opts: _Options) -> int | None:
    """The size the server announces for ``url`` (``Content-Length`` of a ``HEAD``), bytes."""
    with _open(url, opts, method="HEAD") as resp:
        return _content_length(resp)


@dataclass
class _Partial:
    """What the first full reply told about the object, for later ``Range`` retries."""
    total: int | None = None
    validator: str | None = None
    md5: bytes | None = None


def _get_into(url: str, f, state: _Partial, opts: _Options) -> None:
    """One ``GET`` of ``url`` into the open temporary file ``f``, continuing after the bytes
    already in it where the server allows. Returns once ``f`` holds the whole object."""
    have = f.seek(0, os.SEEK_END)
    headers = {}
    if have and state.total is not None:
        headers["Range"] = f"bytes={have}-"
        if state.validator:
            headers["If-Range"] = state.validator
    try:
        resp = _open(url, opts, headers=headers)
    except _FetchError as exc:
        if exc.status == 416:  # our range no longer fits the object: start over
            f.seek(0)
            f.truncate()
            exc.transient = True
        raise
    with resp:
        if resp.status == 206:
            m = re.match(r"bytes (\d+)-\d+/(\d+)$", resp.headers.get("Content-Range", "").strip())
            if not m or int(m.group(1)) != have or int(m.group(2)) != state.total:
                f.seek(0)
                f.truncate()
                raise _FetchError("the server's byte range does not continue the file",
                                  transient=True)
        else:  # the whole object from byte 0
            f.seek(0)
            f.truncate()
            have = 0
            state.total = _content_length(resp)
            state.validator = resp.headers.get("ETag")
            state.md5 = _goog_md5(resp)
        try:
            while True:
                if opts.stop.is_set():
                    raise _Cancelled()
                chunk = resp.read(_CHUNK_BYTES)
                if not chunk:
                    break
                f.write(chunk)
                have += len(chunk)
        except (OSError, http.client.HTTPException) as exc:
            of = f" of {state.total}" if state.total is not None else ""
            raise _FetchError(f"{_describe(exc)} after {have}{of} bytes", transient=True) from None
    if state.total is not None and have != state.total:
        raise _FetchError(f"connection closed after {have} of {state.total} bytes",
                          transient=True)


def _md5_of(f) -> bytes:
    f.flush()
    f.seek(0)
    h = hashlib.md5()
    for block in iter(lambda: f.read(_CHUNK_BYTES), b""):
        h.update(block)
    return h.digest()


def _fetch(url: str, dest: Path, opts: _Options) -> tuple[str, int]:
    """Fetch ``url`` to ``dest`` (see the module docstring).

    Returns:
        ``("skipped", 0)`` or ``("downloaded", bytes written)``.

    Raises:
        _FetchError: after the retries, or at once for a permanent error.
    """
    if dest.is_file():
        try:
            remote = _with_retries(lambda: _head_size(url, opts), opts)
        except _FetchError as exc:
            if exc.status not in (405, 501):
                raise
            remote = None  # a server without HEAD: fetch the file again
        if remote is not None and remote == dest.stat().st_size:
            return "skipped", 0
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=dest.parent, prefix=f"{dest.name}.",
                                    suffix=f".{os.getpid()}.part")
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, "w+b") as f:
            state = _Partial()

            def attempt() -> None:
                _get_into(url, f, state, opts)
                if state.md5 is not None and _md5_of(f) != state.md5:
                    f.seek(0)
                    f.truncate()
                    raise _FetchError("MD5 differs from the server's", transient=True)

            _with_retries(attempt, opts)
            f.flush()
            os.fsync(f.fileno())
            size = f.seek(0, os.SEEK_END)
        os.replace(tmp, dest)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return "downloaded", size


# --------------------------------------------------------------------------------- the run
def _unreachable(base_url: str, reason: str) -> DownloadError:
    host = urllib.parse.urlsplit(base_url).netloc or base_url
    return DownloadError(f"cannot reach {host}: {reason}; check the network and "
                         f"--base-url {base_url}")


def _fetch_index(cls: str, split: str, root: Path, base_url: str, opts: _Options) -> Path:
    rel = index_path(cls, split)
    dest = root / rel
    try:
        _fetch(_url(base_url, rel), dest, opts)
    except _FetchError as exc:
        if exc.connect:
            raise _unreachable(base_url, exc.reason) from None
        if exc.status == 404:
            raise DownloadError(f"no index {rel} under {base_url} (HTTP 404): is the class "
                                f"{cls!r} / split {split!r} right, and --base-url?") from None
        raise DownloadError(f"index {rel} from {base_url}: {exc.reason}") from None
    return dest


def download_clips(root: Path | str, classes: str | Iterable[str] | None = None,
                   split: str | None = None, limit: int | None = None,
                   ids: Iterable[str] | Path | str | None = None,
                   base_url: str | None = None, workers: int = DEFAULT_WORKERS,
                   progress: bool = False, retries: int = DEFAULT_RETRIES,
                   backoff: float | None = None, timeout: float = DEFAULT_TIMEOUT_S) -> dict:
    """Download Objectron clips into ``root`` in the public layout (see the module docstring).

    Args:
        root: the folder to fill: ``videos/``, ``annotations/`` and ``v1/index/`` under it.
        classes: classes whose index to read (``"chair,cup"`` or a list); give this or ``ids``.
        split: ``"train"`` (the default with ``classes``) or ``"test"``; only with ``classes``.
        limit: at most this many clips per class (the index's first ones); with ``ids``, the
            first ``limit`` ids. None: all.
        ids: clip ids (an iterable of strings), or a file of them (a ``Path``, or a string
            naming an existing file), one a line, instead of ``classes``.
        base_url: the bucket's HTTPS address; default :data:`DEFAULT_BASE_URL`.
        workers: parallel downloads (threads), at least 1.
        progress: show a :class:`~nerflocbench.progress.Progress` bar over the clips' files.
        retries: retries of a request after a transient failure.
        backoff: wait before the first retry, seconds (doubling after); default
            :data:`DEFAULT_BACKOFF_S`.
        timeout: socket timeout of every connect and read, seconds.

    Returns:
        ``{"root", "base_url", "clips" (ids in order), "index" (local index paths),
        "downloaded" (ids with at least one file fetched now), "skipped" (ids whose three files
        were all complete already), "failed" ({id: reason}), "files": {"downloaded",
        "skipped", "failed"} (counts), "bytes" (bytes fetched now)}``.

    Raises:
        DownloadError: bad arguments, an unreachable host, a missing or unreadable index.
        KeyboardInterrupt: passed on once the workers have stopped and removed their
            temporary files.
    """
    root = Path(root)
    base_url = (base_url or DEFAULT_BASE_URL).rstrip("/")
    if urllib.parse.urlsplit(base_url).scheme not in ("http", "https"):
        raise DownloadError(f"--base-url {base_url!r} is not an http(s) address")
    if workers < 1:
        raise DownloadError(f"workers must be at least 1, got {workers}")
    if limit is not None and limit < 1:
        raise DownloadError(f"limit must be at least 1, got {limit}")
    if (classes is None) == (ids is None):
        raise DownloadError("name the clips with classes (read from the index) or with ids, "
                            "one of the two")
    opts = _Options(timeout=float(timeout), retries=int(retries),
                    backoff=DEFAULT_BACKOFF_S if backoff is None else float(backoff))

    index_files: list[str] = []
    if classes is not None:
        class_list = parse_classes(classes)
        split = check_split("train" if split is None else split)
        clip_ids: list[str] = []
        for cls in class_list:
            local = _fetch_index(cls, split, root, base_url, opts)
            index_files.append(str(local))
            listed = _checked_ids(read_index(local), f"index {index_path(cls, split)}")
            wrong = [c for c in listed if c.split("/")[0] != cls]
            if wrong:
                raise DownloadError(f"index {index_path(cls, split)} lists {wrong[0]}, not a "
                                    f"{cls} clip")
            clip_ids += [c for c in listed[:limit] if c not in clip_ids]
        probed = True
    else:
        if split is not None:
            raise DownloadError("a split selects from the index of classes; ids name the "
                                "clips themselves: give a split with classes only")
        if isinstance(ids, Path) or (isinstance(ids, str) and Path(ids).is_file()):
            clip_ids = read_ids(ids)
        elif isinstance(ids, str):
            raise DownloadError(f"ids file {ids} does not exist")
        else:
            clip_ids = _checked_ids(ids, "ids")
        clip_ids = clip_ids[:limit]
        probed = False

    tasks = [(cid, rel) for cid in clip_ids for rel in clip_files(cid)]
    results: dict[tuple[str, str], tuple[str, int, str, bool]] = {}

    def run(task: tuple[str, str]) -> tuple[str, int, str, bool]:
        """(status, bytes, reason, no connection at all) of one file."""
        cid, rel = task
        try:
            status, nbytes = _fetch(_url(base_url, rel), root / rel, opts)
            return status, nbytes, "", False
        except _FetchError as exc:
            return "failed", 0, f"{rel}: {exc.reason}", exc.connect
        except OSError as exc:  # local disk: full, not writable
            return "failed", 0, f"{rel}: cannot write {root / rel} ({_describe(exc)})", False

    with Progress(f"download {len(clip_ids)} clip(s)", total=len(tasks),
                  enabled=progress) as bar:
        pending = list(tasks)
        if not probed and pending:
            # The first request of a run tells whether the host is there at all.
            first = pending.pop(0)
            results[first] = run(first)
            if results[first][3]:
                raise _unreachable(base_url, results[first][2].split(": ", 1)[1])
            bar.advance()
        pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="download")
        try:
            futures = {pool.submit(run, t): t for t in pending}
            not_done = set(futures)
            while not_done:
                done, not_done = wait(not_done, return_when=FIRST_COMPLETED)
                for fut in done:
                    results[futures[fut]] = fut.result()
                    bar.advance(info=_counts_info(results))
        except BaseException:
            opts.stop.set()
            pool.shutdown(wait=True, cancel_futures=True)
            raise
        pool.shutdown(wait=True)

    summary = {"root": str(root), "base_url": base_url, "clips": clip_ids,
               "index": index_files, "downloaded": [], "skipped": [], "failed": {},
               "files": {"downloaded": 0, "skipped": 0, "failed": 0}, "bytes": 0}
    for cid in clip_ids:
        per = [results[(cid, rel)] for rel in clip_files(cid)]
        for status, nbytes, _, _ in per:
            summary["files"][status] += 1
            summary["bytes"] += nbytes
        reasons = [reason for status, _, reason, _ in per if status == "failed"]
        if reasons:
            summary["failed"][cid] = "; ".join(reasons)
        elif any(status == "downloaded" for status, _, _, _ in per):
            summary["downloaded"].append(cid)
        else:
            summary["skipped"].append(cid)
    return summary


def _counts_info(results: dict) -> str:
    failed = sum(1 for r in results.values() if r[0] == "failed")
    return f"{failed} failed" if failed else ""


def format_summary(summary: dict) -> str:
    """The one-line summary of :func:`download_clips`' result, e.g. ``"3 clip(s): 2 downloaded,
    1 skipped, 0 failed (6 file(s), 41.2 MB fetched; 3 already complete) into objectron"``."""
    f = summary["files"]
    return (f"{len(summary['clips'])} clip(s): {len(summary['downloaded'])} downloaded, "
            f"{len(summary['skipped'])} skipped, {len(summary['failed'])} failed "
            f"({f['downloaded']} file(s), {_human_bytes(summary['bytes'])} fetched; "
            f"{f['skipped']} already complete) into {summary['root']}")


def _human_bytes(n: int) -> str:
    """``n`` bytes as ``"812 B"``, ``"41.2 kB"``, ``"3.1 MB"``, ``"1.2 GB"`` (powers of 1000)."""
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{n} B"
