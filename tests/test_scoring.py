"""The scoring harness (``nerflocbench score``): ground truth, predictions files, protocols,
metrics.json, reports, batch independence, refine and symmetric blocks, CLI."""

import json
import math
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from click.testing import CliRunner

from nerflocbench.cli import main
from nerflocbench.dataset.manifest import manifest_hash
from nerflocbench.dataset.torch_dataset import NeRFLocDataset, collate_views
from nerflocbench.errors import NerfLocBenchError
from nerflocbench.evaluation import compute_ap, evaluate
from nerflocbench.evaluation.ground_truth import load_ground_truth
from nerflocbench.hashing import file_sha256 as sha256_file
from nerflocbench.evaluation.predictions import PredictionsError
from nerflocbench.evaluation.protocols import PROTOCOL_NAMES
from nerflocbench.evaluation.reports import (box_segments_2d, clip_segment, format_table,
                                             per_class_frame, pr_curves)
from nerflocbench.evaluation.scoring import save_result, score_checkpoint, score_predictions
from nerflocbench.geometry.boxes import box_from_corners, corners_from_box
from nerflocbench.schemas import load_json_schema
from nerflocbench.training.detections import gt_ignore, gt_record
from fixtures.fake_bench import make_fake_bench
from nerflocbench.training.trainer import TrainConfig, train

torch.set_num_threads(1)

SPLITS = ["train", "train", "val", "test-scenes", "test-scenes", "test-scenes"]
THRESHOLDS = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9]


#: The size of this file's fabricated bench (the ``bench`` fixture of conftest.py).
BENCH = dict(clips=6, views=5, splits=SPLITS, seed=5)


@pytest.fixture(scope="module")
def checkpoint(bench, tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    train(TrainConfig(bench=str(bench), out=str(out), preset="tiny", epochs=2, progress=False),
          log=lambda *_: None)
    return out / "last.pt"


def gt_views(bench, split="test-scenes"):
    """Ground truth the trainer's way (NeRFLocDataset + gt_ignore + gt_record)."""
    ds = NeRFLocDataset(bench, split, streams=("fine",), modality="C")
    out = []
    for item in ds:
        batch = collate_views([item])
        rec = gt_record(batch, 0, gt_ignore(batch))
        rec.update(shard=item["shard"], view=item["view"], K=item["fine_K"].double().numpy())
        out.append(rec)
    return out


def test_ignore_rule_is_the_scorers_for_every_stream_choice(bench, tmp_path):
    # coarse-only runs used to fall back to gt_visibility; now every stream choice carries
    # the scorer's rule (centre behind the camera or outside the full-size fine image)
    import shutil

    import h5py
    bench = Path(shutil.copytree(bench, tmp_path / "b"))
    first = json.loads((bench / "manifest.json").read_text())["shards"][0]["file"]
    with h5py.File(bench / first, "r+") as f:     # visibility left as it was
        gt = f["views/gt_corners"]
        c = gt[0]
        c[0, :, 0] += 50.0                         # object 0, view 0: far to the right
        gt[0] = c
        c = gt[1]
        c[0, :, 2] = -np.abs(c[0, :, 2])           # object 0, view 1: behind the camera
        gt[1] = c
    views, _ = load_ground_truth(bench, "all")
    want = [np.asarray(v.gt_ignore, bool) for v in views]
    assert any(w.any() for w in want) and any((~w).any() for w in want)
    for streams in (("fine",), ("coarse",), ("fine", "coarse")):
        ds = NeRFLocDataset(bench, "all", streams=streams, modality="D", downsample=2)
        got = [gt_ignore(collate_views([it]))[0].numpy() for it in ds]
        assert len(got) == len(want)
        for g, w in zip(got, want):
            np.testing.assert_array_equal(g, w)


def assert_close(a, b, where=""):
    """Nested dicts / lists of numbers and None equal to 1e-12."""
    if isinstance(b, dict):
        assert isinstance(a, dict) and set(a) == set(b), where
        for k in b:
            assert_close(a[k], b[k], f"{where}.{k}")
    elif isinstance(b, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_close(x, y, f"{where}[{i}]")
    elif b is None:
        assert a is None, where
    else:
        assert a == pytest.approx(b, abs=1e-12), where


def perfect(bench, split="test-scenes", fitted=True):
    views = []
    for g in gt_views(bench, split):
        boxes = []
        for c, cat in zip(g["gt_corners"], g["gt_categories"]):
            b = {"corners": c[1:].tolist(), "category": cat, "score": 0.9}
            if fitted:
                b["fitted_corners"] = c[1:].tolist()
            boxes.append(b)
        views.append({"shard": g["shard"], "view": g["view"], "boxes": boxes})
    return {"views": views}


def noisy(bench, seed=0):
    """Perturbed gt boxes (raw corners not exact boxes, some without fitted_corners), wrong
    classes, random boxes, duplicates, random scores; plus the evaluate records built
    independently from the same numbers."""
    rng = np.random.default_rng(seed)
    views, records = [], []
    classes = ["cup", "chair", "book"]
    for g in gt_views(bench):
        boxes = []
        for c, cat in zip(g["gt_corners"], g["gt_categories"]):
            for _ in range(int(rng.integers(0, 3))):
                raw = c[1:] + rng.normal(0, 0.05, (8, 3)) + rng.normal(0, 0.05, 3)
                lab = cat if rng.uniform() < 0.85 else str(rng.choice(classes))
                boxes.append({"corners": raw, "category": lab,
                              "score": float(rng.choice([0.5, rng.uniform()]))})
        for _ in range(int(rng.integers(0, 2))):
            centre = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5),
                               rng.uniform(1.5, 2.5)])
            raw = np.asarray(corners_from_box(np.eye(3), centre, rng.uniform(0.3, 0.6, 3)))[1:]
            boxes.append({"corners": raw, "category": str(rng.choice(classes)),
                          "score": float(rng.uniform())})
        fit = (np.asarray(corners_from_box(*box_from_corners(
            np.stack([b["corners"] for b in boxes]))))[:, 1:] if boxes else np.zeros((0, 8, 3)))
        out_boxes = []
        for b, f in zip(boxes, fit):
            d = {"corners": b["corners"].tolist(), "category": b["category"],
                 "score": b["score"]}
            if rng.uniform() < 0.5:
                d["fitted_corners"] = f.tolist()
            out_boxes.append(d)
        views.append({"shard": g["shard"], "view": g["view"], "boxes": out_boxes})
        records.append({**g, "pred_corners": fit, "pred_categories": [b["category"] for b in boxes],
                        "pred_scores": np.array([b["score"] for b in boxes])})
    return {"views": views}, records


@pytest.mark.parametrize("protocol", PROTOCOL_NAMES)
def test_hand_made_predictions_match_evaluate(bench, tmp_path, protocol):
    doc, records = noisy(bench, seed=1)
    path = tmp_path / "predictions.json"
    path.write_text(json.dumps(doc))
    res = score_predictions(path, bench, "test-scenes", protocol)
    want = evaluate(records, protocol=protocol)
    m = res.metrics
    assert 0.0 < want["mAP"]["0.1"] < 1.0  # a non-trivial case
    for key in ("mAP", "average", "per_class", "recall", "per_class_recall", "num_views",
                "num_gt", "num_gt_ignored", "num_predictions", "thresholds"):
        assert_close(m[key], want[key], key)
    # PR curves of the report are the accumulated arrays behind these APs
    curves = res.accumulation.pr_curves()
    assert set(curves) == {c for c in m["per_class"] if m["per_class_num_gt"].get(c)}
    for cls, per_t in curves.items():
        for k, (r, p) in per_t.items():
            assert compute_ap(r, p) == m["per_class"][cls][k]        # the same arrays
    again = pr_curves(res.records, protocol, m["thresholds"])       # records scored elsewhere
    assert set(again) == set(curves)
    for cls in curves:
        for k in curves[cls]:
            for a, b in zip(again[cls][k], curves[cls][k]):
                np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("protocol", PROTOCOL_NAMES)
def test_perfect_and_empty_predictions(bench, protocol):
    m = score_predictions(perfect(bench), bench, "test-scenes", protocol).metrics
    assert all(v == 1.0 for v in m["mAP"].values()) and m["average"] == 1.0
    assert all(v == 1.0 for ap in m["per_class"].values() for v in ap.values())
    n_views = len(NeRFLocDataset(bench, "test-scenes"))
    assert m["num_views"] == n_views == 15
    e = score_predictions({"views": []}, bench, "test-scenes", protocol).metrics
    assert all(v == 0.0 for v in e["mAP"].values()) and e["average"] == 0.0
    assert e["num_views"] == n_views and e["num_gt"] == m["num_gt"] > 0
    assert e["num_views_missing"] == n_views
    # fitted_corners absent: fitted from the raw corners (exact boxes stay exact)
    m2 = score_predictions(perfect(bench, fitted=False), bench, "test-scenes", protocol).metrics
    assert m2["mAP"] == m["mAP"]


def test_missing_views_count_as_empty_and_other_splits_are_skipped(bench):
    doc = perfect(bench, "all")
    res = score_predictions(doc, bench, "test-scenes")
    assert res.metrics["mAP"]["0.5"] == 1.0
    assert res.metrics["num_views_outside_split"] == 30 - 15
    half = {"views": perfect(bench)["views"][::2]}
    m = score_predictions(half, bench, "test-scenes").metrics
    assert m["num_views_missing"] == 7 and 0 < m["mAP"]["0.5"] < 1
    assert any("no entry" in w for w in m["warnings"])
    assert len(res.predictions) == 15  # every view of the split in predictions.json


def _mutate(doc, fn):
    doc = json.loads(json.dumps(doc))
    fn(doc)
    return doc


def _set(path, value):
    def fn(doc):
        obj = doc
        for k in path[:-1]:
            obj = obj[k]
        obj[path[-1]] = value
    return fn


def _delete(path):
    def fn(doc):
        obj = doc
        for k in path[:-1]:
            obj = obj[k]
        del obj[path[-1]]
    return fn


B0 = ["views", 0, "boxes", 0]


@pytest.mark.parametrize("fn, pattern", [
    (_delete(["views"]), r"missing key 'views'"),
    (_set(["views"], {}), r"views: expected array, got object"),
    (_delete(["views", 0, "shard"]), r"views\[0\]: missing key 'shard'"),
    (_delete(B0 + ["score"]), r"views\[0\] \(shard 'fake/batch-5/3', view 0\)\.boxes\[0\]: "
                              r"missing key 'score'"),
    (_delete(B0 + ["corners"]), r"boxes\[0\]: missing key 'corners'"),
    (_set(B0 + ["corners"], [[0, 0, 1]] * 7), r"boxes\[0\]\.corners: expected 8 items, got 7"),
    (_set(B0 + ["fitted_corners"], [[0, 0, 1]] * 9), r"fitted_corners: expected 8 items, got 9"),
    (_set(B0 + ["corners"], [[0, 0]] * 8), r"corners\[0\]: expected 3 items, got 2"),
    (_set(B0 + ["corners"], [[0, 0, "a"]] * 8), r"corners\[0\]\[2\]: expected number, got string"),
    (_set(B0 + ["corners"], [[0, 0, float("nan")]] * 8), r"corners\[0\]\[2\]: non-finite"),
    (_set(B0 + ["score"], float("inf")), r"boxes\[0\]\.score: non-finite number inf"),
    (_set(B0 + ["score"], "high"), r"score: expected number, got string"),
    (_set(B0 + ["category"], 6), r"category: expected string, got integer"),
    (_set(["views", 0, "view"], "0"), r"views\[0\] \(shard .*\)\.view: expected integer"),
    (_set(["views", 0, "view"], -1), r"view: -1 is below the minimum 0"),
    (_set(["views", 0, "shard"], "nope/1"),
     r"views\[0\] \(shard 'nope/1', view 0\): unknown shard"),
    (_set(["views", 0, "view"], 5), r"view 5\): view out of range \(the shard has 5 views\)"),
    (lambda d: d["views"].append(dict(d["views"][0])), r"views\[15\] .*listed twice"),
])
def test_schema_errors(bench, tmp_path, fn, pattern):
    doc = _mutate(perfect(bench), fn)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))  # NaN / Infinity are written as JSON extensions
    with pytest.raises(PredictionsError, match=pattern) as info:
        score_predictions(path, bench, "test-scenes")
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(str(path))


def test_unreadable_predictions_file(bench, tmp_path):
    path = tmp_path / "p.json"
    path.write_text("{views: ")
    with pytest.raises(PredictionsError, match="not valid JSON"):
        score_predictions(path, bench)
    with pytest.raises(NerfLocBenchError, match="unknown split"):
        score_predictions({"views": []}, bench, "tests")


def test_ignore_rule(tmp_path):
    """A gt box whose centre projects outside the fine image is ignored: not counted, and a
    prediction on it is dropped (perfect predictions keep AP 1); one behind the camera too."""
    b = make_fake_bench(tmp_path / "b", clips=1, views=3, splits=["test-scenes"], seed=11)
    shard = next((b / "shards").glob("*.h5"))
    with h5py.File(shard, "r+") as f:
        gt = f["views/gt_corners"][()]
        gt[0, 0] += np.array([5.0, 0.0, 0.0], np.float32)  # far right of the image
        gt[1, 0] -= np.array([0.0, 0.0, gt[1, 0, 0, 2] + 1.0], np.float32)  # behind
        f["views/gt_corners"][...] = gt
    gts, _ = load_ground_truth(b, "test-scenes")
    assert gts[0].gt_ignore[0] and gts[1].gt_ignore[0] and not gts[2].gt_ignore.any()
    doc = perfect(b)
    m = score_predictions(doc, b, "test-scenes").metrics
    n_obj = gts[0].gt_corners.shape[0]
    assert m["num_gt_ignored"] == 2 and m["num_gt"] == 3 * n_obj - 2
    assert all(v == 1.0 for v in m["mAP"].values())
    # objectron has no ignore rule but its own: a view whose only box has its centre outside
    # the image (or behind the camera) takes no part, and adds no instance
    assert n_obj == 1
    om = score_predictions(doc, b, "test-scenes", "objectron").metrics
    assert om["num_gt"] == 1 and om["num_gt_ignored"] == 2


def test_symmetric_block(bench):
    """A cup prediction turned 90 degrees about its own y axis: the plain IoU drops, the
    symmetric one is 1; reported in its own block, the plain one unchanged."""
    doc = perfect(bench)
    turned = 0
    for v in doc["views"]:
        for b in v["boxes"]:
            if b["category"] == "cup":
                rot, centre, scale = box_from_corners(np.asarray(b["corners"]))
                quarter = np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])
                c = np.asarray(corners_from_box(rot @ quarter, centre, scale))[1:]
                b["corners"] = b["fitted_corners"] = c.tolist()
                turned += 1
    assert turned
    m = score_predictions(doc, bench, "test-scenes", symmetric=True).metrics
    sym = m["symmetric"]
    assert sym["symmetric_classes"] == ["bottle", "cup"]
    assert m["per_class"]["cup"]["0.9"] < 1.0
    assert all(v == pytest.approx(1.0) for v in sym["per_class"]["cup"].values())
    assert sym["per_class"]["chair"] == m["per_class"]["chair"]
    plain = score_predictions(doc, bench, "test-scenes").metrics
    assert plain["mAP"] == m["mAP"] and plain["symmetric"] is None
    table = format_table(m)
    assert "cup (sym)" in table and "mAP (sym)" in table
    assert "sym_AP@0.5" in per_class_frame(m).columns


def _count_ground_truth_reads(monkeypatch) -> list:
    """Patch scoring's ground-truth loader to record each call; returns the list of calls."""
    import nerflocbench.evaluation.scoring as scoring_mod
    reads = []
    real_load = scoring_mod.load_ground_truth

    def counted_load(*args, **kw):
        reads.append(args)
        return real_load(*args, **kw)

    monkeypatch.setattr(scoring_mod, "load_ground_truth", counted_load)
    return reads


def test_refined_block(bench, monkeypatch):
    import nerflocbench.evaluation.refine as refine_mod
    calls = []

    def refine_predictions(views, bench_dir, split, **kw):  # refined = the gt boxes
        calls.append((len(views), split, kw.get("fields_dir")))
        good = {(v["shard"], v["view"]): v for v in perfect(bench)["views"]}
        out = []
        for v in views:
            boxes = [{**b, "corners": g["fitted_corners"], "fitted_corners": g["fitted_corners"],
                      "refined": True}
                     for b, g in zip(v["boxes"], good[(v["shard"], v["view"])]["boxes"])]
            out.append({**v, "boxes": boxes})
        return out

    monkeypatch.setattr(refine_mod, "refine_predictions", refine_predictions)
    doc, _ = noisy(bench, seed=2)
    for v, g in zip(doc["views"], perfect(bench)["views"]):  # one box per gt, raw = shifted
        v["boxes"] = [{"corners": (np.asarray(b["corners"]) + 0.15).tolist(),
                       "category": b["category"], "score": 0.8} for b in g["boxes"]]
    reads = _count_ground_truth_reads(monkeypatch)
    res = score_predictions(doc, bench, "test-scenes", refine=True)
    assert len(reads) == 1              # the refined predictions reuse the ground truth
    m = res.metrics
    assert calls == [(15, "test-scenes", None)] and m["refined"]["fields"] is None
    assert m["refined"]["mAP"]["0.9"] == 1.0 and m["mAP"]["0.9"] < 1.0
    assert m["mAP"] == score_predictions(doc, bench, "test-scenes").metrics["mAP"]
    assert res.refined.predictions[0]["boxes"][0]["refined"] is True
    assert res.refined.accumulation.pr_curves()           # the refined PR arrays, for reports
    assert "after test-time refinement" in format_table(m)
    # against fields kept elsewhere (--refine-fields): passed on, recorded, labelled
    from nerflocbench.evaluation.leaderboard import _refined_label
    other = score_predictions(doc, bench, "test-scenes", refine=True,
                              refine_fields="/data/sharp_fields/")
    assert calls[-1][2] == "/data/sharp_fields/"
    assert other.metrics["refined"]["fields"] == "/data/sharp_fields/"
    assert _refined_label(other.metrics["refined"]) == "yes (fields: sharp_fields)"
    assert _refined_label(m["refined"]) == "yes"
    # refining against tiny-preset fits (too coarse) says so, once, naming the way out
    assert not any("tiny-preset" in w for w in m["warnings"])
    import json
    from nerflocbench.dataset.layout import BenchLayout
    entry = next(e for e in json.loads((Path(bench) / "manifest.json").read_text())["shards"]
                 if e["clip_id"] == doc["views"][0]["shard"])
    meta = BenchLayout(bench).field_path(entry["file"]).parent / "metrics.json"
    meta.parent.mkdir(parents=True, exist_ok=True)
    meta.write_text(json.dumps({"preset": "tiny"}))
    warned = score_predictions(doc, bench, "test-scenes", refine=True).metrics["warnings"]
    assert [w for w in warned if "tiny-preset" in w] == [
        next(w for w in warned if "tiny-preset" in w)]
    assert "--refine-fields" in warned[-1] and entry["clip_id"] in warned[-1]
    assert "--preset refine --fields-dir DIR" in warned[-1]   # the preset made for it
    sharp = score_predictions(doc, bench, "test-scenes", refine=True,
                              refine_fields="/data/sharp_fields/").metrics["warnings"]
    assert not any("tiny-preset" in w for w in sharp)
    meta.write_text(json.dumps({"preset": "default"}))
    assert not any("tiny-preset" in w for w in score_predictions(
        doc, bench, "test-scenes", refine=True).metrics["warnings"])
    meta.unlink()


def test_a_checkpoint_scoring_reads_the_ground_truth_once(bench, checkpoint, monkeypatch):
    reads = _count_ground_truth_reads(monkeypatch)
    res = score_checkpoint(checkpoint, bench, "test-scenes", device="cpu")
    assert len(reads) == 1 and res.metrics["num_views"] == 15


def test_batch_size_does_not_change_scores(bench, checkpoint):
    one = score_checkpoint(checkpoint, bench, "test-scenes", batch_size=1, device="cpu")
    three = score_checkpoint(checkpoint, bench, "test-scenes", batch_size=3, device="cpu")
    for key in ("mAP", "average", "per_class", "recall", "num_predictions", "num_gt"):
        assert one.metrics[key] == three.metrics[key], key
    assert one.metrics["num_predictions"] == 15 * 10  # top_k of the checkpoint config
    for a, b in zip(one.predictions, three.predictions):
        assert (a["shard"], a["view"]) == (b["shard"], b["view"])
        np.testing.assert_allclose([x["score"] for x in a["boxes"]],
                                   [x["score"] for x in b["boxes"]], atol=1e-5)
        np.testing.assert_allclose([x["fitted_corners"] for x in a["boxes"]],
                                   [x["fitted_corners"] for x in b["boxes"]], atol=1e-4)


def test_metrics_json_has_every_key(bench, checkpoint, tmp_path):
    res = score_checkpoint(checkpoint, bench, "test-scenes", protocol="ranked", device="cpu",
                           symmetric=True)
    paths = save_result(res, tmp_path / "out", figures=True, num_qualitative=2)
    m = json.loads(paths["metrics"].read_text())
    for key in load_json_schema("metrics.schema.json")["required"]:
        assert key in m, key
    assert m["protocol"] == "ranked" and m["split"] == "test-scenes"
    assert m["thresholds"] == THRESHOLDS
    assert list(m["mAP"]) == [format(t, "g") for t in THRESHOLDS]
    assert all(0.0 <= v <= 1.0 for v in m["mAP"].values())
    assert m["average"] == pytest.approx(np.mean(list(m["mAP"].values())))
    assert set(m["per_class"]) >= {"cup", "chair", "book"} & set(m["per_class"])
    assert m["num_views"] == 15 and m["num_gt"] > 0 and set(m["recall"]) == set(m["mAP"])
    assert m["manifest_hash"] == manifest_hash(bench)
    assert m["checkpoint_hash"] == sha256_file(checkpoint)
    assert (m["method"], m["modality"], m["fusion"], m["streams"], m["head"]) == \
        ("nerfloc", "X", "attention", "both", "box")     # the tiny preset's
    assert len(m["config_hash"]) == 64 and m["toolkit_version"] == "0.1.0"
    assert m["git_commit"] is None or len(m["git_commit"]) >= 7
    assert m["date"].endswith("+00:00") and m["symmetric"]["symmetric_classes"]
    assert m["dataset_schema_version"] >= 1
    preds = json.loads(paths["predictions"].read_text())["views"]
    assert len(preds) == 15 and np.asarray(preds[0]["boxes"][0]["corners"]).shape == (8, 3)
    out = tmp_path / "out"
    assert (out / "per_class.csv").is_file()
    assert sorted(p.name for p in (out / "pr_curves").glob("*.png"))
    assert len(list((out / "qualitative").glob("*.png"))) == 2
    assert list((out / "pr_curves_symmetric").glob("pr_cup.png"))


def test_clip_segment_and_box_projection():
    seg = clip_segment([-10, 5], [30, 5], 20, 10)
    np.testing.assert_allclose(seg, [[0, 5], [20, 5]])
    assert clip_segment([-5, -5], [-1, 30], 20, 10) is None
    np.testing.assert_allclose(clip_segment([1, 1], [2, 3], 20, 10), [[1, 1], [2, 3]])
    k = np.array([[10.0, 0, 10], [0, 10.0, 5], [0, 0, 1]])
    box = np.asarray(corners_from_box(np.eye(3), np.array([0, 0, 2.0]), np.ones(3) * 0.5))
    segs = box_segments_2d(box, k, 20, 10)
    assert len(segs) == 12
    pts = np.concatenate(segs)
    assert pts[:, 0].min() >= 0 and pts[:, 0].max() <= 20 and pts[:, 1].max() <= 10
    behind = box.copy()
    behind[..., 2] *= -1
    assert box_segments_2d(behind, k, 20, 10) == []
    crossing = np.asarray(corners_from_box(np.eye(3), np.array([0, 0, 0.2]), np.ones(3)))
    for s in box_segments_2d(crossing, k, 20, 10):  # cut at the near plane, clipped
        assert np.all(np.isfinite(s)) and s[:, 0].min() >= 0 and s[:, 0].max() <= 20


def test_cli_score_predictions(bench, tmp_path):
    path = tmp_path / "predictions.json"
    path.write_text(json.dumps(perfect(bench)))
    out = tmp_path / "cli"
    runner = CliRunner()
    res = runner.invoke(main, ["score", "--predictions", str(path), "--bench", str(bench),
                               "--split", "test-scenes", "--symmetric", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "mAP" in res.output and "100.00" in res.output and "cup (sym)" in res.output
    m = json.loads((out / "metrics.json").read_text())
    assert m["mAP"]["0.5"] == 1.0 and m["checkpoint_hash"] is None
    assert m["predictions_hash"] == sha256_file(path)
    assert (out / "per_class.csv").is_file() and list((out / "qualitative").glob("*.png"))
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(_mutate(perfect(bench), _set(B0 + ["corners"], [[0, 0, 1]]))))
    res = runner.invoke(main, ["score", "--predictions", str(bad), "--bench", str(bench),
                               "--out", str(tmp_path / "x")])
    assert res.exit_code == 1 and "expected 8 items, got 1" in res.output
    assert len(res.output.strip().splitlines()) == 1
    res = runner.invoke(main, ["score", "--bench", str(bench)])
    assert res.exit_code == 2 and "exactly one of --checkpoint and --predictions" in res.output


def test_cli_score_checkpoint(bench, checkpoint, tmp_path):
    runner = CliRunner()
    out = tmp_path / "s"
    args = ["score", "--method", "nerfloc", "--checkpoint", str(checkpoint), "--bench",
            str(bench), "--split", "test-scenes", "--out", str(out), "--batch-size", "4",
            "--device", "cpu", "--top-k", "3", "--protocol", "nerfloc-paper", "--no-figures"]
    res = runner.invoke(main, args)
    assert res.exit_code == 0, res.output
    m = json.loads((out / "metrics.json").read_text())
    assert m["protocol"] == "nerfloc-paper" and "0.25" in m["mAP"]
    assert m["num_predictions"] == 15 * 3 and m["method"] == "nerfloc"
    assert "AP@0.5" in res.output
    assert not (out / "pr_curves").exists()
    res = runner.invoke(main, args[:1] + ["--method", "no-such-method"] + args[3:])
    assert res.exit_code == 1 and "unknown method 'no-such-method'" in res.output


def test_a_file_cannot_choose_its_own_iou():
    """Issue: fitted_corners = c + 1.944 (gt[[3,0,6,1,7,5,4,2]] - c) once scored 100 % AP. The
    scorer fits the raw corners itself and refuses a fitted_corners that is not that fit."""
    from nerflocbench.evaluation.ground_truth import BenchIndex
    from nerflocbench.evaluation.predictions import check_predictions
    from nerflocbench.geometry.boxes import corners_from_box
    gt = np.asarray(corners_from_box(np.eye(3), [0.1, 0.0, 1.5], [0.3, 0.2, 0.1]))[1:]
    c = gt.mean(0)
    fake = c + 1.944 * (gt[[3, 0, 6, 1, 7, 5, 4, 2]] - c)
    index = BenchIndex(views={"s": 1}, in_split={("s", 0)}, classes=["cup"])
    doc = {"views": [{"shard": "s", "view": 0, "boxes": [
        {"corners": fake.tolist(), "fitted_corners": (c + 1.944 * (gt - c)).tolist(),
         "category": "cup", "score": 0.9}]}]}
    with pytest.raises(PredictionsError, match=r"views\[0\].*boxes\[0\]\.fitted_corners"):
        check_predictions(doc, index)
    del doc["views"][0]["boxes"][0]["fitted_corners"]
    preds, _ = check_predictions(doc, index)
    from nerflocbench.geometry.iou import iou_3d
    scored = preds[("s", 0)].fitted[0]
    centre = scored.mean(0)
    iou = float(iou_3d(np.concatenate([centre[None], scored])[None],
                       np.concatenate([c[None], gt])[None])[0])
    assert iou < 0.2, iou              # what the points really are, not 1.0
    # a consistent fitted_corners (our own writer's) is accepted
    doc["views"][0]["boxes"][0]["fitted_corners"] = scored.tolist()
    check_predictions(doc, index)


@pytest.mark.parametrize("mutate,message", [
    (lambda b: b["corners"][0].__setitem__(0, 10 ** 400), "integer out of range"),
    (lambda b: b["corners"][0].__setitem__(1, True), "expected number, got boolean"),
    (lambda b: b.__setitem__("category", "cup\x00"), "non-printable"),
    (lambda b: b.__setitem__("score", 10 ** 400), "integer out of range"),
])
def test_numbers_are_numbers_and_strings_printable(bench, mutate, message):
    """Issue: 10**400 gave an OverflowError traceback, `true` among corners was read as 1.0,
    a NUL in a category name reached per_class.csv. Each is now a one-line PredictionsError."""
    doc = perfect(bench)
    i = next(i for i, v in enumerate(doc["views"]) if v["boxes"])
    mutate(doc["views"][i]["boxes"][0])
    with pytest.raises(PredictionsError, match=message) as info:
        score_predictions(doc, bench, "test-scenes")
    assert "\n" not in str(info.value) and f"views[{i}]" in str(info.value)


# --------------------------------------------------------------------------------------------
# score --symmetric end to end (issue 29, 9c): the same predicted cups with their corners
# labelled differently (the same physical boxes) score the same symmetric AP
# --------------------------------------------------------------------------------------------
_SIGNS = np.array([[(k >> 2) & 1, (k >> 1) & 1, k & 1] for k in range(8)]) * 2 - 1
# new x = old y, new y = old z, new z = old x: the labelled +y lies across the cup's axis
SIDEWAYS = np.array([[0.0, 1, 0], [0, 0, 1], [1, 0, 0]])


def relabel(corners8, q):
    return corners8[(((_SIGNS @ q) > 0) * [4, 2, 1]).sum(1)]


#: The bench of the test below: two views per clip (the file's bench has five).
SYMMETRIC_BENCH = dict(clips=6, views=2, splits=["train", "train", "val"] + ["test-scenes"] * 3,
                       seed=5)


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


@pytest.mark.parametrize("bench", [SYMMETRIC_BENCH], indirect=True)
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
