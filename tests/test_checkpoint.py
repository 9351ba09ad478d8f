"""Checkpoints: one file read once (``Checkpoint``), ``score --checkpoint`` reading it once, the
trainer's outputs written atomically."""

import json
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner

import nerflocbench.atomic as atomic
from nerflocbench.errors import NerfLocBenchError
from nerflocbench.cli import main
from nerflocbench.evaluation.scoring import predict_split
from nerflocbench.training.checkpoint import Checkpoint
from nerflocbench.training.config import TrainConfig
from nerflocbench.training.trainer import train
from conftest import benchmark_module
from fixtures.fake_bench import make_fake_bench

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    return make_fake_bench(tmp_path_factory.mktemp("bench"), clips=3, views=3,
                           splits=["train", "val", "test-scenes"], seed=5)


@pytest.fixture(scope="module")
def run(bench, tmp_path_factory):
    """A one-epoch tiny run, and the files renamed into place during it (``os.replace`` as
    nerflocbench.atomic calls it: (temporary, output))."""
    out = tmp_path_factory.mktemp("run")
    renamed = []
    real = atomic.os.replace

    def recording(src, dst):
        renamed.append((str(src), str(dst)))
        return real(src, dst)

    atomic.os.replace = recording
    try:
        train(TrainConfig(bench=str(bench), out=str(out), preset="tiny", epochs=1,
                          progress=False), log=lambda *_: None)
    finally:
        atomic.os.replace = real
    return out, renamed


def test_the_trainer_writes_every_output_atomically(run):
    out, renamed = run
    names = {dst.rsplit("/", 1)[-1] for src, dst in renamed
             if src.endswith(".tmp") or src.rsplit("/", 1)[0].endswith(".tmp")}
    assert {"config.json", "metrics.jsonl", "last.pt"} <= names, names
    assert len((out / "metrics.jsonl").read_text().splitlines()) == 1
    assert not list(out.glob("*.tmp"))


def test_score_reads_the_checkpoint_once(run, bench, tmp_path, torch_loads):
    out, _ = run
    calls = torch_loads
    res = CliRunner().invoke(main, ["score", "--checkpoint", str(out / "last.pt"), "--bench",
                                    str(bench), "--out", str(tmp_path / "s"), "--device", "cpu",
                                    "--no-figures"])
    assert res.exit_code == 0, res.output
    assert calls == [(str(out / "last.pt"), True)], calls
    metrics = json.loads((tmp_path / "s" / "metrics.json").read_text())
    assert metrics["method"] == "nerfloc" and metrics["num_views"] > 0


def test_a_resume_reads_last_pt_once(run, bench, tmp_path, torch_loads):
    # the command line's check of last.pt and the trainer's resume: one read, under the lock
    import shutil
    out, _ = run
    resumed = tmp_path / "resumed"
    shutil.copytree(out, resumed)
    calls = torch_loads
    res = CliRunner().invoke(main, ["train-model", "--bench", str(bench), "--preset", "tiny",
                                    "--epochs", "2", "--resume", "--device", "cpu",
                                    "--out", str(resumed)])
    assert res.exit_code == 0, res.output
    assert calls == [(str(resumed / "last.pt"), True)], calls
    assert Checkpoint.load(resumed / "last.pt").epoch == 2


def test_a_demo_job_reads_an_unfinished_last_pt_once(bench, tmp_path, torch_loads):
    # the demo's finished check, its resume and (without best.pt) its score: one read
    from nerflocbench.demo import _train_and_score
    out = tmp_path / "job"
    train(TrainConfig(bench=str(bench), out=str(out), preset="tiny", epochs=2, stop_after=1,
                      progress=False, device="cpu"), log=lambda *_: None)
    _train_and_score(bench, str(out), "nerfloc", seed=0, device="cpu", epochs=2, threads=None)
    calls = [path for path, _ in torch_loads]
    assert calls.count(str(out / "last.pt")) == 1, calls
    assert Checkpoint.load(out / "last.pt").epoch == 2
    assert (out / "metrics.json").is_file()


def test_a_demo_job_refuses_a_finished_run_of_another_configuration(bench, tmp_path):
    # a run left by an older toolkit (here: 4 crop steps, the tiny NeRF-Loc's before val
    # chose 3) must not enter the demo's leaderboard as if it were today's; today's is reused
    from nerflocbench.demo import _train_and_score
    old, same = tmp_path / "old", tmp_path / "same"
    train(TrainConfig(bench=str(bench), out=str(old), preset="tiny", epochs=1, progress=False,
                      device="cpu", model_overrides={"crop_steps": 4}), log=lambda *_: None)
    with pytest.raises(NerfLocBenchError, match=r"finished run of another configuration than "
                       r"this demo's: model\.crop_steps \(4 in the run, 3 asked\); remove"):
        _train_and_score(bench, str(old), "nerfloc", seed=0, device="cpu", epochs=1,
                         threads=None)
    assert not (old / "metrics.json").exists()
    # the benchmarks that reuse finished runs (their --out folders) check the same way
    generalisation = benchmark_module("generalisation")
    selection = benchmark_module("selection")
    with pytest.raises(NerfLocBenchError, match=r"trained with another configuration: "
                       r"model\.crop_steps \(4 in the run, 3 asked\)"):
        generalisation.ensure_trained(Path(bench), old, "nerfloc", 0, 1, "cpu")
    sel = {"method": "nerfloc", "epochs": 1, "seed": 0}
    with pytest.raises(SystemExit, match=r"another configuration than variant '3 steps': "
                       r"model\.crop_steps \(4 in the run, 3 asked\)"):
        selection.run_variant(str(bench), str(old), sel,
                              {"name": "3 steps", "model": {"crop_steps": 3}}, "cpu")
    assert not (old / "metrics.json").exists()
    train(TrainConfig(bench=str(bench), out=str(same), preset="tiny", epochs=1, progress=False,
                      device="cpu"), log=lambda *_: None)
    before = (same / "last.pt").read_bytes()
    _train_and_score(bench, str(same), "nerfloc", seed=0, device="cpu", epochs=1, threads=None)
    assert (same / "last.pt").read_bytes() == before and (same / "metrics.json").is_file()


def test_a_loaded_checkpoint_predicts_as_its_path(run, bench):
    out, _ = run
    ckpt = Checkpoint.load(out / "last.pt")
    assert ckpt.network is ckpt.network and not ckpt.network.training   # built once, eval
    assert ckpt.method == "nerfloc" and ckpt.epoch == 1 and ckpt.info["num_classes"] == 9
    by_object, state = predict_split(ckpt, bench, device="cpu")
    by_path, _ = predict_split(out / "last.pt", bench, device="cpu")
    assert state is ckpt.state
    assert by_object == by_path and by_object


def _with_other_methods_options(src, dst):
    """``src`` rewritten as a checkpoint from before runs stored only their method's options:
    its ``config["model"]`` with the tiny preset's options for every method and some of the
    baselines' own."""
    from nerflocbench.training.config import PRESETS
    state = torch.load(src, map_location="cpu", weights_only=True)
    state["config"]["model"] = {**PRESETS["tiny"].model, "num_points": 256,
                                "channels": [16, 32, 64], "vote_radius": 0.1,
                                **state["config"]["model"]}
    torch.save(state, dst)
    return state


def test_a_checkpoint_stores_only_its_methods_options(run):
    from nerflocbench.training.registry import METHOD_OPTIONS, RUN_OPTIONS
    out, _ = run
    stored = Checkpoint.load(out / "last.pt").config["model"]
    assert set(stored) <= METHOD_OPTIONS["nerfloc"] | set(RUN_OPTIONS)
    assert json.loads((out / "config.json").read_text())["config"]["model"] == stored


def test_an_old_checkpoint_with_every_methods_options_still_scores(run, bench, tmp_path):
    out, _ = run
    old = tmp_path / "old.pt"
    state = _with_other_methods_options(out / "last.pt", old)
    assert "num_points" in state["config"]["model"]
    loaded = Checkpoint.load(old)
    assert loaded.config["model"]["num_points"] == 256        # kept as stored, read by none
    views_old, _ = predict_split(loaded, bench, device="cpu")
    views_new, _ = predict_split(out / "last.pt", bench, device="cpu")
    assert views_old == views_new and views_old


def test_resuming_an_old_checkpoint_stores_only_its_methods_options(run, bench, tmp_path):
    import shutil
    out, _ = run
    resumed = tmp_path / "resumed"
    shutil.copytree(out, resumed)
    _with_other_methods_options(out / "last.pt", resumed / "last.pt")
    train(TrainConfig(bench=str(bench), out=str(resumed), preset="tiny", epochs=2,
                      resume=True, progress=False), log=lambda *_: None)
    ckpt = Checkpoint.load(resumed / "last.pt")
    assert ckpt.epoch == 2 and "num_points" not in ckpt.config["model"]
    assert ckpt.config["model"] == Checkpoint.load(out / "last.pt").config["model"]
