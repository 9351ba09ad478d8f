"""How many torch intra-op threads a command uses, and applying that count.

The order of precedence, first that applies wins:

1. an explicit count (``--threads N`` on the command line, ``threads=`` in the API);
2. ``OMP_NUM_THREADS`` from the environment (its first entry when it is a list such as
   ``4,2``);
3. the default, :func:`default_threads`, picked from the CPUs this process may run on
   (``os.sched_getaffinity(0)`` where the platform has it, else ``os.cpu_count()``).

Why the default is not "one thread per CPU" (torch's own default): the toolkit runs on shared
machines, and there a second torch thread costs far more than it gains: OpenMP threads spin
and wait for each other at every operation while another process holds their CPU
(``benchmarks/threads.py`` times 1 against 2 threads, as the machine is and with one busy
process per CPU; its figures are in the README, "Measurements behind the defaults"). So the
default leaves room for others: ``DEFAULT_FRACTION`` of the usable CPUs, at least 1 and at most
``DEFAULT_CAP`` (1 thread on a 2-CPU machine). On a machine you have to yourself, ``--threads`` (or
``OMP_NUM_THREADS``) asks for more.

Invalid counts (not an integer, below 1, above :data:`MAX_THREADS`) raise
:class:`~nerflocbench.errors.NerfLocBenchError`, which the command line prints as one line.

Kernels called from Python (issue 28). A user who calls ``nerflocbench.geometry.iou_3d`` (or
any other function :mod:`nerflocbench.geometry` exports) from a script never went through
``--threads``: torch then runs its own default, one spin-waiting OpenMP thread per CPU, and
numpy's OpenBLAS the same for its matrix products, so one busy process on a 2-core machine
made every operation wait for the thread that lost its CPU. Such a kernel now runs under
:func:`one_thread_kernels` (one torch intra-op thread and one BLAS thread for the call,
restored after: nothing spins waiting for a descheduled partner), and the batched exact IoU
spreads its chunks over :func:`kernel_threads` Python threads with :func:`map_threads`
(each chunk on one thread, taken from a queue: a thread that loses its CPU only takes fewer
chunks, the others never wait for it). Every chunk is computed by one thread whatever the
count, so the results are the same bit for bit for any count.
"""

from __future__ import annotations

import ctypes
import functools
import os
import threading
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping

from .errors import NerfLocBenchError

#: The environment variable honoured when no explicit count is given.
ENV_VAR = "OMP_NUM_THREADS"
#: Largest count accepted (torch takes a C int; far beyond any machine's CPUs).
MAX_THREADS = 1024
#: The default uses this fraction of the usable CPUs (rounded down, at least one) ...
DEFAULT_FRACTION = 0.5
#: ... and never more than this many threads (a choice, not a measurement: a bound on what
#: one command takes from a shared machine).
DEFAULT_CAP = 8


def usable_cpus() -> int:
    """The number of CPUs this process may run on (its affinity mask where the platform
    reports one, else all of them; at least 1)."""
    getaffinity = getattr(os, "sched_getaffinity", None)
    if getaffinity is not None:
        try:
            return max(1, len(getaffinity(0)))
        except OSError:  # pragma: no cover - platform refuses; fall back to the count
            pass
    return max(1, os.cpu_count() or 1)


def default_threads(cpus: int | None = None, workers: int = 1) -> int:
    """The default thread count for each of ``workers`` processes sharing ``cpus`` CPUs
    (default: :func:`usable_cpus`)."""
    cpus = usable_cpus() if cpus is None else cpus
    per_worker = max(1, cpus // max(1, workers))
    return max(1, min(DEFAULT_CAP, int(per_worker * DEFAULT_FRACTION)))


def parse_threads(value, source: str = "--threads") -> int:
    """``value`` as a thread count; a :class:`NerfLocBenchError` naming ``source`` when it is
    not an integer in ``1..MAX_THREADS``."""
    text = str(value).strip()
    if source == ENV_VAR and "," in text:  # OpenMP's nested list: the outermost level
        text = text.split(",", 1)[0].strip()
    try:
        if isinstance(value, bool):
            raise ValueError
        n = value if isinstance(value, int) else int(text)
    except (TypeError, ValueError):
        raise NerfLocBenchError(f"{source}: expected a whole number of threads, got "
                                f"{value!r}") from None
    if not 1 <= n <= MAX_THREADS:
        raise NerfLocBenchError(f"{source}: the thread count must be 1 to {MAX_THREADS}, "
                                f"got {n}")
    return n


def resolve_threads(threads=None, *, env: Mapping[str, str] | None = None,
                    cpus: int | None = None, workers: int = 1) -> tuple[int, str]:
    """``(count, where it came from)``: ``"--threads"``, ``"OMP_NUM_THREADS"`` or
    ``"default"``. ``env`` defaults to ``os.environ``; an empty ``OMP_NUM_THREADS`` counts as
    unset."""
    if threads is not None:
        return parse_threads(threads, "--threads"), "--threads"
    n = env_threads(env)
    if n is not None:
        return n, ENV_VAR
    return default_threads(cpus, workers), "default"


def env_threads(env: Mapping[str, str] | None = None) -> int | None:
    """The count ``OMP_NUM_THREADS`` asks for (None: unset or empty); a
    :class:`NerfLocBenchError` when it is invalid. ``env`` defaults to ``os.environ``."""
    value = (os.environ if env is None else env).get(ENV_VAR, "")
    return parse_threads(value, ENV_VAR) if value.strip() else None


def apply_threads(threads=None, *, workers: int = 1) -> int:
    """Resolve the count (see :func:`resolve_threads`), give it to ``torch.set_num_threads``
    and return it."""
    global _applied
    n, _ = resolve_threads(threads, workers=workers)
    import torch
    if torch.get_num_threads() != n:
        torch.set_num_threads(n)
    _applied = n
    return n


# --------------------------------------------------------------------------------------------
# kernels called from Python: one torch / BLAS thread a call, chunks on Python threads
# --------------------------------------------------------------------------------------------
_applied: int | None = None     # the count apply_threads last applied (a command's --threads)


def kernel_threads(threads=None) -> int:
    """How many Python threads a batched kernel of the API spreads its chunks over.

    First that applies: ``threads`` (validated as ``--threads``); the count
    :func:`apply_threads` applied in this process (a command's ``--threads``); then
    ``OMP_NUM_THREADS`` and :func:`default_threads`, as :func:`resolve_threads`."""
    if threads is None and _applied is not None:
        return _applied
    return resolve_threads(threads)[0]


_BLAS_LOCK = threading.Lock()
_blas_depth = 0                 # calls inside one_thread_kernels, all threads together
_blas_saved: list[int] = []     # the BLAS counts the first of them found
_blas_found: list | None = None  # (get, set) per OpenBLAS library loaded, found once


def _blas_controls() -> list:
    """``(get_num_threads, set_num_threads)`` ctypes functions of each OpenBLAS library loaded
    in this process (numpy's ``scipy_openblas`` among them), found once from
    ``/proc/self/maps``; empty where the platform has no such file or no OpenBLAS is loaded
    (then BLAS threads are left as they are)."""
    global _blas_found
    if _blas_found is not None:
        return _blas_found
    found = []
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as f:
            paths = sorted({line.split(None, 5)[5].strip() for line in f
                            if line.count(" ") >= 5 and "openblas" in line.lower()})
    except OSError:
        paths = []
    for path in paths:
        if ".so" not in os.path.basename(path):
            continue
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for prefix in ("scipy_openblas_", "openblas_"):
            for suffix in ("64_", ""):
                get = getattr(lib, f"{prefix}get_num_threads{suffix}", None)
                put = getattr(lib, f"{prefix}set_num_threads{suffix}", None)
                if get is not None and put is not None:
                    get.restype, get.argtypes = ctypes.c_int, []
                    put.restype, put.argtypes = None, [ctypes.c_int]
                    found.append((get, put))
                    break
            else:
                continue
            break
    _blas_found = found
    return found


@functools.lru_cache(maxsize=None)
def _torch():
    """The torch module, imported on first use (the policy itself imports without it)."""
    import torch
    return torch


class one_thread_kernels:  # noqa: N801 - used as a context manager, like a function
    """Run the block with one torch intra-op thread (in the calling thread) and one BLAS thread
    (OpenBLAS: process-wide), restoring both after, also on an exception.

    Why: torch's OpenMP threads and OpenBLAS's threads spin-wait for each other at every
    operation, so when another process holds one of their CPUs each operation waits for the
    thread that lost it. Nested and concurrent blocks are fine: torch's count is saved and
    restored per thread, the BLAS count by the first block to enter and the last to leave.
    A class rather than a generator: it wraps every call of the geometry API, so it is kept
    cheap (a few microseconds)."""

    __slots__ = ("_before",)

    def __enter__(self):
        global _blas_depth
        torch = _torch()
        self._before = torch.get_num_threads()
        with _BLAS_LOCK:
            if _blas_depth == 0:
                controls = _blas_controls()
                _blas_saved[:] = [get() for get, _ in controls]
                for (_, put), n in zip(controls, _blas_saved):
                    if n != 1:
                        put(1)
            _blas_depth += 1
        if self._before != 1:
            torch.set_num_threads(1)
        return self

    def __exit__(self, *exc):
        global _blas_depth
        torch = _torch()
        if torch.get_num_threads() != self._before:
            torch.set_num_threads(self._before)
        with _BLAS_LOCK:
            _blas_depth -= 1
            if _blas_depth == 0:
                for (_, put), n in zip(_blas_found or [], _blas_saved):
                    if n != 1:
                        put(n)
        return False


def kernel(fn: Callable, module: str | None = None) -> Callable:
    """``fn`` run under :func:`one_thread_kernels` (the same arguments, result and
    docstring); ``module`` names the module the wrapper is published in (so that pickle finds
    it there)."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with one_thread_kernels():
            return fn(*args, **kwargs)
    if module is not None:
        wrapper.__module__ = module
    return wrapper


def map_threads(fn: Callable, items: Iterable, threads: int = 1) -> Iterator:
    """``fn(item)`` for each item, in order, computed on ``threads`` Python threads.

    With one thread (or at most one item) everything runs in the calling thread. Otherwise
    each worker runs :func:`one_thread_kernels` and takes the next item from the queue when it
    is done (no fixed share per thread, so a thread that loses its CPU to another process just
    does fewer items); at most ``2 * threads`` items are taken from ``items`` ahead of the
    results handed back, so a lazy iterable is never materialised at once. An exception of
    ``fn`` is raised in the caller."""
    from concurrent.futures import ThreadPoolExecutor

    threads = parse_threads(threads, "threads")
    it = iter(items)
    if threads == 1:
        yield from map(fn, it)
        return
    first = next(it, _END)
    second = next(it, _END) if first is not _END else _END
    if second is _END:
        if first is not _END:
            yield fn(first)
        return

    def work(item):
        with one_thread_kernels():
            return fn(item)

    with ThreadPoolExecutor(max_workers=threads) as pool:
        pending = deque(pool.submit(work, x) for x in (first, second))
        for x in it:
            pending.append(pool.submit(work, x))
            if len(pending) >= 2 * threads:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()


_END = object()
