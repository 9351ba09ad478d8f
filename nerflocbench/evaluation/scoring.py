"""The scoring harness behind ``nerflocbench score``: ground truth of a split, predictions
(from a checkpoint or a user's ``predictions.json``), IoUs, protocols, ``metrics.json``.

Pipeline (:func:`score_predictions`, :func:`score_checkpoint`):

1. Ground truth (:func:`load_ground_truth`): the views of the split in dataset order (the split
   rules of :mod:`nerflocbench.dataset.splits` through
   :class:`~nerflocbench.dataset.torch_dataset.NeRFLocDataset`, poor NeRF fits excluded as
   there), their gt keypoints (G, 9, 3) in the view's camera frame (metres), class names, and
   the ignore mask of ``EVALUATION.md`` (centre behind the camera or projecting outside the
   fine image), computed by :func:`nerflocbench.training.detections.gt_ignore`, the rule the
   trainer's validation uses.
2. Predictions in the shared format (``data_specs/predictions.schema.json``), validated by hand
   against that schema (one-line errors naming the entry), then against the benchmark
   (unknown shard, view out of range, duplicate views). The raw ``corners`` are the
   submission: the scorer fits every set to its nearest true box itself
   (:func:`~nerflocbench.geometry.boxes.box_from_corners`) and scores that; a file's
   ``fitted_corners`` are only checked against that fit (to 1e-6 m) and a disagreeing one is
   refused naming the view and box, so a file cannot choose its own IoU. Views of the split missing from the
   file are views without predictions; entries for views outside the split are skipped
   (counted in ``num_views_outside_split``).
3. IoUs (:func:`pair_ious`) of same-class pairs whose bounding spheres meet, in one batched
   exact-IoU call; with ``symmetric`` a second set where the symmetric classes (cup, bottle)
   use :func:`~nerflocbench.geometry.iou.symmetric_iou_3d` - reported as its own block
   (``metrics["symmetric"]``), never replacing the plain one.
4. :func:`nerflocbench.evaluation.evaluate` with those IoUs, plus the run's metadata.

``metrics.json`` (``data_specs/metrics.schema.json``): everything :func:`evaluate` returns
(AP as fractions), ``split``, ``manifest_hash``, ``dataset_schema_version``,
``checkpoint_hash``, ``method`` / ``modality`` / ``fusion`` / ``streams`` / ``head`` /
``config_hash`` of the checkpoint's config, ``toolkit_version``, ``date`` (UTC ISO 8601),
``git_commit``, and the optional ``symmetric`` and ``refined`` blocks.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import inspect
import json
import os
import subprocess
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from .. import __version__
from ..errors import NerfLocBenchError
from ..schemas import load_json_schema
from ..schemas import validate_against_schema as _validate
from .ap import EvaluationError
from .protocols import evaluate, get_protocol


def validate_against_schema(doc, schema, where: str, error: type[Exception] = EvaluationError):
    """:func:`nerflocbench.schemas.validate_against_schema` raising scoring's error type."""
    _validate(doc, schema, where, error)

__all__ = [
    "SCORING_SPLITS", "SYMMETRIC_CLASSES", "METRICS_FORMAT", "METRICS_VERSION",
    "PredictionsError", "GroundTruthView", "ScoreResult",
    "load_json_schema", "validate_against_schema", "load_ground_truth", "read_predictions_file",
    "check_predictions", "build_records", "pair_ious", "score_records", "score_predictions",
    "predict_split", "score_checkpoint", "save_result", "config_hash", "git_commit",
    "sha256_file", "run_metadata", "check_output_folder",
]

SCORING_SPLITS = ("train", "val", "test-scenes", "test-views", "all")
#: Classes whose symmetric IoU is reported (EVALUATION.md).
SYMMETRIC_CLASSES = ("bottle", "cup")
METRICS_FORMAT = "nerflocbench-metrics"
METRICS_VERSION = 1


class PredictionsError(EvaluationError):
    """A predictions file that does not follow the schema or does not fit the benchmark."""


# --------------------------------------------------------------------------------------------
# ground truth
# --------------------------------------------------------------------------------------------
@dataclass
class GroundTruthView:
    """Ground truth of one view: ``gt_corners`` (G, 9, 3) keypoints (centre first, Objectron
    order) in the view's OpenCV camera frame, metres; ``gt_categories`` (G,) class names;
    ``gt_ignore`` (G,) bool (EVALUATION.md); ``K`` (3, 3) fine-stream intrinsics, pixels;
    ``height``, ``width`` of the fine image, pixels; ``file`` the shard, relative to the bench."""

    shard: str
    view: int
    file: str
    gt_corners: np.ndarray
    gt_categories: list[str]
    gt_ignore: np.ndarray
    K: np.ndarray
    height: int
    width: int
    gt_visibility: np.ndarray | None = None   # (G,) fraction of corners in the fine image


@dataclass
class BenchIndex:
    """What the checks of a predictions file need: ``views`` per clip id (all shards of the
    manifest), ``in_split`` the (clip id, view) keys of the scored views, ``classes`` known."""

    views: dict[str, int]
    in_split: set
    classes: set


def _check_split(split: str) -> None:
    if split not in SCORING_SPLITS:
        raise NerfLocBenchError(f"unknown split {split!r}; choose one of "
                                f"{', '.join(SCORING_SPLITS)}")


def load_ground_truth(bench_dir: str | os.PathLike, split: str = "test-scenes",
                      exclude_poor_fits: bool = True) -> tuple[list[GroundTruthView], dict]:
    """Ground truth of the views of ``split``, in dataset order.

    Returns ``(views, info)`` with ``info`` = ``{"manifest_hash", "schema_version",
    "index": BenchIndex, "excluded_poor_fits": [clip ids]}``.
    """
    import torch

    from ..dataset.manifest import manifest_hash
    from ..dataset.shards import OBJECTRON_CLASSES, nonfinite_problems, open_shard
    from ..dataset.torch_dataset import NeRFLocDataset
    from ..training.detections import gt_ignore

    _check_split(split)
    ds = NeRFLocDataset(bench_dir, split, streams=("fine",), modality="C",
                        exclude_poor_fits=exclude_poor_fits)
    manifest = ds.manifest
    by_file: dict[str, list[tuple[str, int]]] = {}
    for file, clip_id, v in ds.items:
        by_file.setdefault(file, []).append((clip_id, v))
    cache: dict[str, dict] = {}
    classes: set = set(OBJECTRON_CLASSES)
    for file in by_file:
        with open_shard(Path(bench_dir) / file) as sh:
            bad = nonfinite_problems(sh)
            if bad:
                raise NerfLocBenchError(f"{sh.path}: {'; '.join(bad)}: the ground truth cannot "
                                        f"be scored")
            corners = np.asarray(sh["views/gt_corners"][()], dtype=np.float64)  # (V, O, 9, 3)
            kmats = np.asarray(sh["views/fine/K"][()], dtype=np.float64)  # (V, 3, 3)
            h, w = sh["views/fine/rgb"].shape[1:3]
            vis = np.asarray(sh["views/gt_visibility"][()], dtype=np.float64)  # (V, O)
            names = list(sh.classes) if "classes" in sh.attrs else list(OBJECTRON_CLASSES)
            ids = np.asarray(sh["objects/category_id"][()], dtype=np.int64)
        cats = [names[i] if 0 <= i < len(names) else str(int(i)) for i in ids]
        classes.update(cats)
        if corners.shape[1]:
            batch = {"gt_corners": torch.from_numpy(corners), "fine_K": torch.from_numpy(kmats),
                     "fine_rgb": torch.empty(corners.shape[0], h, w, 0)}
            ign = gt_ignore(batch).numpy().astype(bool)  # (V, O)
        else:
            ign = np.zeros(corners.shape[:2], bool)
        cache[file] = {"corners": corners, "K": kmats, "hw": (int(h), int(w)), "cats": cats,
                       "ignore": ign, "vis": vis}
    views = []
    for file, clip_id, v in ds.items:
        c = cache[file]
        views.append(GroundTruthView(clip_id, int(v), file, c["corners"][v], list(c["cats"]),
                                     c["ignore"][v], c["K"][v], *c["hw"], c["vis"][v]))
    index = BenchIndex({e["clip_id"]: int(e["views"]) for e in manifest["shards"]},
                       {(g.shard, g.view) for g in views}, classes)
    excluded = [e["clip_id"] for e in manifest["shards"]
                if exclude_poor_fits and e.get("poor_fit")]
    return views, {"manifest_hash": manifest_hash(bench_dir),
                   "schema_version": manifest.get("schema_version"), "index": index,
                   "excluded_poor_fits": excluded}


# --------------------------------------------------------------------------------------------
# predictions
# --------------------------------------------------------------------------------------------
def read_predictions_file(path: str | os.PathLike) -> dict:
    """Parse a ``predictions.json`` (not yet validated); one-line errors for unreadable files."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise PredictionsError(f"{path}: cannot read ({exc.strerror or exc})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise PredictionsError(f"{path}: not valid JSON ({exc})") from None


@dataclass
class _ViewPreds:
    corners: np.ndarray            # (P, 8, 3) raw, metres
    fitted: np.ndarray             # (P, 8, 3) the scorer's fit of ``corners``, metres
    given: np.ndarray              # (P, 8, 3) the file's fitted_corners (NaN where absent)
    categories: list[str]
    scores: np.ndarray             # (P,)
    extra: list[dict] = field(default_factory=list)  # other keys of each box (raw_corners...)


def check_predictions(doc, index: BenchIndex, where: str = "predictions.json",
                      top_k: int | None = None) -> tuple[dict, dict]:
    """Validate a predictions document and normalise it.

    Args:
        doc: the parsed file (``{"views": [...]}``) or its ``views`` list.
        index: from :func:`load_ground_truth`.
        top_k: keep each view's ``top_k`` highest-scoring boxes (stable; None = all).

    Returns:
        ``(preds, stats)``: ``preds`` maps ``(clip id, view)`` of the split to
        :class:`_ViewPreds` (fitted corners filled in); ``stats`` has
        ``num_views_outside_split``, ``unknown_categories`` {name: count}, ``meta``.

    Raises:
        PredictionsError: one line naming the entry - schema deviations (missing keys, wrong
        types, wrong corner shape, non-finite values), unknown shard, view out of range,
        a view listed twice, ``fitted_corners`` that are not the fit of the box's ``corners``.
    """
    fit_tol = 1e-6
    if isinstance(doc, list):
        doc = {"views": doc}
    validate_against_schema(doc, "predictions.schema.json", where, PredictionsError)
    preds: dict[tuple[str, int], _ViewPreds] = {}
    seen: set = set()
    outside = 0
    unknown: dict[str, int] = {}
    to_fit = []
    for i, v in enumerate(doc["views"]):
        shard, view = v["shard"], int(v["view"])
        label = f"{where}: views[{i}] (shard {shard!r}, view {view})"
        if shard not in index.views:
            raise PredictionsError(f"{label}: unknown shard (not in the benchmark's manifest)")
        if view >= index.views[shard]:
            raise PredictionsError(f"{label}: view out of range (the shard has "
                                   f"{index.views[shard]} views)")
        if (shard, view) in seen:
            raise PredictionsError(f"{label}: this view is listed twice")
        seen.add((shard, view))
        if (shard, view) not in index.in_split:
            outside += 1
            continue
        boxes = v["boxes"]
        if top_k is not None and len(boxes) > top_k:
            order = sorted(range(len(boxes)), key=lambda j: -float(boxes[j]["score"]))
            boxes = [boxes[j] for j in sorted(order[:top_k])]
        n = len(boxes)
        corners = np.asarray([b["corners"] for b in boxes], dtype=np.float64).reshape(n, 8, 3)
        given = np.full((n, 8, 3), np.nan)
        for j, b in enumerate(boxes):
            if "fitted_corners" in b:
                given[j] = np.asarray(b["fitted_corners"], dtype=np.float64).reshape(8, 3)
        cats = [b["category"] for b in boxes]
        for c in cats:
            if c not in index.classes:
                unknown[c] = unknown.get(c, 0) + 1
        extra = [{k: b[k] for k in b if k not in ("corners", "fitted_corners", "category",
                                                   "score")} for b in boxes]
        vp = _ViewPreds(corners, np.zeros((n, 8, 3)), given, cats,
                        np.asarray([b["score"] for b in boxes], dtype=np.float64).reshape(n),
                        extra)
        preds[(shard, view)] = vp
        to_fit.append((label, vp))
    if to_fit:  # one batched fit of every submitted corner set
        fit = _fit_boxes(np.concatenate([vp.corners for _, vp in to_fit]))
        start = 0
        for label, vp in to_fit:
            k = len(vp.corners)
            vp.fitted = fit[start:start + k]
            start += k
            err = np.abs(vp.given - vp.fitted).max(axis=(1, 2)) if k else np.zeros(0)
            bad = np.flatnonzero(err > fit_tol)             # NaN (absent) never compares >
            if bad.size:
                j = int(bad[0])
                raise PredictionsError(
                    f"{label}: boxes[{j}].fitted_corners is not the true box fitted to its "
                    f"corners (off by {err[j]:.3g} m); the scorer fits corners itself: drop "
                    f"fitted_corners or give that fit")
    meta = doc.get("meta") if isinstance(doc.get("meta"), dict) else {}
    return preds, {"num_views_outside_split": outside, "unknown_categories": unknown,
                   "meta": meta}


def _fit_boxes(corners: np.ndarray) -> np.ndarray:
    """(P, 8, 3) raw corners -> (P, 8, 3) corners of the nearest true boxes, metres."""
    from ..geometry.boxes import box_from_corners, corners_from_box
    if len(corners) == 0:
        return corners.reshape(0, 8, 3)
    return np.asarray(corners_from_box(*box_from_corners(corners)))[:, 1:]


def build_records(gt: Sequence[GroundTruthView], preds: Mapping) -> list[dict]:
    """Per-view records for :func:`~nerflocbench.evaluation.evaluate`, in ground-truth order:
    ``shard``, ``view``, ``gt_corners`` (G, 9, 3), ``gt_categories``, ``gt_ignore``,
    ``pred_corners`` (P, 8, 3) fitted, ``raw_corners`` (P, 8, 3), ``pred_categories``,
    ``pred_scores`` (P,), ``K`` (3, 3), ``height``, ``width``, ``gt_visibility`` (G,) (None
    when unknown: every box visible), ``file``. A view without an
    entry in ``preds`` gets P = 0."""
    records = []
    empty = np.zeros((0, 8, 3))
    for g in gt:
        p = preds.get((g.shard, g.view))
        records.append({
            "shard": g.shard, "view": g.view, "file": g.file,
            "gt_corners": g.gt_corners, "gt_categories": g.gt_categories,
            "gt_ignore": g.gt_ignore, "K": g.K, "height": g.height, "width": g.width,
            "gt_visibility": g.gt_visibility,
            "pred_corners": p.fitted if p is not None else empty,
            "raw_corners": p.corners if p is not None else empty,
            "pred_categories": p.categories if p is not None else [],
            "pred_scores": p.scores if p is not None else np.zeros(0),
            "pred_extra": p.extra if p is not None else [],
        })
    return records


def records_to_predictions(records: Sequence[Mapping]) -> list[dict]:
    """The ``views`` list of ``predictions.json`` for every view of the records (also those
    without boxes): raw ``corners``, scored ``fitted_corners``, ``category``, ``score``."""
    out = []
    for r in records:
        boxes = []
        extra = r.get("pred_extra") or [{}] * len(r["pred_categories"])
        for raw, fit, cat, s, ex in zip(r["raw_corners"], r["pred_corners"],
                                        r["pred_categories"], r["pred_scores"], extra):
            boxes.append({"corners": np.asarray(raw, float).tolist(),
                          "fitted_corners": np.asarray(fit, float).tolist(),
                          "category": str(cat), "score": float(s), **ex})
        out.append({"shard": r["shard"], "view": int(r["view"]), "boxes": boxes})
    return out


# --------------------------------------------------------------------------------------------
# IoU and scoring
# --------------------------------------------------------------------------------------------
def pair_ious(records: Sequence[Mapping], symmetric_classes: Sequence[str] = ()
              ) -> list[np.ndarray]:
    """(P, G) IoU of each fitted prediction with each gt box of the same class, per record.

    Pairs of different classes, and pairs whose bounding spheres (centre = mean of the 8
    corners, radius = farthest corner, metres) do not meet, are 0 (they cannot overlap).
    The other pairs of all views go to :func:`~nerflocbench.geometry.iou.iou_3d` in one call;
    pairs of a class in ``symmetric_classes`` use
    :func:`~nerflocbench.geometry.iou.symmetric_iou_3d` (best over 100 turns of the
    prediction about its own +y axis) instead.
    """
    from ..geometry.iou import iou_3d, symmetric_iou_3d

    sym = set(symmetric_classes)
    out, jobs = [], []
    for k, r in enumerate(records):
        pc, gc = r["pred_categories"], r["gt_categories"]
        m = np.zeros((len(pc), len(gc)))
        out.append(m)
        if not len(pc) or not len(gc):
            continue
        pred = np.asarray(r["pred_corners"], np.float64)[:, -8:]
        gt = np.asarray(r["gt_corners"], np.float64)[:, -8:]
        same = np.asarray(pc, dtype=object)[:, None] == np.asarray(gc, dtype=object)[None, :]
        ca, cb = pred.mean(axis=1), gt.mean(axis=1)
        ra = np.linalg.norm(pred - ca[:, None], axis=-1).max(axis=1)
        rb = np.linalg.norm(gt - cb[:, None], axis=-1).max(axis=1)
        dist = np.linalg.norm(ca[:, None] - cb[None], axis=-1)
        rows, cols = np.nonzero(same & (dist < (ra[:, None] + rb[None]) * (1 + 1e-9)))
        if rows.size:
            is_sym = np.asarray([gc[c] in sym for c in cols], dtype=bool)
            jobs.append((k, rows, cols, is_sym, pred, gt))
    if not jobs:
        return out
    for want_sym in (False, True):
        sel = [(k, r[s == want_sym], c[s == want_sym], p, g) for k, r, c, s, p, g in jobs]
        sel = [j for j in sel if j[1].size]
        if not sel:
            continue
        a = np.concatenate([p[r] for _, r, _, p, _ in sel])
        b = np.concatenate([g[c] for _, _, c, _, g in sel])
        fn = symmetric_iou_3d if want_sym else iou_3d
        values = np.clip(np.asarray(fn(a, b), dtype=np.float64), 0.0, 1.0)
        values = np.nan_to_num(values, nan=0.0)
        start = 0
        for k, r, c, _, _ in sel:
            out[k][r, c] = values[start:start + r.size]
            start += r.size
    return out


def score_records(records: list[dict], protocol: str = "ranked",
                  thresholds: Sequence[float] | None = None, symmetric: bool = False) -> dict:
    """:func:`evaluate` of the records with IoUs from :func:`pair_ious`; sets
    ``record["ious"]`` (plain) and, with ``symmetric``, ``record["ious_symmetric"]``.

    Returns the evaluate dict, with ``"symmetric"``: the evaluate dict of the symmetric IoUs
    plus ``"symmetric_classes"`` (or None without ``symmetric``)."""
    get_protocol(protocol)
    for r, m in zip(records, pair_ious(records)):
        r["ious"] = m
    res = evaluate(records, protocol=protocol, thresholds=thresholds)
    res["symmetric"] = None
    if symmetric:
        sym_records = []
        for r, m in zip(records, pair_ious(records, SYMMETRIC_CLASSES)):
            r["ious_symmetric"] = m
            sym_records.append({**r, "ious": m})
        block = evaluate(sym_records, protocol=protocol, thresholds=thresholds)
        block["symmetric_classes"] = list(SYMMETRIC_CLASSES)
        res["symmetric"] = block
    return res


# --------------------------------------------------------------------------------------------
# run metadata
# --------------------------------------------------------------------------------------------
def sha256_file(path: str | os.PathLike) -> str:
    """Hex sha256 of a file's bytes (:func:`nerflocbench.dataset.manifest.file_sha256`, the
    checksum of the manifest and ``validate``)."""
    from ..dataset.manifest import file_sha256
    return file_sha256(Path(path))


def config_hash(config: Mapping | None) -> str | None:
    """sha256 of the canonical JSON (sorted keys, no spaces) of a training config."""
    if config is None:
        return None
    text = json.dumps(config, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()


@lru_cache(maxsize=1)
def git_commit() -> str | None:
    """``git rev-parse HEAD`` of the toolkit's source tree, or None (no git, not a checkout)."""
    src = Path(__file__).resolve().parent
    try:
        res = subprocess.run(["git", "rev-parse", "HEAD"], cwd=src, capture_output=True,
                             text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    text = res.stdout.strip()
    return text if res.returncode == 0 and len(text) >= 7 else None


def run_metadata(state: Mapping | None = None, checkpoint: str | os.PathLike | None = None,
                 meta: Mapping | None = None) -> dict:
    """Method, modality, fusion, streams, head, preset, config and config hash of a run, from a
    checkpoint dict (``state``) or a predictions file's ``meta``; ``checkpoint_hash``."""
    out = {k: None for k in ("method", "modality", "fusion", "streams", "head", "preset",
                             "config", "config_hash", "checkpoint_hash",
                             "train_manifest_hash")}
    if state is not None:
        cfg = state.get("config") or {}
        model = cfg.get("model") or {}
        out.update(method=cfg.get("method"), modality=model.get("modality"),
                   fusion=model.get("fusion"), streams=model.get("streams"),
                   head=model.get("head"), preset=cfg.get("preset"), config=cfg,
                   config_hash=config_hash(cfg), train_manifest_hash=state.get("manifest_hash"))
    if meta:
        for k in ("method", "modality", "fusion", "streams", "head", "preset", "config_hash"):
            if out[k] is None and isinstance(meta.get(k), str):
                out[k] = meta[k]
    if checkpoint is not None:
        out["checkpoint_hash"] = sha256_file(checkpoint)
    return out


# --------------------------------------------------------------------------------------------
# the harness
# --------------------------------------------------------------------------------------------
@dataclass
class ScoreResult:
    """``metrics`` (the content of ``metrics.json``), ``records`` (per-view records of the
    split with ``ious``), ``predictions`` (the ``views`` of ``predictions.json`` for the
    split) and, after ``--refine``, the same for the refined predictions (``refined``)."""

    metrics: dict
    records: list[dict]
    predictions: list[dict]
    bench_dir: str
    refined: "ScoreResult | None" = None


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat()


def _call_refine(views: list[dict], bench_dir, split: str, device: str | None) -> list[dict]:
    import importlib
    try:  # through sys.modules, so a replacement module (tests, plug-ins) is honoured
        refine_mod = importlib.import_module(f"{__package__}.refine")
    except ModuleNotFoundError as exc:
        if exc.name in (f"{__package__}.refine", "refine"):
            raise NerfLocBenchError(
                "--refine needs nerflocbench.evaluation.refine (test-time refinement against "
                "the NeRF density), which this installation does not have yet") from None
        raise
    fn = getattr(refine_mod, "refine_predictions", None)
    if fn is None:
        raise NerfLocBenchError("nerflocbench.evaluation.refine has no refine_predictions")
    kwargs = {}
    if device is not None and "device" in inspect.signature(fn).parameters:
        kwargs["device"] = device
    return fn(views, bench_dir, split, **kwargs)


def score_predictions(predictions, bench_dir: str | os.PathLike, split: str = "test-scenes",
                      protocol: str = "ranked", *, symmetric: bool = False,
                      top_k: int | None = None, thresholds: Sequence[float] | None = None,
                      refine: bool = False, device: str | None = None,
                      metadata: Mapping | None = None, source: str = "predictions.json",
                      _gt=None) -> ScoreResult:
    """Score predictions of any method against the ground truth of a split.

    Args:
        predictions: a ``predictions.json`` path, its parsed dict, or its ``views`` list.
        bench_dir: the benchmark (``manifest.json`` + ``shards/``).
        split: ``train``, ``val``, ``test-scenes`` (the leaderboard's), ``test-views``, ``all``.
        protocol: ``ranked`` (default), ``objectron`` or ``nerfloc-paper``.
        symmetric: also score with the symmetric IoU for cup and bottle (``metrics
            ["symmetric"]``).
        top_k: keep each view's ``top_k`` best-scored boxes (None: all).
        thresholds: override the protocol's IoU thresholds.
        refine: also score the predictions after
            ``nerflocbench.evaluation.refine.refine_predictions`` (``metrics["refined"]``).
        metadata: from :func:`run_metadata` (default: from the file's ``meta``).
        source: name used in error messages.

    Returns:
        :class:`ScoreResult`.
    """
    if isinstance(predictions, (str, os.PathLike)):
        source = str(predictions)
        doc = read_predictions_file(predictions)
    else:
        doc = predictions
    gt, info = _gt if _gt is not None else load_ground_truth(bench_dir, split)
    preds, stats = check_predictions(doc, info["index"], source, top_k)
    records = build_records(gt, preds)
    res = score_records(records, protocol, thresholds, symmetric)
    meta = dict(metadata) if metadata is not None else run_metadata(meta=stats["meta"])
    warnings = []
    if stats["unknown_categories"]:
        names = ", ".join(f"{k} ({v} boxes)"
                          for k, v in sorted(stats["unknown_categories"].items()))
        warnings.append(f"categories unknown to the benchmark (always false positives): {names}")
    if stats["num_views_outside_split"]:
        warnings.append(f"{stats['num_views_outside_split']} predicted views are not in split "
                        f"{split!r} and were skipped")
    missing = len(gt) - len(preds)
    if missing and len(preds):
        warnings.append(f"{missing} of the {len(gt)} views of the split have no entry in the "
                        f"predictions (scored as views without detections)")
    metrics = {"format": METRICS_FORMAT, "format_version": METRICS_VERSION, **res,
               "split": split, "manifest_hash": info["manifest_hash"],
               "dataset_schema_version": info["schema_version"],
               "excluded_poor_fits": info["excluded_poor_fits"],
               "num_views_outside_split": stats["num_views_outside_split"],
               "num_views_missing": missing, **meta, "toolkit_version": __version__,
               "date": _now(), "git_commit": git_commit(), "refined": None,
               "warnings": warnings}
    if isinstance(predictions, (str, os.PathLike)):
        metrics["predictions_hash"] = sha256_file(predictions)
    result = ScoreResult(metrics, records, records_to_predictions(records), str(bench_dir))
    if refine:
        refined_views = _call_refine(result.predictions, bench_dir, split, device)
        sub = score_predictions(refined_views, bench_dir, split, protocol, symmetric=symmetric,
                                thresholds=thresholds, metadata=meta,
                                source="refine_predictions output", _gt=(gt, info))
        result.refined = sub
        keep = ("protocol", "thresholds", "mAP", "average", "per_class", "recall",
                "per_class_recall", "num_views", "num_gt", "num_gt_ignored", "num_predictions",
                "per_class_num_gt", "classes_in_mean", "symmetric")
        metrics["refined"] = {k: sub.metrics[k] for k in keep}
    return result


def predict_split(checkpoint: str | os.PathLike, bench_dir: str | os.PathLike,
                  split: str = "test-scenes", *, method: str | None = None, batch_size: int = 8,
                  device: str = "auto", top_k: int | None = None,
                  num_workers: int = 0) -> tuple[list[dict], dict]:
    """Run a trained checkpoint over the views of a split.

    ``method`` (any method registered in the trainer's ``METHODS``) must be the checkpoint's;
    ``top_k`` defaults to the checkpoint config's. ``batch_size`` only changes speed: the model
    sees each view independently (eval mode), so a view's boxes do not depend on the others of
    its batch (up to float rounding of batched kernels, ~1e-7).

    Returns ``(views, state)``: predictions in the shared format (:func:`predict`) and the
    checkpoint dict.
    """
    import torch

    from ..dataset.torch_dataset import NeRFLocDataset, collate_views
    from ..training.detections import predict
    from ..training.trainer import (METHODS, STREAM_CHOICES, _load_plugins, check_bench_config,
                                    load_model, pick_device)

    _check_split(split)
    _load_plugins()
    if method is not None and method not in METHODS:
        raise NerfLocBenchError(f"unknown method {method!r}; registered: "
                                f"{', '.join(sorted(METHODS))}")
    if not Path(checkpoint).is_file():
        raise NerfLocBenchError(f"{checkpoint}: no such checkpoint")
    model, state = load_model(checkpoint)
    check_bench_config(state, bench_dir, str(checkpoint))
    cfg = state["config"]
    if method is not None and cfg["method"] != method:
        raise NerfLocBenchError(f"{checkpoint} is a {cfg['method']!r} checkpoint, not "
                                f"{method!r}")
    dev = pick_device(device)
    model.to(dev)
    mo = cfg["model"]
    ds = NeRFLocDataset(bench_dir, split, streams=STREAM_CHOICES[mo["streams"]],
                        modality=mo["modality"], downsample=cfg["train"].get("downsample", 1))
    try:
        if len(ds) == 0:
            return [], state
        loader = torch.utils.data.DataLoader(ds, batch_size=int(batch_size), shuffle=False,
                                             collate_fn=collate_views, num_workers=num_workers)
        views = predict(model, loader, device=dev,
                        top_k=int(top_k if top_k is not None else cfg.get("top_k", 10)))
    finally:
        ds.close()
    return views, state


def score_checkpoint(checkpoint: str | os.PathLike, bench_dir: str | os.PathLike,
                     split: str = "test-scenes", protocol: str = "ranked", *,
                     method: str | None = None, batch_size: int = 8, device: str = "auto",
                     top_k: int | None = None, symmetric: bool = False, refine: bool = False,
                     thresholds: Sequence[float] | None = None) -> ScoreResult:
    """:func:`predict_split` then :func:`score_predictions` (metadata from the checkpoint)."""
    get_protocol(protocol)
    gt = load_ground_truth(bench_dir, split)  # fail early on a bad bench or split
    views, state = predict_split(checkpoint, bench_dir, split, method=method,
                                 batch_size=batch_size, device=device, top_k=top_k)
    meta = run_metadata(state, checkpoint)
    return score_predictions(views, bench_dir, split, protocol, symmetric=symmetric,
                             thresholds=thresholds, refine=refine,
                             device=None if device == "auto" else device, metadata=meta,
                             source=f"predictions of {checkpoint}", _gt=gt)


def _json_default(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def _write_json(path: Path, doc) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1, default=_json_default, allow_nan=False))
    os.replace(tmp, path)


#: The files :func:`save_result` writes that an input could be (JSON documents).
OUTPUT_JSON_FILES = ("predictions.json", "metrics.json", "predictions_refined.json")


def check_output_folder(out_dir: str | os.PathLike, inputs: Mapping[str, str | os.PathLike]
                        ) -> None:
    """Refuse an output folder where :func:`save_result` would overwrite one of ``inputs``
    (option name -> path, e.g. ``{"--predictions": path}``): the same resolved path (``..``,
    symbolic links) or the same file (hard links). Raises :class:`NerfLocBenchError`."""
    out = Path(out_dir)
    for option, given in inputs.items():
        if given is None:
            continue
        src = Path(given)
        for name in OUTPUT_JSON_FILES:
            target = out / name
            same = target.resolve() == src.resolve()
            if not same and target.exists() and src.exists():
                try:
                    same = os.path.samefile(target, src)
                except OSError:
                    same = False
            if same:
                raise NerfLocBenchError(f"--out {out} would overwrite the {option} file {src} "
                                        f"(as {name}): choose another --out")


def save_result(result: ScoreResult, out_dir: str | os.PathLike, *, figures: bool = True,
                num_qualitative: int = 4) -> dict[str, Path]:
    """Write ``predictions.json``, ``metrics.json`` (validated against its schema),
    ``per_class.csv`` and, with ``figures``, PR curves and qualitative overlays (see
    :mod:`.reports`) to ``out_dir``; after ``--refine`` also ``predictions_refined.json``.
    Returns the paths written by name."""
    from ..training.detections import write_predictions
    from . import reports

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    validate_against_schema(result.metrics, "metrics.schema.json", "metrics.json")
    paths = {"predictions": write_predictions(out / "predictions.json", result.predictions)}
    metrics_path = out / "metrics.json"
    _write_json(metrics_path, result.metrics)
    paths["metrics"] = metrics_path
    if result.refined is not None:
        paths["predictions_refined"] = out / "predictions_refined.json"
        _write_json(paths["predictions_refined"], {"views": result.refined.predictions})
    paths.update(reports.write_reports(result, out, figures=figures,
                                       num_qualitative=num_qualitative))
    return paths
