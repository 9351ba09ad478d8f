"""nerflocbench.dataset.executors: every job's outcome comes back as (job, result), whichever
executor ran it (the Ray executor is tested on a real build in tests/test_build.py)."""

import math

import pytest

from nerflocbench.dataset.executors import EXECUTORS, run_jobs
from nerflocbench.errors import NerfLocBenchError


def test_in_process_jobs_run_in_order_when_their_result_is_asked():
    calls = []

    def fn(job):
        calls.append(job)
        if job == "bad":
            raise ValueError("bad job")
        return job.upper()

    results = run_jobs(fn, ["a", "bad", "c"], "local", workers=1)
    job, result = next(results)
    assert job == "a" and calls == []             # nothing runs before its result is asked
    assert result() == "A" and calls == ["a"]
    job, result = next(results)
    with pytest.raises(ValueError, match="bad job"):
        result()
    assert [(j, r()) for j, r in results] == [("c", "C")]
    assert calls == ["a", "bad", "c"]


def test_a_process_pool_returns_every_outcome():
    # math.sqrt is importable by name, as a job function must be; -1.0 raises in the worker
    outcomes = {}
    for job, result in run_jobs(math.sqrt, [4.0, -1.0, 9.0], "local", workers=2):
        try:
            outcomes[job] = result()
        except ValueError:
            outcomes[job] = "ValueError"
    assert outcomes == {4.0: 2.0, 9.0: 3.0, -1.0: "ValueError"}


def test_an_unknown_executor_is_refused():
    assert EXECUTORS == ("local", "ray")
    with pytest.raises(NerfLocBenchError, match="unknown executor 'dask'; choose local or ray"):
        next(run_jobs(str, ["x"], "dask"))
