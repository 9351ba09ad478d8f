"""Trainer: schedule, checkpoints, exact resume, determinism, CLI, DDP, predictions, learning."""

import dataclasses
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from nerflocbench.cli import main
from nerflocbench.dataset.manifest import manifest_hash
from nerflocbench.dataset.schema import OBJECTRON_CLASSES
from nerflocbench.dataset.torch_dataset import NeRFLocDataset, collate_views
from nerflocbench.errors import NerfLocBenchError
from nerflocbench.geometry.boxes import box_from_corners, corners_from_box
from nerflocbench.evaluation.predictions import read_predictions, write_predictions
from nerflocbench.evaluation.validation import score_views, validation_callback
from nerflocbench.training import METHODS, TrainConfig, load_model, predict, register_method, train
from fixtures.fake_bench import make_fake_bench
from nerflocbench.training.config import PRESETS, TrainOptions, build_model
from nerflocbench.training.trainer import lr_at

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    return make_fake_bench(tmp_path_factory.mktemp("bench"), clips=3, views=5,
                           splits=["train", "train", "val"], seed=3)


def loader(bench, split="train", batch_size=4, **kw):
    ds = NeRFLocDataset(bench, split, **kw)
    return torch.utils.data.DataLoader(ds, batch_size=batch_size, collate_fn=collate_views)


def test_lr_schedule():
    tr = PRESETS["default"].train
    spe = 10
    assert lr_at(0, spe, tr) == pytest.approx(1e-6)
    assert lr_at(9 * spe, spe, tr) == pytest.approx(5e-4)
    assert lr_at(int(4.5 * spe), spe, tr) == pytest.approx(1e-6 + (5e-4 - 1e-6) / 2)
    mid = (9 + 500) / 2 * spe
    assert lr_at(int(mid), spe, tr) == pytest.approx(2.5e-4, rel=1e-3)
    assert lr_at(500 * spe, spe, tr) == pytest.approx(0.0, abs=1e-12)
    lrs = [lr_at(s, spe, tr) for s in range(9 * spe, 500 * spe, 97)]
    assert all(a >= b for a, b in zip(lrs, lrs[1:]))


def test_default_preset_is_the_papers():
    """The network and schedule the default preset builds are the paper's: d = 256, 4 encoder
    layers per stream, 4 decoder layers, J = 100 queries; AdamW 5e-4 after 9 warm-up epochs
    from 1e-6, cosine to 0 at epoch 500, batch 8."""
    from nerflocbench.training.config import build_model
    from nerflocbench.training.trainer import lr_at
    cfg = TrainConfig(bench="", preset="default").resolve()
    model = build_model(cfg, {"num_samples": 64, "height": 48, "width": 36, "num_classes": 9})
    assert tuple(model.queries.shape) == (100, 256) and len(model.decoder.layers) == 4
    assert set(model.encoders) == {"fine", "coarse"}
    assert all(len(e.layers) == 4 for e in model.encoders.values())
    tr, spe = TrainOptions.from_dict(cfg["train"]), 7
    assert lr_at(0, spe, tr) == 1e-6 and abs(lr_at(9 * spe, spe, tr) - 5e-4) < 1e-12
    assert lr_at(500 * spe, spe, tr) == 0.0 and tr.batch_size == 8


def _cfg(bench, out, **kw):
    base = dict(bench=str(bench), out=str(out), preset="tiny", epochs=4, progress=False,
                model_overrides={"dropout": 0.1},  # exercises the RNG state on resume
                train_overrides={"val_every": 2})
    base.update(kw)
    return TrainConfig(**base)


def test_checkpoint_and_exact_resume(bench, tmp_path):
    logs = []
    val = validation_callback()
    train(_cfg(bench, tmp_path / "a", stop_after=2), log=logs.append, score_val=val)
    state = torch.load(tmp_path / "a" / "last.pt", map_location="cpu", weights_only=True)
    assert state["epoch"] == 2 and state["manifest_hash"] == manifest_hash(bench)
    assert state["config"]["model"]["modality"] == "X"          # NeRF-Loc's default, the paper's
    assert state["config"]["train"]["epochs"] == 4
    assert not list((tmp_path / "a").glob("*.tmp"))             # no temporary left behind
    assert "val_loss" in state["history"][1] and "val_mAP" in state["history"][1]
    assert any("eta" in line for line in logs)
    with pytest.raises(NerfLocBenchError, match="--resume"):
        train(_cfg(bench, tmp_path / "a"))
    train(_cfg(bench, tmp_path / "a", resume=True), score_val=val)
    train(_cfg(bench, tmp_path / "b"), score_val=val)  # uninterrupted
    a = torch.load(tmp_path / "a" / "last.pt", weights_only=True)
    b = torch.load(tmp_path / "b" / "last.pt", weights_only=True)
    assert a["epoch"] == b["epoch"] == 4 and a["step"] == b["step"]
    for k in b["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    assert [h["loss"] for h in a["history"]] == [h["loss"] for h in b["history"]]
    assert (tmp_path / "b" / "predictions_val.json").is_file()
    # best.pt: the validation (epochs 2 and 4) with the highest mAP average, ties the earlier
    scored = [h for h in b["history"] if "val_average" in h]
    assert [h["epoch"] for h in scored] == [2, 4]
    best = max(scored, key=lambda h: (h["val_average"], -h["epoch"]))
    assert torch.load(tmp_path / "b" / "best.pt", weights_only=True)["epoch"] == best["epoch"]
    # another seed gives other weights (the determinism above is not a constant)
    train(_cfg(bench, tmp_path / "c", seed=1, epochs=1, stop_after=None))
    c = torch.load(tmp_path / "c" / "last.pt", weights_only=True)
    k0 = next(iter(c["model"]))
    assert not torch.equal(c["model"][k0], b["model"][k0])


def test_best_checkpoint_is_the_best_validation(bench, tmp_path):
    scripted = iter([0.1, 0.3, 0.2, 0.3, 0.05, 0.25])      # best: epoch 2 (a tie keeps it)
    calls = []

    def score_val(views, *, epoch, last, out):
        calls.append((epoch, last, len(views), sorted(views[0])))
        return {"val_average": next(scripted)}

    out = tmp_path / "best"
    res = train(_cfg(bench, out, epochs=6, train_overrides={"val_every": 1}), score_val=score_val)
    keys = ["boxes", "gt_categories", "gt_corners", "gt_ignore", "shard", "view"]
    assert calls == [(e, e == 6, 5, keys) for e in range(1, 7)]    # the 5 val views
    best = torch.load(out / "best.pt", map_location="cpu", weights_only=True)
    last = torch.load(out / "last.pt", map_location="cpu", weights_only=True)
    assert res["best_checkpoint"] == str(out / "best.pt")
    assert [h["val_average"] for h in last["history"]] == [0.1, 0.3, 0.2, 0.3, 0.05, 0.25]
    assert best["epoch"] == 2 and best["history"][-1]["val_average"] == 0.3
    assert any(not torch.equal(best["model"][k], last["model"][k]) for k in best["model"])
    # resuming keeps the best of the whole history: nothing later beats 0.3
    scripted = iter([0.29])
    res = train(_cfg(bench, out, epochs=7, resume=True, train_overrides={"val_every": 1}),
                score_val=score_val)
    assert torch.load(out / "best.pt", weights_only=True)["epoch"] == 2
    # without val views there is no best.pt
    nov = make_fake_bench(tmp_path / "noval", clips=2, views=3, splits=["train", "train"], seed=2)
    res = train(_cfg(nov, tmp_path / "nv", epochs=1), score_val=score_val)
    assert res["best_checkpoint"] is None and not (tmp_path / "nv" / "best.pt").exists()
    # without a score_val hook validation reports the losses only: no mAP, no best.pt
    res = train(_cfg(bench, tmp_path / "losses", epochs=1))
    rec = torch.load(tmp_path / "losses" / "last.pt", weights_only=True)["history"][-1]
    assert "val_loss" in rec and "val_mAP" not in rec and "val_average" not in rec
    assert res["best_checkpoint"] is None
    assert not (tmp_path / "losses" / "predictions_val.json").exists()


def test_resume_refuses_another_bench(bench, tmp_path):
    train(_cfg(bench, tmp_path / "r", epochs=1))
    other = make_fake_bench(tmp_path / "other", clips=2, views=5, splits=["train", "val"], seed=9)
    with pytest.raises(NerfLocBenchError, match="another manifest"):
        train(_cfg(other, tmp_path / "r", resume=True, epochs=2))


def test_resume_accepts_the_old_kind_of_manifest_hash(bench, tmp_path):
    """A checkpoint written before manifest_hash left the build timings out recorded the
    manifest file's sha256: the same bench, so it resumes."""
    from nerflocbench.dataset.manifest import is_manifest_hash
    from nerflocbench.hashing import file_sha256
    train(_cfg(bench, tmp_path / "o", epochs=1))
    path = tmp_path / "o" / "last.pt"
    state = torch.load(path, map_location="cpu", weights_only=True)
    old = file_sha256(Path(bench) / "manifest.json")
    assert old != state["manifest_hash"] and is_manifest_hash(old, bench)
    assert not is_manifest_hash("0" * 64, bench) and not is_manifest_hash(None, bench)
    state["manifest_hash"] = old
    torch.save(state, path)
    train(_cfg(bench, tmp_path / "o", resume=True, epochs=2))
    assert torch.load(path, map_location="cpu", weights_only=True)["epoch"] == 2


def test_register_method_is_used(bench, tmp_path):
    calls = []

    def build(options, info):
        calls.append((options["streams"], info["num_samples"]))
        return METHODS["nerfloc"](options, info)

    register_method("wrapped-test", build)
    try:
        train(_cfg(bench, tmp_path / "w", method="wrapped-test", streams="fine", epochs=1))
    finally:
        METHODS.pop("wrapped-test")
    assert calls == [("fine", 16)]
    with pytest.raises(NerfLocBenchError, match="unknown method"):
        train(_cfg(bench, tmp_path / "x", method="nope"))


def test_predictions_format_and_batch_independence(bench, tmp_path):
    train(_cfg(bench, tmp_path / "p", epochs=1, head="box"))
    model, state = load_model(tmp_path / "p" / "last.pt")
    one = predict(model, loader(bench, batch_size=1), top_k=5)
    many = predict(model, loader(bench, batch_size=3), top_k=5)
    from_ds = predict(model, NeRFLocDataset(bench, "train"), top_k=5, batch_size=2)
    assert len(one) == len(many) == len(from_ds) == 8
    for v1, v3 in list(zip(one, many)) + list(zip(one, from_ds)):
        assert (v1["shard"], v1["view"]) == (v3["shard"], v3["view"])
        np.testing.assert_allclose([b["corners"] for b in v1["boxes"]],
                                   [b["corners"] for b in v3["boxes"]], atol=1e-4)
        np.testing.assert_allclose([b["score"] for b in v1["boxes"]],
                                   [b["score"] for b in v3["boxes"]], atol=1e-5)
    path = write_predictions(tmp_path / "predictions.json", one)
    doc = json.loads(path.read_text())
    assert set(doc) == {"views"}
    views = read_predictions(path)
    assert views[0]["shard"] == "fake/batch-3/0" and views[0]["view"] == 0
    for v in views:
        assert set(v) == {"shard", "view", "boxes"} and len(v["boxes"]) == 5
        scores = [b["score"] for b in v["boxes"]]
        assert scores == sorted(scores, reverse=True) and all(0 <= s <= 1 for s in scores)
        for b in v["boxes"]:
            assert set(b) == {"corners", "fitted_corners", "category", "score"}
            assert np.asarray(b["corners"]).shape == (8, 3)
            assert b["category"] in OBJECTRON_CLASSES
            fitted = np.asarray(b["fitted_corners"])
            refit = np.asarray(corners_from_box(*box_from_corners(fitted)))[1:]
            np.testing.assert_allclose(refit, fitted, atol=1e-6)  # a true box


def test_cli_train_model(bench, tmp_path):
    runner = CliRunner()
    out = tmp_path / "cli"
    args = ["train-model", "--method", "nerfloc", "--bench", str(bench), "--preset", "tiny",
            "--modality", "X+D", "--fusion", "mlp", "--head", "box", "--epochs", "2",
            "--batch-size", "8", "--out", str(out), "--device", "cpu", "--stop-after", "1"]
    res = runner.invoke(main, args)
    assert res.exit_code == 0, res.output
    assert "epoch 1/2" in res.output and "checkpoint" in res.output
    res = runner.invoke(main, args)
    assert res.exit_code == 1 and "--resume" in res.output
    res = runner.invoke(main, args + ["--resume"])
    assert res.exit_code == 0 and "epoch 2/2" in res.output, res.output
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["config"]["model"]["modality"] == "X+D" and cfg["config"]["model"]["fusion"] == "mlp"
    res = runner.invoke(main, args[:-2] + ["--modality", "X+Y"])
    assert res.exit_code == 2


def test_ddp_two_gloo_processes(bench, tmp_path):
    """torchrun --nproc_per_node 2 on CPU (gloo): rank 0 writes, steps are split."""
    torchrun = shutil.which("torchrun") or os.path.join(os.path.dirname(sys.executable),
                                                        "torchrun")
    out = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [torchrun, "--standalone", "--nproc_per_node", "2", "-m", "nerflocbench.cli",
           "train-model", "--bench", str(bench), "--preset", "tiny", "--epochs", "2",
           "--batch-size", "2", "--out", str(out), "--device", "cpu"]
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=240)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert "2 process(es)" in res.stdout
    assert res.stdout.count("epoch 1/2 loss") == 1  # only rank 0 logs
    state = torch.load(out / "last.pt", weights_only=True)
    # 8 train views, 2 processes x 2 views per step -> 2 steps per epoch
    assert state["epoch"] == 2 and state["step"] == 4
    assert len((out / "metrics.jsonl").read_text().splitlines()) == 2


def test_tiny_preset_learns(tmp_path):
    """60 tiny epochs on a fabricated bench: mAP@0.1 on the training views far above an
    untrained model's (about 0.55 vs 0.0 when this was written). Fitting the training views
    is what is tested, so without the augmentations (with them: 0.24 after 60 epochs)."""
    b = make_fake_bench(tmp_path / "learn", clips=6, views=5, splits=["train"] * 5 + ["val"])
    train(TrainConfig(bench=str(b), out=str(tmp_path / "run"), preset="tiny", epochs=60,
                      progress=False, train_overrides={"augment": False}), log=lambda *_: None)
    model, state = load_model(tmp_path / "run" / "last.pt")
    dl = loader(b)
    trained = score_views(predict(model, dl, include_gt=True))["mAP"]["0.1"]
    torch.manual_seed(123)
    untrained_model = build_model(state["config"], state["info"])
    untrained = score_views(predict(untrained_model, dl, include_gt=True))["mAP"]["0.1"]
    assert trained > 0.3 and trained > untrained + 0.25, (trained, untrained)


def test_default_modality_is_x_for_nerfloc_only():
    """The paper's headline NeRF-Loc row uses the samples X alone; baselines keep X+C+D."""
    from nerflocbench.training.trainer import TrainConfig
    assert TrainConfig(bench="b", method="nerfloc").resolve()["model"]["modality"] == "X"
    assert TrainConfig(bench="b", method="cdpn").resolve()["model"]["modality"] == "X+C+D"
    assert TrainConfig(bench="b", method="nerfloc",
                       modality="d+x").resolve()["model"]["modality"] == "X+D"


def test_weights_of_another_network_version_are_a_one_line_error(bench, tmp_path):
    train(_cfg(bench, tmp_path / "run", epochs=1), log=lambda *_: None)
    state = torch.load(tmp_path / "run" / "last.pt", map_location="cpu", weights_only=True)
    name = next(iter(state["model"]))
    state["model"][name] = torch.zeros(tuple(state["model"][name].shape) + (2,))
    torch.save(state, tmp_path / "other.pt")
    with pytest.raises(NerfLocBenchError, match="do not fit this toolkit's nerfloc network"):
        load_model(tmp_path / "other.pt")
    load_model(tmp_path / "run" / "last.pt")         # the run's own weights still load


def test_train_options_round_trip_every_preset():
    """Each preset's train options survive the JSON dict stored in checkpoints, and a resolved
    configuration holds exactly the preset's options."""
    for name, preset in PRESETS.items():
        opts = preset.train
        assert isinstance(opts, TrainOptions), name
        stored = json.loads(json.dumps(opts.to_dict()))
        assert TrainOptions.from_dict(stored) == opts, name
        assert TrainConfig(bench="", preset=name).resolve()["train"] == opts.to_dict(), name
    overridden = TrainConfig(bench="", preset="tiny", epochs=3,
                             train_overrides={"val_every": 2}).resolve()["train"]
    assert overridden == {**PRESETS["tiny"].train.to_dict(), "epochs": 3, "val_every": 2}


def test_unknown_train_option_is_a_one_line_error():
    with pytest.raises(NerfLocBenchError, match="unknown train option.*'lrr'.*known: epochs") as e:
        TrainConfig(bench="", preset="tiny", train_overrides={"lrr": 1e-3}).resolve()
    assert "\n" not in str(e.value) and "weight_rot" in str(e.value)
    with pytest.raises(NerfLocBenchError, match="lr missing"):
        TrainOptions.from_dict({k: v for k, v in PRESETS["tiny"].train.to_dict().items()
                                if k != "lr"})


def test_checkpoint_train_options_are_checked(bench, tmp_path):
    """A checkpoint's train options go through TrainOptions: one from before the loss options
    were stored (the defaults fill in) loads and resumes; an unknown key names itself."""
    train(_cfg(bench, tmp_path / "run", epochs=2, stop_after=1), log=lambda *_: None)
    path = tmp_path / "run" / "last.pt"
    state = torch.load(path, map_location="cpu", weights_only=True)
    assert state["config"]["train"] == TrainOptions.from_dict(state["config"]["train"]).to_dict()
    old = {k: v for k, v in state["config"]["train"].items()
           if k not in ("weight_l1", "weight_iou", "weight_size", "anchor_k", "box_orders")}
    torch.save({**state, "config": {**state["config"], "train": old}}, path)
    defaults = {f.name: f.default for f in dataclasses.fields(TrainOptions)}
    filled = {k: old.get(k, defaults[k]) for k in state["config"]["train"]}
    assert load_model(path)[1]["config"]["train"] == filled     # what such a run trained with
    if filled != state["config"]["train"]:   # the preset's loss weights changed since: said
        with pytest.raises(NerfLocBenchError, match="another configuration"):
            train(_cfg(bench, tmp_path / "run", epochs=2, resume=True), log=lambda *_: None)
    same = {k: filled[k] for k in ("weight_size", "weight_l1", "weight_iou")}
    assert train(_cfg(bench, tmp_path / "run", epochs=2, resume=True,
                      train_overrides={"val_every": 2, **same}),
                 log=lambda *_: None)["epoch"] == 2
    bad = tmp_path / "bad.pt"
    torch.save({**state, "config": {**state["config"],
                                    "train": {**state["config"]["train"], "warmup": 3}}}, bad)
    with pytest.raises(NerfLocBenchError, match="bad.pt: unknown train option.*'warmup'"):
        load_model(bad)


@pytest.mark.parametrize("method,foreign", [("nerfloc", {"num_points": 64}),
                                            ("3detr", {"tokens": "slice"})])
def test_checkpoint_model_options_are_checked(bench, tmp_path, method, foreign):
    """A checkpoint stores the model options its method reads. One written before may hold
    the preset's options of every method, or one written before overrides were checked
    another method's option (as ``train-model --method 3detr --tokens slice`` stored it): it
    loads, with its weights, and resumes; an option that no method reads is a one-line error
    naming the file."""
    out = tmp_path / method
    train(_cfg(bench, out, method=method, epochs=2, stop_after=1, model_overrides={}),
          log=lambda *_: None)
    path = out / "last.pt"
    state = torch.load(path, map_location="cpu", weights_only=True)
    from nerflocbench.training.registry import METHOD_OPTIONS, RUN_OPTIONS
    assert set(state["config"]["model"]) <= METHOD_OPTIONS[method] | set(RUN_OPTIONS)
    older = {**state, "config": {**state["config"],
                                 "model": {**PRESETS["tiny"].model,
                                           **state["config"]["model"], **foreign}}}
    torch.save(older, path)
    model, loaded = load_model(path)
    assert loaded["config"]["model"] == older["config"]["model"]     # kept as stored
    for k, v in model.state_dict().items():
        assert torch.equal(v, state["model"][k]), k
    assert train(_cfg(bench, out, method=method, epochs=2, resume=True, model_overrides={}),
                 log=lambda *_: None)["epoch"] == 2
    bad = tmp_path / "bad.pt"
    torch.save({**state, "config": {**state["config"],
                                    "model": {**state["config"]["model"], "bogus": 1}}}, bad)
    with pytest.raises(NerfLocBenchError, match=f"bad.pt: model option\\(s\\) 'bogus' read by "
                                                f"no method; {method}'s options: ") as e:
        load_model(bad)
    assert "\n" not in str(e.value)


def test_cli_model_option_of_another_method_is_a_one_line_error(bench, tmp_path):
    res = CliRunner().invoke(main, ["train-model", "--method", "3detr", "--bench", str(bench),
                                    "--preset", "tiny", "--tokens", "slice", "--epochs", "1",
                                    "--out", str(tmp_path / "r"), "--device", "cpu"])
    assert res.exit_code == 1, res.output
    lines = [line for line in res.output.splitlines() if line.strip()]
    assert len(lines) == 1 and "model_overrides: 3detr does not read model option(s) " \
        "'tokens' (read by nerfloc, nerfloc-paper); its options: baseline_sizes, crop_classify" \
        in lines[0], res.output
    assert not (tmp_path / "r" / "last.pt").exists()
