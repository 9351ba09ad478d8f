"""The thread policy (issue 14): affinity-based default, OMP_NUM_THREADS, --threads, and
one-line errors for invalid counts. Policy logic only, no timings."""

import os

import pytest
import torch
from click.testing import CliRunner

from nerflocbench import threads as th
from nerflocbench.cli import main
from nerflocbench.errors import NerfLocBenchError

COMPUTE_COMMANDS = ["build", "fit", "train-model", "score", "ablate", "track", "demo"]


@pytest.fixture
def keep_torch_threads():
    old, applied = torch.get_num_threads(), th._applied
    yield
    torch.set_num_threads(old)
    th._applied = applied          # what apply_threads recorded for the kernels


# --------------------------------------------------------------------------------------------
# which CPUs the process may use
# --------------------------------------------------------------------------------------------
def test_usable_cpus_follows_the_affinity_mask(monkeypatch):
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 3, 5}, raising=False)
    monkeypatch.setattr(os, "cpu_count", lambda: 64)
    assert th.usable_cpus() == 3


def test_usable_cpus_without_affinity_uses_cpu_count(monkeypatch):
    monkeypatch.delattr(os, "sched_getaffinity", raising=False)
    monkeypatch.setattr(os, "cpu_count", lambda: 6)
    assert th.usable_cpus() == 6
    monkeypatch.setattr(os, "cpu_count", lambda: None)  # undeterminable
    assert th.usable_cpus() == 1


@pytest.mark.parametrize("cpus, workers, expected", [
    (1, 1, 1), (2, 1, 1), (3, 1, 1), (4, 1, 2), (16, 1, 8), (96, 1, th.DEFAULT_CAP),
    (16, 4, 2), (16, 3, 2), (2, 4, 1), (8, 8, 1),
])
def test_default_threads(cpus, workers, expected):
    assert th.default_threads(cpus, workers) == expected


def test_default_uses_the_affinity(monkeypatch):
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(8)), raising=False)
    assert th.resolve_threads(env={}) == (4, "default")
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0}, raising=False)
    assert th.resolve_threads(env={}) == (1, "default")


# --------------------------------------------------------------------------------------------
# precedence: --threads, then OMP_NUM_THREADS, then the default
# --------------------------------------------------------------------------------------------
def test_explicit_wins_over_env_and_default():
    assert th.resolve_threads(3, env={"OMP_NUM_THREADS": "2"}, cpus=16) == (3, "--threads")


def test_env_wins_over_default():
    assert th.resolve_threads(env={"OMP_NUM_THREADS": "6"}, cpus=2) == (6, "OMP_NUM_THREADS")
    assert th.resolve_threads(env={"OMP_NUM_THREADS": " 4,2 "}, cpus=2) == (4, "OMP_NUM_THREADS")


def test_empty_env_is_unset():
    assert th.resolve_threads(env={"OMP_NUM_THREADS": " "}, cpus=4) == (2, "default")
    assert th.env_threads({}) is None


def test_workers_share_the_default():
    assert th.resolve_threads(env={}, cpus=16, workers=4) == (2, "default")
    assert th.resolve_threads(5, env={}, cpus=16, workers=4) == (5, "--threads")


# --------------------------------------------------------------------------------------------
# invalid counts: one line naming where the value came from
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("value", ["abc", "", "0", "-1", "2.5", "1e3", "4,", 0, -3, 2.0, True,
                                   th.MAX_THREADS + 1, 10 ** 30, None])
def test_invalid_explicit_counts(value):
    with pytest.raises(NerfLocBenchError) as info:
        th.parse_threads(value)
    msg = str(info.value)
    assert msg.startswith("--threads: ") and "\n" not in msg


@pytest.mark.parametrize("value", ["abc", "0", "-2", "1.5", ",4", "99999999999999999999"])
def test_invalid_env_counts(value):
    with pytest.raises(NerfLocBenchError, match=r"^OMP_NUM_THREADS: "):
        th.resolve_threads(env={"OMP_NUM_THREADS": value})


def test_valid_counts():
    assert th.parse_threads("7") == 7
    assert th.parse_threads(th.MAX_THREADS) == th.MAX_THREADS
    assert th.parse_threads(" 2 ") == 2


# --------------------------------------------------------------------------------------------
# applying it
# --------------------------------------------------------------------------------------------
def test_apply_sets_torch_threads(keep_torch_threads, monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert th.apply_threads(2) == 2 and torch.get_num_threads() == 2
    assert th.apply_threads() == 1 and torch.get_num_threads() == 1
    monkeypatch.delenv("OMP_NUM_THREADS")
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2, 3}, raising=False)
    assert th.apply_threads() == 2 and torch.get_num_threads() == 2


# --------------------------------------------------------------------------------------------
# the command line
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("command", COMPUTE_COMMANDS)
def test_every_compute_command_has_threads(command):
    params = {p.name: p for p in main.commands[command].params}
    assert "threads" in params
    assert params["threads"].opts == ["--threads"]
    assert params["threads"].default is None  # None: the policy decides


def test_cli_applies_threads_before_work(keep_torch_threads, monkeypatch, tmp_path):
    import nerflocbench.apps.ablate as ablate_mod
    seen = []

    def fake_run_ablation(*args, **kwargs):
        seen.append(torch.get_num_threads())
        return {"table": "", "paths": {"md": "a.md", "csv": "a.csv"}, "failed": []}

    monkeypatch.setattr(ablate_mod, "run_ablation", fake_run_ablation)
    torch.set_num_threads(1)
    r = CliRunner().invoke(main, ["ablate", "--bench", str(tmp_path), "--threads", "2"])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(main, ["ablate", "--bench", str(tmp_path)],
                           env={"OMP_NUM_THREADS": "1"})
    assert r.exit_code == 0, r.output
    assert seen == [2, 1]


def test_cli_invalid_threads_are_one_line(tmp_path):
    r = CliRunner().invoke(main, ["ablate", "--bench", str(tmp_path), "--threads", "5000"])
    assert r.exit_code == 1
    assert r.output.strip() == (f"Error: --threads: the thread count must be 1 to "
                                f"{th.MAX_THREADS}, got 5000")
    r = CliRunner().invoke(main, ["ablate", "--bench", str(tmp_path), "--threads", "0"])
    assert r.exit_code == 2  # click's own range check: a usage error
    r = CliRunner().invoke(main, ["ablate", "--bench", str(tmp_path)],
                           env={"OMP_NUM_THREADS": "lots"})
    assert r.exit_code == 1
    assert r.output.strip() == ("Error: OMP_NUM_THREADS: expected a whole number of threads, "
                                "got 'lots'")


# --------------------------------------------------------------------------------------------
# kernels called from Python (issue 28): one torch / BLAS thread a call, chunks on threads
# --------------------------------------------------------------------------------------------
def test_kernel_threads_precedence(monkeypatch):
    monkeypatch.setattr(th, "_applied", None)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(8)), raising=False)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert th.kernel_threads() == 4                        # the default: half the CPUs
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    assert th.kernel_threads() == 3
    monkeypatch.setattr(th, "_applied", 2)                 # a command's --threads
    assert th.kernel_threads() == 2
    assert th.kernel_threads(5) == 5
    with pytest.raises(NerfLocBenchError, match="--threads"):
        th.kernel_threads(0)


def test_apply_threads_is_what_kernels_use(keep_torch_threads, monkeypatch):
    monkeypatch.setattr(th, "_applied", None)
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    th.apply_threads(2)
    assert th.kernel_threads() == 2


def _blas_counts():
    return [get() for get, _ in th._blas_controls()]


def test_one_thread_kernels_sets_and_restores(keep_torch_threads):
    import numpy  # noqa: F401 - its OpenBLAS is what the BLAS part controls
    torch.set_num_threads(2)
    blas_before = _blas_counts()
    with th.one_thread_kernels():
        assert torch.get_num_threads() == 1
        assert all(n == 1 for n in _blas_counts())
        with th.one_thread_kernels():                      # nested
            assert torch.get_num_threads() == 1
        assert torch.get_num_threads() == 1 and all(n == 1 for n in _blas_counts())
    assert torch.get_num_threads() == 2 and _blas_counts() == blas_before
    with pytest.raises(RuntimeError, match="boom"):
        with th.one_thread_kernels():
            raise RuntimeError("boom")
    assert torch.get_num_threads() == 2 and _blas_counts() == blas_before


def test_numpy_openblas_is_found_on_linux():
    import sys

    import numpy
    if not sys.platform.startswith("linux") or "openblas" not in str(
            numpy.show_config(mode="dicts")).lower():
        pytest.skip("numpy without OpenBLAS, or no /proc/self/maps")
    assert th._blas_controls()


def test_kernel_wraps_with_the_policy(keep_torch_threads):
    def f(x, y=1):
        """doc"""
        return torch.get_num_threads(), x + y

    g = th.kernel(f, module="somewhere")
    torch.set_num_threads(2)
    assert g(1, y=2) == (1, 3) and torch.get_num_threads() == 2
    assert g.__doc__ == "doc" and g.__wrapped__ is f and g.__module__ == "somewhere"


def test_map_threads_order_errors_and_one_torch_thread_each(keep_torch_threads):
    import time
    torch.set_num_threads(2)

    def slow_square(k):
        time.sleep(0.002 * (k % 3))                      # finish out of order
        return k * k, torch.get_num_threads()

    for n in (1, 2, 3):
        out = list(th.map_threads(slow_square, range(11), n))
        assert [v for v, _ in out] == [k * k for k in range(11)]
        if n > 1:
            assert {t for _, t in out} == {1}            # workers: one torch thread each
    assert torch.get_num_threads() == 2
    assert list(th.map_threads(slow_square, [], 2)) == []
    assert [v for v, _ in th.map_threads(slow_square, [4], 2)] == [16]

    def fails(k):
        if k == 5:
            raise ValueError("item 5")
        return k
    with pytest.raises(ValueError, match="item 5"):
        list(th.map_threads(fails, range(9), 2))
    with pytest.raises(NerfLocBenchError):
        list(th.map_threads(fails, range(3), 0))


def test_map_threads_reads_ahead_a_bounded_window():
    taken = []

    def items():
        k = 0
        while True:                       # endless: materialising it would never return
            taken.append(k)
            yield k
            k += 1

    it = th.map_threads(lambda k: k + 1, items(), 2)
    assert [next(it) for _ in range(3)] == [1, 2, 3]
    it.close()
    assert len(taken) <= 3 + 2 * 2 + 1


def test_geometry_exports_run_under_the_policy(keep_torch_threads, monkeypatch):
    import numpy as np

    import nerflocbench.geometry as g
    from nerflocbench.geometry import boxes

    seen = []
    real = boxes.box_axes
    monkeypatch.setattr(boxes, "box_axes", lambda c: (seen.append(torch.get_num_threads()),
                                                       real(c))[1])
    torch.set_num_threads(2)
    kp = g.corners_from_box(np.eye(3), np.zeros(3), np.ones(3))
    assert abs(float(g.box_volume(kp)) - 1.0) < 1e-12
    assert seen == [1] and torch.get_num_threads() == 2
    for name in g.__all__:
        f = getattr(g, name)
        if callable(f) and name != "is_torch":
            assert hasattr(f, "__wrapped__"), name
