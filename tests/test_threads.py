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
    old = torch.get_num_threads()
    yield
    torch.set_num_threads(old)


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
    import nerflocbench.evaluation.ablate as ablate_mod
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
