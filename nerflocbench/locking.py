"""One writer per output folder (``build --out``, ``train-model --out``).

A writer holds ``<folder>/.nerflocbench.lock`` while it runs: the file names its holder (pid,
host, command) and, on POSIX, carries an exclusive ``flock`` that the kernel drops when the
holder dies. A second writer is refused with one line naming the folder and the holder's pid.
A lock whose holder is gone (killed -9, crashed: no ``flock`` held and, on this host, no process
with that pid, checked with ``os.kill(pid, 0)``) is taken over. A lock recorded on another host
is never taken over: remove the file by hand once no writer runs there.

Releasing removes the lock file, and the folders the lock itself created when they are still
empty (a refused or failed run leaves nothing behind).
"""

from __future__ import annotations

import functools
import inspect
import json
import os
import socket
import time
from pathlib import Path
from typing import Callable

from .errors import NerfLocBenchError

try:
    import fcntl
except ImportError:  # not POSIX: the pid in the file is the only guard
    fcntl = None

LOCK_NAME = ".nerflocbench.lock"


def _alive(pid: int) -> bool:
    """Whether a process with this pid runs on this host (unknown counts as alive)."""
    if pid <= 0 or os.name == "nt":  # os.kill(pid, 0) would terminate it on Windows
        return pid > 0
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # PermissionError: it exists, owned by someone else
        return True
    return True


class FolderLock:
    """The lock of one output folder, for ``what`` (the command, shown to a refused writer).

    ``acquire()`` (or ``with``) creates the folder if needed and takes the lock, or raises
    :class:`NerfLocBenchError`; ``release()`` gives it back."""

    def __init__(self, folder: str | os.PathLike, what: str):
        self.folder = Path(folder)
        self.path = self.folder / LOCK_NAME
        self.what = what
        self._fd: int | None = None
        self._made: list[Path] = []

    # ------------------------------------------------------------------ holder records
    def _record(self) -> bytes:
        return json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                           "command": self.what,
                           "since": time.strftime("%Y-%m-%dT%H:%M:%S")}).encode()

    @staticmethod
    def _parse(raw: bytes) -> dict | None:
        try:
            doc = json.loads(raw.decode())
            return doc if isinstance(doc, dict) and isinstance(doc.get("pid"), int) else None
        except (UnicodeDecodeError, json.JSONDecodeError):
            return None

    def _read_fd(self, fd: int, wait: float = 0.0) -> dict | None:
        """The record in the open lock file; waits up to ``wait`` s for a holder still
        writing it."""
        deadline = time.monotonic() + wait
        while True:
            holder = self._parse(os.pread(fd, 4096, 0))
            if holder is not None or time.monotonic() >= deadline:
                return holder
            time.sleep(0.05)

    def _held_elsewhere(self, holder: dict | None) -> bool:
        """Whether the recorded holder may still be writing (another host counts as alive)."""
        if holder is None:
            return False
        if holder.get("host") not in (None, socket.gethostname()):
            return True
        return _alive(int(holder["pid"]))

    def _busy(self, holder: dict | None) -> NerfLocBenchError:
        if holder is None:
            who = "another process"
        else:
            host = holder.get("host")
            on = f" on {host}" if host and host != socket.gethostname() else ""
            who = f"{holder.get('command') or 'another writer'} (pid {holder['pid']}{on})"
        return NerfLocBenchError(f"{self.folder} is in use by {who}; wait for it to finish or "
                                 f"choose another --out (if no such process runs, remove "
                                 f"{self.path})")

    # ------------------------------------------------------------------ acquire / release
    def _make_folder(self) -> None:
        missing = [p for p in (self.folder, *self.folder.parents) if not p.exists()]
        self.folder.mkdir(parents=True, exist_ok=True)
        self._made = missing  # deepest first

    def _same_file(self, fd: int) -> bool:
        try:
            a, b = os.fstat(fd), os.stat(self.path)
        except FileNotFoundError:
            return False
        return (a.st_dev, a.st_ino) == (b.st_dev, b.st_ino)

    def acquire(self) -> "FolderLock":
        if self._fd is not None:
            raise NerfLocBenchError(f"{self.folder}: this lock is already held")
        self._make_folder()
        try:
            for _ in range(100):
                fd = self._try_once()
                if fd is not None:
                    self._fd = fd
                    return self
                time.sleep(0.01)
            raise NerfLocBenchError(f"{self.folder}: could not take {self.path} (it keeps "
                                    f"changing); retry")
        except BaseException:
            self._remove_made()
            raise

    def _try_once(self) -> int | None:
        """The fd of the lock file, now ours; None to try again; raises when held."""
        if fcntl is None:
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                holder = self._parse(self.path.read_bytes()) if self.path.exists() else None
                if self._held_elsewhere(holder):
                    raise self._busy(holder) from None
                self.path.unlink(missing_ok=True)  # stale: its holder is gone
                return None
        else:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:  # held: a live process has it
                holder = self._read_fd(fd, wait=1.0)
                os.close(fd)
                raise self._busy(holder) from None
            if not self._same_file(fd):  # released (unlinked) meanwhile: take the new one
                os.close(fd)
                return None
            holder = self._read_fd(fd)
            if holder is not None and holder["pid"] != os.getpid() and \
                    self._held_elsewhere(holder):
                os.close(fd)  # its holder may be one without flock (another host, NFS)
                raise self._busy(holder)
        os.ftruncate(fd, 0)
        os.write(fd, self._record())
        os.fsync(fd)
        return fd

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            if self._same_file(self._fd):
                self.path.unlink(missing_ok=True)  # while still holding the flock
        finally:
            os.close(self._fd)
            self._fd = None
            self._remove_made()

    def _remove_made(self) -> None:
        for p in self._made:
            try:
                p.rmdir()  # only when empty
            except OSError:
                break
        self._made = []

    def __enter__(self) -> "FolderLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def holds_folder_lock(folder_of: Callable[[dict], str | os.PathLike | None], what: str):
    """Decorator: run the function holding the :class:`FolderLock` of the folder that
    ``folder_of(arguments)`` names (``arguments``: the call's bound arguments by name; None:
    no lock, e.g. a non-main process of a distributed run)."""
    def wrap(fn):
        signature = inspect.signature(fn)

        @functools.wraps(fn)
        def locked(*args, **kwargs):
            bound = signature.bind(*args, **kwargs)
            bound.apply_defaults()
            folder = folder_of(bound.arguments)
            if folder is None:
                return fn(*args, **kwargs)
            with FolderLock(folder, what):
                return fn(*args, **kwargs)
        return locked
    return wrap
