"""A split's ground truth as the scorer reads it (``nerflocbench.evaluation.ground_truth``):
the scorer's records carry each view's up (the symmetric IoU turns boxes about it)."""

import h5py
import numpy as np
import torch

from nerflocbench.evaluation.ground_truth import load_ground_truth
from nerflocbench.evaluation.scoring import build_records

torch.set_num_threads(1)


def test_each_view_carries_its_up(make_bench):
    bench = make_bench(clips=2, views=3, splits=["test-scenes"] * 2, seed=11)
    gt, _ = load_ground_truth(bench, "test-scenes")
    for g in gt:
        with h5py.File(bench / g.file, "r") as f:
            np.testing.assert_allclose(g.up, f["views/up"][g.view], atol=1e-7)
    records = build_records(gt, {})
    assert all(np.allclose(r["up"], g.up) for r, g in zip(records, gt))
