"""Busy-looping processes for the benchmarks' ``--busy N`` (a machine shared with other jobs).

``with running(n): ...`` keeps ``n`` ``python -c "while True: pass"`` processes running for
the block (one per CPU to load); :func:`start` and :func:`stop` do the same in two steps.
"""

from __future__ import annotations

import contextlib
import subprocess
import sys


def start(count: int) -> list[subprocess.Popen]:
    """``count`` busy-looping Python processes."""
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"],
                             stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL) for _ in range(count)]


def stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        p.kill()
    for p in procs:
        p.wait()


@contextlib.contextmanager
def running(count: int):
    procs = start(count)
    try:
        yield procs
    finally:
        stop(procs)
