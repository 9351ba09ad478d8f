"""Where a build's jobs run: in this process, in a pool of local processes, or on Ray.

:func:`run_jobs` yields ``(job, result)`` for every job as it finishes, ``result`` a function
that returns the job's value or raises its exception, so that the caller records every outcome
the same way whichever executor ran it. A job function must be importable by name (its module
and name travel to the worker processes, not its code).
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Callable, Iterator, Sequence

from ..errors import NerfLocBenchError

__all__ = ["EXECUTORS", "run_jobs", "run_on_ray"]

#: The executors :func:`run_jobs` knows.
EXECUTORS = ("local", "ray")


def run_jobs(fn: Callable, jobs: Sequence, executor: str = "local", workers: int = 1
             ) -> Iterator[tuple]:
    """Yield ``(job, result)`` for each of ``jobs``, ``result()`` being ``fn(job)``'s value.

    ``executor="local"`` with ``workers`` <= 1: in this process, in order, each job run when
    its ``result()`` is called; with more: a pool of ``workers`` local processes, in the order
    jobs finish (leaving the loop early waits for the running ones). ``executor="ray"``:
    :func:`run_on_ray`.
    """
    if executor not in EXECUTORS:
        raise NerfLocBenchError(f"unknown executor {executor!r}; choose local or ray")
    if executor == "ray":
        yield from run_on_ray(fn, jobs, workers)
    elif workers <= 1:
        for job in jobs:
            yield job, (lambda job=job: fn(job))
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = {pool.submit(fn, job): job for job in jobs}
            for fut in as_completed(futures):
                yield futures[fut], fut.result


def run_on_ray(fn: Callable, jobs: Sequence, workers: int) -> Iterator[tuple]:
    """Yield (job, result-thunk) as Ray tasks of ``fn(job)`` finish (one task, one CPU, per
    job), on the cluster ``RAY_ADDRESS`` names, else a local instance with ``workers`` CPUs
    (started and shut down here)."""
    try:
        import ray
    except ImportError:
        raise NerfLocBenchError("--executor ray needs Ray: pip install 'nerflocbench[ray]'") from None
    started = False
    if not ray.is_initialized():
        address = os.environ.get("RAY_ADDRESS")
        ray.init(address=address, num_cpus=None if address else max(1, workers),
                 include_dashboard=False, log_to_driver=False)
        started = True
    try:
        remote = ray.remote(num_cpus=1)(fn)
        pending = {remote.remote(job): job for job in jobs}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            ref = done[0]
            job = pending.pop(ref)

            def result(ref=ref):
                try:
                    return ray.get(ref)
                except ray.exceptions.RayTaskError as exc:
                    raise exc.as_instanceof_cause() from None
            yield job, result
    finally:
        if started:
            ray.shutdown()
