"""score --symmetric end to end (issue 29, 9c): the same predicted cups with their corners
labelled differently (the same physical boxes) score the same symmetric AP."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from nerflocbench.dataset.torch_dataset import NeRFLocDataset, collate_views
from nerflocbench.evaluation.scoring import score_predictions
from nerflocbench.geometry.boxes import box_from_corners, corners_from_box
from nerflocbench.training.detections import gt_ignore, gt_record

torch.set_num_threads(1)

_SIGNS = np.array([[(k >> 2) & 1, (k >> 1) & 1, k & 1] for k in range(8)]) * 2 - 1
# new x = old y, new y = old z, new z = old x: the labelled +y lies across the cup's axis
SIDEWAYS = np.array([[0.0, 1, 0], [0, 0, 1], [1, 0, 0]])


def relabel(corners8, q):
    return corners8[(((_SIGNS @ q) > 0) * [4, 2, 1]).sum(1)]


#: The size of this file's fabricated bench (the ``bench`` fixture of conftest.py).
BENCH = dict(clips=6, views=2, splits=["train", "train", "val"] + ["test-scenes"] * 3, seed=5)


def yawed_cups(bench, q=None):
    """Perfect predictions, each cup turned about its upright axis by a grid angle of the
    symmetric IoU and shifted by a few cm (so the plain IoU drops and AP@0.9 is not 1), its
    corners optionally relabelled by ``q``."""
    docs = []
    rng = np.random.default_rng(0)
    for item in NeRFLocDataset(bench, "test-scenes", streams=("fine",), modality="C"):
        g = gt_record(collate_views([item]), 0, gt_ignore(collate_views([item])))
        boxes = []
        for c, cat in zip(g["gt_corners"], g["gt_categories"]):
            c = np.asarray(c, np.float64)[1:]
            if cat == "cup":
                rot, centre, scale = box_from_corners(c)
                k = int(rng.integers(10, 40))
                a = 2 * math.pi * k / 100
                turn = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0],
                                 [-math.sin(a), 0, math.cos(a)]])
                shift = rot @ np.array([rng.uniform(-0.06, 0.06), 0, 0]) * scale[0]
                c = np.asarray(corners_from_box(rot @ turn, centre + shift, scale))[1:]
                if q is not None:
                    c = relabel(c, q)
            boxes.append({"corners": c.tolist(), "category": cat, "score": 0.9})
        docs.append({"shard": item["shard"], "view": item["view"], "boxes": boxes})
    assert any(b["category"] == "cup" for d in docs for b in d["boxes"])
    return {"views": docs}


def test_relabelled_cups_score_the_same_symmetric_ap(bench):
    base = score_predictions(yawed_cups(bench), bench, "test-scenes", symmetric=True).metrics
    side = score_predictions(yawed_cups(bench, SIDEWAYS), bench, "test-scenes",
                             symmetric=True).metrics
    cup = base["symmetric"]["per_class"]["cup"]
    assert cup["0.5"] == pytest.approx(1.0)                   # the turn is undone
    assert cup["0.5"] > base["per_class"]["cup"]["0.5"] or base["per_class"]["cup"]["0.9"] < 1
    assert side["symmetric"]["per_class"]["cup"] == cup       # was far lower with +y sideways
    for t, v in base["per_class"]["cup"].items():             # plain: the same boxes
        assert side["per_class"]["cup"][t] == pytest.approx(v, abs=1e-12)
