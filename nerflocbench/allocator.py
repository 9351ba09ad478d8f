"""glibc malloc settings that keep freed memory for reuse (:func:`keep_freed_memory`).

A NeRF fit allocates and frees tensors of 1-20 MB at every iteration (the samples of a batch
of rays, their 8 grid corners, the gradients), a training step a few of 1-4 MB. glibc serves
blocks above its mmap threshold with fresh ``mmap`` pages and gives freed memory at the top
of the heap back to the kernel (its trim threshold), so every such tensor is zero-filled page
by page anew. With a fixed mmap threshold of :data:`MMAP_THRESHOLD` (glibc's largest) and a
trim threshold of :data:`TRIM_THRESHOLD`, freed blocks are reused instead, which saves the
zero-filling (``benchmarks/fit_speed.py`` times a fit with and without; its figures:
docs/MEASUREMENTS.md, "Measurements behind the defaults"). Where memory comes from changes no
number a fit or a training computes (the benchmark checks the fitted fields' hashes). The
price: a process keeps the memory of its peak instead of giving what it freed back.

Only glibc has these settings; elsewhere (macOS, musl) nothing is done. A process that set
``MALLOC_MMAP_THRESHOLD_``, ``MALLOC_TRIM_THRESHOLD_`` or ``MALLOC_TOP_PAD_`` itself keeps its
own, and ``NERFLOCBENCH_MALLOC=system`` keeps glibc's defaults.
"""

from __future__ import annotations

import ctypes
import os

#: mallopt parameters (glibc's malloc.h).
M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_THRESHOLD = -1, -2, -3
#: Blocks up to this size come from the heap (glibc's maximum on 64-bit systems).
MMAP_THRESHOLD = 32 << 20
#: Free memory at the heap's top is given back only beyond this much.
TRIM_THRESHOLD = 1 << 30
#: Extra memory asked of the kernel each time the heap grows.
TOP_PAD = 64 << 20
#: The environment variables that glibc reads for the same settings.
GLIBC_ENV = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "MALLOC_TOP_PAD_")
#: ``NERFLOCBENCH_MALLOC=system`` leaves glibc's defaults.
ENV_VAR = "NERFLOCBENCH_MALLOC"

_applied: bool | None = None


def is_glibc() -> bool:
    """Whether this process runs on glibc (its C library answers ``CS_GNU_LIBC_VERSION``)."""
    try:
        return os.confstr("CS_GNU_LIBC_VERSION").startswith("glibc")
    except (AttributeError, ValueError, OSError):
        return False


def keep_freed_memory() -> bool:
    """Apply the settings of the module docstring to this process, once; returns whether they
    are in force. Idempotent and cheap: every entry point that fits or trains calls it."""
    global _applied
    if _applied is not None:
        return _applied
    _applied = False
    if os.environ.get(ENV_VAR, "").strip().lower() == "system" or \
            any(v in os.environ for v in GLIBC_ENV):
        return False
    if not is_glibc():
        return False
    try:
        libc = ctypes.CDLL(None)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    _applied = all(mallopt(param, value) == 1 for param, value in (
        (M_MMAP_THRESHOLD, MMAP_THRESHOLD), (M_TRIM_THRESHOLD, TRIM_THRESHOLD),
        (M_TOP_PAD, TOP_PAD)))
    return _applied
