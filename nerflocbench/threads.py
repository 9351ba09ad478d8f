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
"""

from __future__ import annotations

import os
from collections.abc import Mapping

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
    n, _ = resolve_threads(threads, workers=workers)
    import torch
    if torch.get_num_threads() != n:
        torch.set_num_threads(n)
    return n
