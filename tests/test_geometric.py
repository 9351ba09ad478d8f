"""The ``geometric`` reference row (nerflocbench.evaluation.geometric): a classical occupancy
detector over the NeRF samples, thresholds chosen on val."""

import numpy as np
import pytest
import torch

from nerflocbench.errors import NerfLocBenchError
from nerflocbench.evaluation.geometric import (GeometricConfig, choose_geometric, detect_view,
                                               score_geometric, upright_size)
from nerflocbench.geometry.boxes import corners_from_box
from nerflocbench.geometry.iou import iou_3d
from fixtures.fake_bench import make_fake_bench

torch.set_num_threads(1)


def _rot(axis_up, yaw):
    """A camera-frame rotation whose local y is ``axis_up`` turned by ``yaw`` about it."""
    up = np.asarray(axis_up, float) / np.linalg.norm(axis_up)
    x0 = np.array([1.0, 0.0, 0.0]) - up[0] * up
    x0 /= np.linalg.norm(x0)
    z0 = np.cross(x0, up)
    c, s = np.cos(yaw), np.sin(yaw)
    x, z = c * x0 + s * z0, -s * x0 + c * z0
    return np.stack([x, up, z], axis=1)


def _solid(rot, centre, size, step=0.01):
    """(P, 3) points filling a box (rotation, centre, full sizes), ``step`` apart."""
    axes = [np.arange(-s / 2 + step / 2, s / 2, step) for s in size]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    return g @ rot.T + centre


def _scene(up, floor_height=-0.6):
    """Occupied points of a floor and two boxes standing on it, in a camera frame whose up is
    ``up``; the boxes' keypoints (2, 9, 3) and their classes."""
    from nerflocbench.geometry.boxes import box_from_corners
    up = np.asarray(up, float) / np.linalg.norm(up)
    floor_centre = floor_height * up + np.array([0.0, 0.0, 2.0])
    floor = _solid(_rot(up, 0.0), floor_centre - 0.01 * up, (1.6, 0.02, 1.6), 0.02)
    parts, boxes, cats = [floor], [], []
    for dx, dz, yaw, size, cat in ((-0.3, -0.2, 0.4, (0.30, 0.22, 0.40), "laptop"),
                                   (0.35, 0.25, -0.9, (0.09, 0.10, 0.09), "cup")):
        r = _rot(up, yaw)
        base = floor_centre + np.array([dx, 0.0, dz])
        base = base - ((base - floor_centre) @ up) * up          # on the floor plane
        centre = base + 0.5 * size[1] * up
        kp = np.asarray(corners_from_box(r, centre, np.array(size)))
        boxes.append(kp)
        cats.append(cat)
        rot, c, s = box_from_corners(kp)
        parts.append(_solid(np.asarray(rot), np.asarray(c), np.asarray(s)))
    return np.concatenate(parts), np.stack(boxes), cats


SIZES = {"cup": np.array([0.09, 0.09, 0.10]), "laptop": np.array([0.40, 0.30, 0.22]),
         "chair": np.array([0.5, 0.5, 0.9])}


@pytest.mark.parametrize("up", [(0.0, -1.0, 0.0), (0.0, -0.9, 0.35)])
def test_detect_view_finds_boxes_on_the_floor(up):
    pts, truth, cats = _scene(up)
    boxes = detect_view(pts, np.asarray(up) / np.linalg.norm(up), SIZES,
                        GeometricConfig(voxel=0.03, min_voxels=1, pad=0.005))
    assert sorted(b["category"] for b in boxes) == sorted(cats)
    for kp, cat in zip(truth, cats):
        best = max(float(iou_3d(np.asarray(b["corners"]), kp[1:])) for b in boxes
                   if b["category"] == cat)
        assert best > 0.75, (cat, best)
    assert all(0 < b["score"] <= 1 for b in boxes)


def test_detect_view_drops_what_fits_no_class():
    up = np.array([0.0, -1.0, 0.0])
    pts, _, _ = _scene(up)
    wall = _solid(np.eye(3), np.array([0.0, -0.6 - 0.75, 2.8]), (1.6, 1.5, 0.04), 0.02)
    boxes = detect_view(np.concatenate([pts, wall]), up, SIZES,
                        GeometricConfig(voxel=0.03, min_voxels=1, max_distance=0.5,
                                        pad=0.005))
    assert sorted(b["category"] for b in boxes) == ["cup", "laptop"]
    assert detect_view(np.zeros((0, 3)), up, SIZES, GeometricConfig()) == []


def test_upright_size_orders_footprint_then_height():
    kp = np.asarray(corners_from_box(_rot([0, -1, 0], 0.3), np.zeros(3),
                                     np.array([0.1, 0.5, 0.3])))
    assert np.allclose(upright_size(kp, [0, -1, 0]), [0.3, 0.1, 0.5])


def test_thresholds_are_chosen_on_val_and_test_scored_once(tmp_path):
    bench = make_fake_bench(tmp_path / "b", clips=4, views=3,
                            splits=["train", "train", "val", "test-scenes"])
    with pytest.raises(NerfLocBenchError, match="chosen on val"):
        choose_geometric(bench, "test-scenes")
    grid = {"sigma_threshold": (10.0, 20.0)}
    cfg, trials = choose_geometric(bench, "val", grid=grid, rounds=1)
    assert [t["options"]["sigma_threshold"] for t in trials] == [20.0, 10.0]
    best = max(trials, key=lambda t: t["average"])["average"]
    assert next(t for t in trials if t["options"] == cfg.to_dict())["average"] == best
    res = score_geometric(bench, "test-scenes", config=cfg)
    m = res.metrics
    assert m["method"] == "geometric" and m["geometric"]["options"] == cfg.to_dict()
    assert m["geometric"]["chosen_on"] == "given" and m["split"] == "test-scenes"
    assert GeometricConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(NerfLocBenchError, match="unknown option"):
        GeometricConfig.from_dict({"sigma": 3})


def test_cli_score_method_geometric(tmp_path):
    import json
    from click.testing import CliRunner

    from nerflocbench.cli import main
    bench = make_fake_bench(tmp_path / "b", clips=3, views=2,
                            splits=["train", "val", "test-scenes"], seed=2)
    out = tmp_path / "geo"
    res = CliRunner().invoke(main, ["score", "--method", "geometric", "--bench", str(bench),
                                    "--no-figures", "--out", str(out)])
    assert res.exit_code == 0, res.output
    m = json.loads((out / "metrics.json").read_text())
    assert m["method"] == "geometric" and m["geometric"]["chosen_on"] == "val"
    assert m["intervals"]["num_clips"] == 1
