"""Reference rows (nerflocbench.evaluation.reference): the input-blind prior and the
ground truth snapped to the grid (``gt-snapped``, formerly ``oracle``), their scoring through
the harness, and ``score --method prior|gt-snapped``."""

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from click.testing import CliRunner

from nerflocbench.cli import main
from nerflocbench.evaluation.ground_truth import load_ground_truth
from nerflocbench.evaluation.reference import (BOX_SYMMETRIES, mean_rotation, prior_boxes,
                                               reference_predictions, score_reference,
                                               snap_to_grid)
from nerflocbench.geometry.boxes import box_from_corners, corners_from_box
from fixtures.fake_bench import make_fake_bench

torch.set_num_threads(1)


def _yaw(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _shards(bench):
    """(clip id, path, split) of the manifest's shards, in manifest order."""
    man = json.loads((Path(bench) / "manifest.json").read_text())
    return [(e["clip_id"], Path(bench) / e["file"], e["split"]) for e in man["shards"]]


def _fine_t(path, view):
    """The sample depths (N,) of ``view`` as stored (per clip (N,) or per view (V, N))."""
    with h5py.File(path, "r") as f:
        t = np.asarray(f["views/fine/t"][()], np.float64)
    return t[view] if t.ndim == 2 else t


def _set_objects(path, category_ids, corners, visibility):
    """Replace a shard's objects: ``category_ids`` (O,), ``corners`` (V, O, 9, 3),
    ``visibility`` (V, O)."""
    o = len(category_ids)
    with h5py.File(path, "r+") as f:
        names = list(f.attrs["classes"])
        new = {"views/gt_corners": np.asarray(corners, np.float32),
               "views/gt_visibility": np.asarray(visibility, np.float32),
               "objects/category_id": np.asarray(category_ids, np.int32),
               "objects/instance_id": np.arange(o, dtype=np.int32),
               "objects/scale": np.ones((o, 3), np.float32)}
        for key, val in new.items():
            del f[key]
            f.create_dataset(key, data=val)
        del f["objects/category"]
        f.create_dataset("objects/category", data=[str(names[i]) for i in category_ids],
                         dtype=h5py.string_dtype("utf-8"))


#: The size of this file's fabricated bench (the ``bench`` fixture of conftest.py).
BENCH = dict(clips=3, views=5, splits=["train", "test-scenes", "test-scenes"], seed=7)


# --------------------------------------------------------------------------------------------
# oracle
# --------------------------------------------------------------------------------------------
def test_snap_to_grid_hand_case():
    k = np.array([[10.0, 0, 5], [0, 10.0, 4], [0, 0, 1]])
    t = np.array([1.0, 1.5, 2.0, 2.5])
    kp = np.asarray(corners_from_box(_yaw(0.3), np.array([0.13, -0.07, 1.8]),
                                     np.array([0.2, 0.3, 0.4])))
    got = snap_to_grid(kp[None], k, 8, 10, t)[0]
    # z 1.8 -> 2.0; u = 10 * 0.13 / 1.8 + 5 = 5.72 -> 5.5; v = -0.389 + 4 = 3.61 -> 3.5
    want = np.array([(5.5 - 5) / 10 * 2.0, (3.5 - 4) / 10 * 2.0, 2.0])
    np.testing.assert_allclose(got[0], want, atol=1e-12)
    np.testing.assert_allclose(got - got[0], kp - kp[0], atol=1e-12)  # a pure translation
    behind = kp.copy()
    behind[:, 2] -= 3.0
    np.testing.assert_array_equal(snap_to_grid(behind[None], k, 8, 10, t)[0], behind)
    far_left = kp + np.array([-5.0, 0, 0])  # u < 0: clamped to the first column
    got = snap_to_grid(far_left[None], k, 8, 10, t)[0, 0]
    assert (got[0] / got[2] * 10 + 5) == pytest.approx(0.5)


def test_oracle_is_exact_on_the_grid(bench, tmp_path):
    b = Path(shutil.copytree(bench, tmp_path / "b"))
    for clip, path, split in _shards(b):
        if split != "test-scenes":
            continue
        with h5py.File(path, "r") as f:
            gt = np.asarray(f["views/gt_corners"][()], np.float64)
            kmat = np.asarray(f["views/fine/K"][()], np.float64)
        for v in range(gt.shape[0]):
            t = _fine_t(path, v)
            for o in range(gt.shape[1]):
                rot, _, size = box_from_corners(gt[v, o])
                pix = np.array([6 + 3 * o + 0.5, 9 + v + 0.5, 1.0])  # a pixel centre
                centre = t[5 + 2 * o] * np.linalg.solve(kmat[v], pix)
                gt[v, o] = corners_from_box(rot, centre, size)
        with h5py.File(path, "r+") as f:
            f["views/gt_corners"][...] = gt.astype(np.float32)
    gts, _ = load_ground_truth(b, "test-scenes")
    views = reference_predictions(b, "test-scenes", "gt-snapped")
    assert [(v["shard"], v["view"]) for v in views] == [(g.shard, g.view) for g in gts]
    for v, g in zip(views, gts):
        np.testing.assert_allclose([x["fitted_corners"] for x in v["boxes"]],
                                   g.gt_corners[:, 1:], atol=1e-5)
        assert [x["category"] for x in v["boxes"]] == g.gt_categories
        assert all(x["score"] == 1.0 for x in v["boxes"])
    m = score_reference(b, "test-scenes", "gt-snapped").metrics
    assert m["method"] == "gt-snapped" and m["num_gt"] > 0
    # the former name still scores the same row, under its new name
    old = score_reference(b, "test-scenes", "oracle").metrics
    assert old["method"] == "gt-snapped" and old["mAP"] == m["mAP"]
    assert all(m["mAP"][k] == 1.0 for k in ("0.1", "0.2", "0.3", "0.4", "0.5", "0.9"))


def test_oracle_off_the_grid(bench):
    gts, _ = load_ground_truth(bench, "test-scenes")
    res = score_reference(bench, "test-scenes", "gt-snapped")
    paths = {clip: path for clip, path, _ in _shards(bench)}
    for g, v, r in zip(gts, res.predictions, res.records):
        t = _fine_t(paths[g.shard], g.view)
        dt = t[1] - t[0]
        for gc, box, iou in zip(g.gt_corners, v["boxes"], r["ious"].diagonal()):
            c = np.asarray(box["fitted_corners"]).mean(axis=0)
            assert np.min(np.abs(t - c[2])) < 1e-9              # on a sample depth ...
            assert abs(c[2] - gc[0, 2]) <= dt / 2 + 1e-9         # ... the nearest one
            uv = g.K @ (c / c[2])
            uv0 = g.K @ (gc[0] / gc[0, 2])
            for a, a0, n in ((uv[0], uv0[0], g.width), (uv[1], uv0[1], g.height)):
                assert (a - 0.5) == pytest.approx(round(a - 0.5), abs=1e-9)  # a pixel centre
                assert abs(a - np.clip(a0, 0.5, n - 0.5)) <= 0.5 + 1e-9
            r0, _, s0 = box_from_corners(gc)
            r1, _, s1 = box_from_corners(np.asarray(box["fitted_corners"]))
            np.testing.assert_allclose(r1, r0, atol=1e-6)
            np.testing.assert_allclose(s1, s0, atol=1e-6)
            assert 0.0 < iou < 1.0 - 1e-6                        # off the grid: not exact
    assert res.metrics["mAP"]["0.1"] == 1.0 and res.metrics["mAP"]["0.9"] < 1.0


# --------------------------------------------------------------------------------------------
# prior
# --------------------------------------------------------------------------------------------
def test_mean_rotation_ignores_symmetric_twins():
    c, s = np.cos(0.3), np.sin(0.3)
    r = _yaw(0.4) @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])  # a general rotation
    for d in BOX_SYMMETRIES:
        np.testing.assert_allclose(mean_rotation(np.stack([r, r @ d, r])), r, atol=1e-12)
    np.testing.assert_allclose(mean_rotation(np.stack([_yaw(0.2), _yaw(-0.2) @ BOX_SYMMETRIES[2]])),
                               np.eye(3), atol=1e-12)


CUP, BOOK = 6, 1  # ids into the Objectron classes


def _hand_bench(bench, tmp_path):
    """The train clip's objects replaced by a hand-made cup and book (see the test)."""
    b = Path(shutil.copytree(bench, tmp_path / "b"))
    path = next(p for _, p, s in _shards(b) if s == "train")
    flip_y, flip_x = BOX_SYMMETRIES[2], BOX_SYMMETRIES[1]
    cup = [(_yaw(0.2), [0.1, 0.0, 1.8], [0.4, 0.5, 0.3]),
           (_yaw(-0.2) @ flip_y, [0.0, 0.1, 2.0], [0.5, 0.5, 0.3]),   # other corner order
           (_yaw(0.1), [-0.1, 0.0, 2.2], [0.4, 0.6, 0.3]),
           (_yaw(-0.1) @ flip_y, [0.2, -0.1, 2.0], [0.3, 0.6, 0.5]),
           (_yaw(1.0), [0.0, 0.0, 3.3], [2.0, 2.0, 2.0])]               # view 4: test-views
    book = [(_yaw(0.3), [-0.2, 0.1, 1.5], [0.2, 0.3, 0.1]),
            (_yaw(0.3) @ flip_x, [-0.1, 0.2, 1.7], [0.3, 0.3, 0.2]),
            (np.eye(3), [0.0, 0.0, 3.0], [1.0, 1.0, 1.0]),               # visibility 0
            (np.eye(3), [9.0, 0.0, 2.0], [1.0, 1.0, 1.0]),               # outside: ignored
            (np.eye(3), [0.0, 0.0, 3.0], [1.0, 1.0, 1.0])]
    corners = [[corners_from_box(*map(np.asarray, c)), corners_from_box(*map(np.asarray, k))]
               for c, k in zip(cup, book)]
    vis = [[1, 1], [1, 1], [1, 0], [1, 1], [1, 1]]
    _set_objects(path, [CUP, BOOK], np.asarray(corners), vis)
    return b, cup, book


def test_prior_is_the_mean_box_scored_by_class_frequency(bench, tmp_path):
    b, cup, book = _hand_bench(bench, tmp_path)
    want = {"cup": corners_from_box(np.eye(3), np.mean([c[1] for c in cup[:4]], axis=0),
                                    np.mean([c[2] for c in cup[:4]], axis=0))[1:],
            "book": corners_from_box(_yaw(0.3), np.mean([c[1] for c in book[:2]], axis=0),
                                     np.mean([c[2] for c in book[:2]], axis=0))[1:]}
    prior = prior_boxes(b)
    assert {k: v["count"] for k, v in prior.items()} == {"book": 2, "cup": 4}
    assert prior["cup"]["score"] == pytest.approx(4 / 6)
    assert prior["book"]["score"] == pytest.approx(2 / 6)
    views = reference_predictions(b, "test-scenes", "prior")
    gts, _ = load_ground_truth(b, "test-scenes")
    assert [(v["shard"], v["view"]) for v in views] == [(g.shard, g.view) for g in gts]
    for v in views:  # every test view has the train views' t: the mean box itself
        got = {x["category"]: x for x in v["boxes"]}
        assert sorted(got) == ["book", "cup"]
        for cat, corners in want.items():
            np.testing.assert_allclose(got[cat]["corners"], corners, atol=1e-5)
            np.testing.assert_allclose(got[cat]["fitted_corners"], corners, atol=1e-5)
        assert got["cup"]["score"] == pytest.approx(4 / 6)
        assert got["book"]["score"] == pytest.approx(2 / 6)
    res = score_reference(b, "test-scenes", "prior")
    assert res.metrics["method"] == "prior" and res.metrics["num_predictions"] == 2 * len(views)


def test_prior_ignores_the_input_but_follows_each_views_t(bench, tmp_path):
    b = Path(shutil.copytree(bench, tmp_path / "b"))
    views = reference_predictions(b, "test-scenes", "prior")
    assert len(views) == 10
    for v in views[1:]:  # equal t, different content: identical predictions
        assert v["boxes"] == views[0]["boxes"]
    train_t = _fine_t(next(p for _, p, s in _shards(b) if s == "train"), 0)
    paths = {clip: path for clip, path, _ in _shards(b)}
    clip = views[0]["shard"]
    with h5py.File(paths[clip], "r+") as f:  # per-view t: view 0 only; per-clip t: the clip
        t = f["views/fine/t"][()]
        if t.ndim == 2:
            t[0] = t[0] * 1.5 + 0.25
        else:
            t = t * 1.5 + 0.25
        f["views/fine/t"][...] = t
    again = reference_predictions(b, "test-scenes", "prior")
    o0, s0 = 0.5 * (train_t[0] + train_t[-1]), train_t[-1] - train_t[0]
    changed = []
    for old, new in zip(views, again):
        a = np.asarray([x["corners"] for x in old["boxes"]])
        c = np.asarray([x["corners"] for x in new["boxes"]])
        vt = _fine_t(paths[new["shard"]], new["view"])
        if np.array_equal(vt, train_t):
            np.testing.assert_array_equal(c, a)
            continue
        changed.append((new["shard"], new["view"]))
        o1, s1 = 0.5 * (vt[0] + vt[-1]), vt[-1] - vt[0]
        want = a.copy()
        want[..., 2] = (a[..., 2] - o0) / s0 * s1 + o1
        want[..., :2] = a[..., :2] / s0 * s1
        np.testing.assert_allclose(c, want, atol=1e-5)
        assert np.abs(c - a).max() > 0.1
    assert changed == ([(clip, 0)] if t.ndim == 2 else [(clip, v) for v in range(5)])


def test_unknown_kind_and_empty_train_split(bench, tmp_path):
    from nerflocbench.errors import NerfLocBenchError
    with pytest.raises(NerfLocBenchError, match="unknown reference 'median'"):
        reference_predictions(bench, "test-scenes", "median")
    b = make_fake_bench(tmp_path / "b", clips=1, views=2, splits=["test-scenes"], seed=1)
    with pytest.raises(NerfLocBenchError, match="needs counted boxes in split 'train'"):
        score_reference(b, "test-scenes", "prior")


# --------------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------------
def test_cli_score_prior_and_gt_snapped(bench, tmp_path):
    runner = CliRunner()
    out = tmp_path / "prior"
    res = runner.invoke(main, ["score", "--method", "prior", "--bench", str(bench),
                               "--split", "test-scenes", "--out", str(out),
                               "--qualitative", "1"])
    assert res.exit_code == 0, res.output
    m = json.loads((out / "metrics.json").read_text())
    assert m["method"] == "prior" and m["split"] == "test-scenes" and m["num_views"] == 10
    assert m["checkpoint_hash"] is None and m["train_manifest_hash"] == m["manifest_hash"]
    preds = json.loads((out / "predictions.json").read_text())["views"]
    assert len(preds) == 10 and preds[0]["boxes"]
    assert (out / "per_class.csv").is_file() and list((out / "qualitative").glob("*.png"))
    assert "mAP" in res.output
    b = Path(shutil.copytree(bench, tmp_path / "x" / "bench"))
    res = runner.invoke(main, ["score", "--method", "oracle", "--bench", str(b),
                               "--protocol", "objectron", "--no-figures"])
    assert res.exit_code == 0, res.output
    default = tmp_path / "x" / "reference" / "gt-snapped" / "score-test-scenes-objectron"
    m = json.loads((default / "metrics.json").read_text())
    assert m["method"] == "gt-snapped" and m["protocol"] == "objectron"
    pred = tmp_path / "p.json"
    pred.write_text(json.dumps({"views": []}))
    res = runner.invoke(main, ["score", "--method", "prior", "--predictions", str(pred),
                               "--bench", str(bench)])
    assert res.exit_code == 2 and "give neither --checkpoint nor --predictions" in res.output
    res = runner.invoke(main, ["score", "--method", "nerfloc", "--bench", str(bench)])
    assert res.exit_code == 2 and "exactly one of --checkpoint and --predictions" in res.output
