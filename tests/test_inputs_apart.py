"""A method's forward never receives the ground truth, in training, validation or scoring."""

import torch

from nerflocbench.model import build_nerfloc
from nerflocbench.training import registry
from nerflocbench.training.checkpoint import load_checkpoint
from nerflocbench.training.config import build_model
from nerflocbench.training.detections import TARGET_PREFIX, model_inputs, predict
from nerflocbench.training.trainer import TrainConfig, dataset_info, train
from fixtures.fake_bench import make_fake_bench

torch.set_num_threads(1)


def test_model_inputs_drop_every_target():
    batch = {"t": 1, "fine_samples": 2, "gt_corners": 3, "gt_mask": 4, "shard": "a"}
    assert model_inputs(batch) == {"t": 1, "fine_samples": 2, "shard": "a"}
    assert TARGET_PREFIX == "gt_"


def test_no_forward_sees_the_answer(tmp_path, monkeypatch):
    seen = []

    def build(options, info):
        net = build_nerfloc(options, info)
        forward = net.forward

        def guarded(batch):
            seen.append(sorted(batch))
            leaked = [k for k in batch if k.startswith("gt_")]
            assert not leaked, f"forward received {leaked}"
            return forward(batch)
        net.forward = guarded
        return net

    monkeypatch.setitem(registry.METHODS, "nerfloc", build)
    bench = make_fake_bench(tmp_path / "b", clips=2, views=3, splits=["train", "val"], seed=8)
    from nerflocbench.evaluation.validation import validation_callback
    run = train(TrainConfig(bench=str(bench), out=str(tmp_path / "run"), preset="tiny",
                            epochs=1, progress=False), log=lambda s: None,
                score_val=validation_callback())
    assert seen and all("t" in keys for keys in seen)        # training and validation
    n = len(seen)
    from nerflocbench.dataset.torch_dataset import NeRFLocDataset
    model = build_model(run.config if hasattr(run, "config") else
                        load_checkpoint(tmp_path / "run" / "last.pt")["config"],
                        dataset_info(NeRFLocDataset(bench, "val")))
    predict(model, NeRFLocDataset(bench, "val", modality="X"), "cpu")
    assert len(seen) > n                                      # scoring
