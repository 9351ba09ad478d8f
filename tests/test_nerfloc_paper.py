"""``nerfloc-paper``: NeRF-Loc's network with the paper's design at a preset's size."""

import torch

from nerflocbench.training.checkpoint import load_checkpoint
from nerflocbench.training.config import TrainConfig, build_model
from nerflocbench.training.trainer import train
from fixtures.fake_bench import make_fake_bench

torch.set_num_threads(1)

INFO = {"num_samples": 16, "height": 24, "width": 18, "num_classes": 9}


def test_the_paper_design_at_the_tiny_size():
    paper = TrainConfig(bench="b", method="nerfloc-paper", preset="tiny").resolve()
    ours = TrainConfig(bench="b", method="nerfloc", preset="tiny").resolve()
    m = paper["model"]
    assert (m["decoder"], m["head"], m["tokens"], m["crop_refine"]) == \
        ("queries", "corners", "slice", 0)
    assert not (m["class_sizes"] or m["metric_sizes"] or m["upright"])
    assert m["modality"] == "X" and m["d_model"] == ours["model"]["d_model"] == 64
    assert ours["model"]["decoder"] == "dense" and ours["model"]["crop_refine"] == 8
    net = build_model(paper, INFO)
    assert tuple(net.queries.shape) == (m["num_queries"], 64)
    # a run's overrides still go on top of the method's choices
    more = TrainConfig(bench="b", method="nerfloc-paper", preset="tiny",
                       model_overrides={"num_queries": 24}).resolve()["model"]
    assert more["num_queries"] == 24 and more["decoder"] == "queries"
    assert TrainConfig(bench="b", method="nerfloc-paper",
                       head="box").resolve()["model"]["head"] == "box"


def test_it_trains_and_its_checkpoint_names_it(tmp_path):
    bench = make_fake_bench(tmp_path / "b", clips=2, views=3, splits=["train", "val"], seed=5)
    out = tmp_path / "run"
    train(TrainConfig(bench=str(bench), out=str(out), method="nerfloc-paper", preset="tiny",
                      epochs=1, progress=False, model_overrides={"num_queries": 6},
                      train_overrides={"lr": 2e-3}), log=lambda s: None)
    state = load_checkpoint(out / "last.pt")
    assert state["config"]["method"] == "nerfloc-paper"
    assert state["config"]["model"]["decoder"] == "queries"
    # the run's config.json records what it changed from its preset, as asked
    import json
    doc = json.loads((out / "config.json").read_text())
    assert doc["overrides"] == {"model": {"num_queries": 6}, "train": {"lr": 2e-3},
                                "epochs": 1, "batch_size": None}
    assert doc["config"]["model"]["num_queries"] == 6
