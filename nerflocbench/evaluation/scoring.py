"""The scoring harness behind ``nerflocbench score``: ground truth of a split, predictions
(from a checkpoint or a user's ``predictions.json``), IoUs, protocols, ``metrics.json``.

Pipeline (:func:`score_predictions`, :func:`score_checkpoint`):

1. Ground truth, read once per scoring (:func:`~.ground_truth.load_ground_truth`): the views
   of the split in dataset order, their gt boxes, classes and ignore masks.
2. Predictions in the shared format (:mod:`.predictions`), checked against the schema and the
   benchmark, every corner set fitted to its nearest true box by the scorer
   (:func:`~.predictions.check_predictions`). Views of the split missing from the file are
   views without predictions; entries for views outside the split are skipped (counted in
   ``num_views_outside_split``).
3. IoUs (:func:`~.ious.pair_ious`) of same-class pairs whose bounding spheres meet, in one
   batched exact-IoU call; with ``symmetric`` a second set where the symmetric classes (cup,
   bottle) use :func:`~nerflocbench.geometry.iou.symmetric_iou_3d` - reported as its own block
   (``metrics["symmetric"]``), never replacing the plain one.
4. The protocol's three phases (:mod:`.protocols`: evaluate -> accumulate -> summarise) on
   those IoUs, plus the run's metadata (:mod:`.metadata`); the accumulated PR arrays stay in
   the :class:`ScoreResult` for the PR-curve figures (:mod:`.reports`).

``metrics.json`` (``data_specs/metrics.schema.json``): everything
:func:`~nerflocbench.evaluation.evaluate` returns (AP as fractions), ``split``,
``manifest_hash``, ``dataset_schema_version``, ``checkpoint_hash``, ``method`` / ``modality`` /
``fusion`` / ``streams`` / ``head`` / ``config_hash`` of the checkpoint's config,
``toolkit_version``, ``date`` (UTC ISO 8601), ``git_commit``, and the optional ``symmetric``
and ``refined`` blocks.
"""

from __future__ import annotations

import datetime as _dt
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Mapping, Sequence

import numpy as np

from .. import __version__
from ..atomic import write_json_atomic
from ..errors import NerfLocBenchError
from ..schemas import validate_against_schema as _validate
from .ap import EvaluationError
from .bootstrap import bootstrap_intervals
from .ground_truth import GroundTruthView, check_split, load_ground_truth
from .ious import pair_ious
from ..hashing import file_sha256
from .metadata import git_commit, run_metadata
from .predictions import check_predictions, read_predictions_file, records_to_predictions
from .protocols import Accumulation, accumulate, evaluate_matches, get_protocol, summarise

if TYPE_CHECKING:   # the scoring API accepts a loaded checkpoint (torch loads lazily)
    from ..training.checkpoint import Checkpoint


def validate_against_schema(doc, schema, where: str, error: type[Exception] = EvaluationError):
    """:func:`nerflocbench.schemas.validate_against_schema` raising scoring's error type."""
    _validate(doc, schema, where, error)


__all__ = [
    "SYMMETRIC_CLASSES", "METRICS_FORMAT", "METRICS_VERSION", "ScoreResult",
    "validate_against_schema", "build_records", "score_records", "score_predictions",
    "predict_split", "score_checkpoint", "save_result", "check_output_folder",
]

#: Classes whose symmetric IoU is reported (docs/EVALUATION.md).
SYMMETRIC_CLASSES = ("bottle", "cup")
METRICS_FORMAT = "nerflocbench-metrics"
METRICS_VERSION = 2   # 2: manifest_hash leaves the build timings out (1: the file's bytes)


# --------------------------------------------------------------------------------------------
# records and scores
# --------------------------------------------------------------------------------------------
def build_records(gt: Sequence[GroundTruthView], preds: Mapping) -> list[dict]:
    """Per-view records for :func:`~nerflocbench.evaluation.evaluate`, in ground-truth order:
    ``shard``, ``view``, ``gt_corners`` (G, 9, 3), ``gt_categories``, ``gt_ignore``,
    ``pred_corners`` (P, 8, 3) fitted, ``raw_corners`` (P, 8, 3), ``pred_categories``,
    ``pred_scores`` (P,), ``K`` (3, 3), ``height``, ``width``, ``gt_visibility`` (G,) (None
    when unknown: every box visible), ``up`` (3,) the capture's up in the camera frame (the
    symmetric IoU's axis), ``file``. A view without an
    entry in ``preds`` gets P = 0."""
    records = []
    empty = np.zeros((0, 8, 3))
    for g in gt:
        p = preds.get((g.shard, g.view))
        records.append({
            "shard": g.shard, "view": g.view, "file": g.file,
            "gt_corners": g.gt_corners, "gt_categories": g.gt_categories,
            "gt_ignore": g.gt_ignore, "K": g.K, "height": g.height, "width": g.width,
            "gt_visibility": g.gt_visibility, "up": g.up,
            "pred_corners": p.fitted if p is not None else empty,
            "raw_corners": p.corners if p is not None else empty,
            "pred_categories": p.categories if p is not None else [],
            "pred_scores": p.scores if p is not None else np.zeros(0),
            "pred_extra": p.extra if p is not None else [],
        })
    return records


def _score_records(records: list[dict], protocol: str, thresholds: Sequence[float] | None,
                   symmetric: bool) -> tuple[dict, Accumulation, Accumulation | None]:
    """:func:`score_records` and the accumulations behind it (plain, symmetric or None)."""
    get_protocol(protocol)
    for r, m in zip(records, pair_ious(records)):
        r["ious"] = m
    acc = accumulate(evaluate_matches(records, protocol, thresholds))
    res = summarise(acc)
    res["symmetric"] = None
    sym_acc = None
    if symmetric:
        sym_records = []
        for r, m in zip(records, pair_ious(records, SYMMETRIC_CLASSES)):
            r["ious_symmetric"] = m
            sym_records.append({**r, "ious": m})
        sym_acc = accumulate(evaluate_matches(sym_records, protocol, thresholds))
        block = summarise(sym_acc)
        block["symmetric_classes"] = list(SYMMETRIC_CLASSES)
        res["symmetric"] = block
    return res, acc, sym_acc


def score_records(records: list[dict], protocol: str = "ranked",
                  thresholds: Sequence[float] | None = None, symmetric: bool = False) -> dict:
    """:func:`~nerflocbench.evaluation.evaluate` of the records with IoUs from
    :func:`~.ious.pair_ious`; sets ``record["ious"]`` (plain) and, with ``symmetric``,
    ``record["ious_symmetric"]``.

    Returns the evaluate dict, with ``"symmetric"``: the evaluate dict of the symmetric IoUs
    plus ``"symmetric_classes"`` (or None without ``symmetric``)."""
    return _score_records(records, protocol, thresholds, symmetric)[0]


# --------------------------------------------------------------------------------------------
# the harness
# --------------------------------------------------------------------------------------------
@dataclass
class ScoreResult:
    """``metrics`` (the content of ``metrics.json``), ``records`` (per-view records of the
    split with ``ious``), ``predictions`` (the ``views`` of ``predictions.json`` for the
    split), ``accumulation`` (the PR arrays of every class and threshold, phase 2 of the
    protocol) and ``symmetric_accumulation`` (the same on the symmetric IoUs, or None) and,
    after ``--refine``, the same for the refined predictions (``refined``)."""

    metrics: dict
    records: list[dict]
    predictions: list[dict]
    bench_dir: str
    refined: "ScoreResult | None" = None
    accumulation: Accumulation | None = None
    symmetric_accumulation: Accumulation | None = None


def _open_bench(bench_dir, split: str):
    """``bench_dir`` as a :class:`~nerflocbench.dataset.bench.Bench` (the one given, or its
    folder read once here), verified for ``split`` (values and manifest; the commands verify
    the checksums at their top): what the functions below hand down, so that one scoring reads
    the manifest once."""
    from ..dataset.bench import Bench
    check_split(split)
    return Bench.of(bench_dir, [split], checksums=False)


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat()


def _duplicates_warning(count: int, which: str = "") -> str:
    """The one line that says protocol ``objectron`` left ``count`` duplicate matches out."""
    return (f"protocol objectron: {count} {which}predictions matched an object that another "
            f"prediction of their view hits too; each object is counted once (its match of "
            f"highest IoU), the others as misses, where the public evaluator counts every match "
            f"(metrics 'duplicates'; docs/EVALUATION.md)")


def score_predictions(predictions, bench_dir: str | os.PathLike, split: str = "test-scenes",
                      protocol: str = "ranked", *, symmetric: bool = False,
                      top_k: int | None = None, thresholds: Sequence[float] | None = None,
                      refine: bool = False, metadata: Mapping | None = None,
                      source: str = "predictions.json",
                      refine_fields: str | os.PathLike | None = None,
                      refinement_output: bool = False,
                      ground_truth: tuple[list[GroundTruthView], dict] | None = None,
                      intervals: bool = True) -> ScoreResult:
    """Score predictions of any method against the ground truth of a split.

    Args:
        predictions: a ``predictions.json`` path, its parsed dict, or its ``views`` list.
        bench_dir: the benchmark (``manifest.json`` + ``shards/``): a
            :class:`~nerflocbench.dataset.bench.Bench`, or its folder (opened once here).
        split: ``train``, ``val``, ``test-scenes`` (the leaderboard's), ``test-views``, ``all``.
        protocol: ``ranked`` (default), ``objectron`` or ``nerfloc-paper``.
        symmetric: also score with the symmetric IoU for cup and bottle (``metrics
            ["symmetric"]``).
        top_k: keep each view's ``top_k`` best-scored boxes (None: 10,
            :data:`~.predictions.MAX_BOXES_PER_VIEW`, what a checkpoint keeps: the cap of
            every scored run, docs/EVALUATION.md).
        thresholds: override the protocol's IoU thresholds.
        refine: also score the predictions after
            :func:`nerflocbench.evaluation.refine.refine_predictions` (default
            :class:`~nerflocbench.evaluation.refine.RefineConfig`; ``metrics["refined"]``),
            on the device each fitted field is loaded on (the CPU).
        refine_fields: with ``refine``, the folder of fields to refine against instead of
            the bench's own (``refine_predictions``' ``fields_dir``); recorded as
            ``metrics["refined"]["fields"]`` (None: the bench's).
        metadata: from :func:`~.metadata.run_metadata` (default: from the file's ``meta``).
        source: name used in error messages.
        refinement_output: ``predictions`` are refine_predictions' own output (keep its
            ``raw_score``...; a submission's are dropped: :func:`~.predictions.check_predictions`).
        ground_truth: ``load_ground_truth(bench_dir, split)`` when the caller has read it
            already (read here otherwise), so that one scoring reads it once.
        intervals: also the 95 % intervals of mAP and Average by a bootstrap over clips
            (:func:`~.bootstrap.bootstrap_intervals`; ``metrics["intervals"]``, None when
            False): searches that score many candidates leave them out.

    Returns:
        :class:`ScoreResult`.
    """
    if isinstance(predictions, (str, os.PathLike)):
        source = str(predictions)
        doc = read_predictions_file(predictions)
    else:
        doc = predictions
    if ground_truth is None:
        bench_dir = _open_bench(bench_dir, split)
    gt, info = ground_truth if ground_truth is not None else load_ground_truth(bench_dir, split)
    preds, stats = check_predictions(doc, info["index"], source, top_k,
                                     refinement_output=refinement_output)
    records = build_records(gt, preds)
    res, acc, sym_acc = _score_records(records, protocol, thresholds, symmetric)
    meta = dict(metadata) if metadata is not None else run_metadata(meta=stats["meta"])
    warnings = []
    if stats["unknown_categories"]:
        names = ", ".join(f"{k} ({v} boxes)"
                          for k, v in sorted(stats["unknown_categories"].items()))
        warnings.append(f"categories unknown to the benchmark (always false positives): {names}")
    if stats["num_views_outside_split"]:
        warnings.append(f"{stats['num_views_outside_split']} predicted views are not in split "
                        f"{split!r} and were skipped")
    if stats["num_boxes_cut"]:
        warnings.append(f"{stats['num_boxes_cut']} boxes beyond the {stats['top_k']} "
                        f"highest-scored of their view were left out (the per-view cap of "
                        f"every scored run, docs/EVALUATION.md)")
    if res["duplicates"]:
        warnings.append(_duplicates_warning(res["duplicates"]))
    missing = len(gt) - len(preds)
    if missing and len(preds):
        warnings.append(f"{missing} of the {len(gt)} views of the split have no entry in the "
                        f"predictions (scored as views without detections)")
    metrics = {"format": METRICS_FORMAT, "format_version": METRICS_VERSION, **res,
               "split": split, "manifest_hash": info["manifest_hash"],
               "dataset_schema_version": info["schema_version"],
               "excluded_poor_fits": info["excluded_poor_fits"],
               "num_views_outside_split": stats["num_views_outside_split"],
               "num_views_missing": missing, "top_k": stats["top_k"],
               "num_boxes_cut": stats["num_boxes_cut"], **meta, "toolkit_version": __version__,
               "date": _now(), "git_commit": git_commit(), "refined": None,
               "warnings": warnings}
    metrics["intervals"] = (bootstrap_intervals(records, protocol, thresholds)
                            if intervals else None)
    if isinstance(predictions, (str, os.PathLike)):
        metrics["predictions_hash"] = file_sha256(predictions)
    result = ScoreResult(metrics, records, records_to_predictions(records), str(bench_dir),
                         accumulation=acc, symmetric_accumulation=sym_acc)
    if refine:
        from . import refine as refinement   # torch and scipy: only when asked

        refined_views = refinement.refine_predictions(result.predictions, bench_dir, split,
                                                      fields_dir=refine_fields)
        sub = score_predictions(refined_views, bench_dir, split, protocol, symmetric=symmetric,
                                thresholds=thresholds, metadata=meta,
                                source="refine_predictions output", ground_truth=(gt, info),
                                top_k=stats["top_k"], refinement_output=True,
                                intervals=intervals)
        result.refined = sub
        keep = ("protocol", "thresholds", "mAP", "average", "per_class", "recall",
                "per_class_recall", "num_views", "num_gt", "num_gt_ignored", "num_predictions",
                "per_class_num_gt", "classes_in_mean", "symmetric", "duplicates", "intervals")
        metrics["refined"] = {k: sub.metrics[k] for k in keep}
        metrics["refined"]["fields"] = None if refine_fields is None else str(refine_fields)
        if sub.metrics["duplicates"]:
            warnings.append(_duplicates_warning(sub.metrics["duplicates"], "refined "))
        from .refine.predictions import field_presets
        presets = field_presets(bench_dir, sorted({v["shard"] for v in result.predictions}),
                                refine_fields)
        coarse = sorted(c for c, p in presets.items() if p == "tiny")
        if coarse:
            warnings.append(f"refined against tiny-preset fields ({len(coarse)} of "
                            f"{len(presets)} clips, e.g. {coarse[0]}): too coarse to refine "
                            f"boxes (README, Choices); fit the clips with `nerflocbench fit "
                            f"CLIP... --preset refine --fields-dir DIR` and pass "
                            f"--refine-fields DIR")
    return result


def predict_split(checkpoint: str | os.PathLike | Checkpoint, bench_dir: str | os.PathLike,
                  split: str = "test-scenes", *, method: str | None = None, batch_size: int = 8,
                  device: str = "auto", top_k: int | None = None,
                  num_workers: int = 0) -> tuple[list[dict], dict]:
    """Run a trained checkpoint over the views of a split.

    ``checkpoint``: a path, read here, or a
    :class:`~nerflocbench.training.checkpoint.Checkpoint` a caller already loaded (the file is
    not read again).

    ``method`` (any method registered in the trainer's ``METHODS``) must be the checkpoint's;
    ``top_k`` defaults to the checkpoint config's. ``batch_size`` only changes speed: the model
    sees each view independently (eval mode), so a view's boxes do not depend on the others of
    its batch (up to float rounding of batched kernels, ~1e-7).

    Returns ``(views, state)``: predictions in the shared format (:func:`predict`) and the
    checkpoint dict.
    """
    import torch

    from ..dataset.torch_dataset import STREAM_CHOICES, NeRFLocDataset, collate_views
    from ..devices import resolve_device
    from ..training.detections import predict
    from ..training.checkpoint import Checkpoint, check_bench_config
    from ..training.registry import METHODS

    check_split(split)
    bench_dir = _open_bench(bench_dir, split)  # values and manifest (score: checksums)
    if method is not None and method not in METHODS:
        raise NerfLocBenchError(f"unknown method {method!r}; registered: "
                                f"{', '.join(sorted(METHODS))}")
    if not isinstance(checkpoint, Checkpoint):
        if not Path(checkpoint).is_file():
            raise NerfLocBenchError(f"{checkpoint}: no such checkpoint")
        checkpoint = Checkpoint.load(checkpoint)
    model, state = checkpoint.network, checkpoint.state
    checkpoint = checkpoint.path
    check_bench_config(state, bench_dir, str(checkpoint))
    cfg = state["config"]
    if method is not None and cfg["method"] != method:
        raise NerfLocBenchError(f"{checkpoint} is a {cfg['method']!r} checkpoint, not "
                                f"{method!r}")
    dev = resolve_device(device)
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


def score_checkpoint(checkpoint: str | os.PathLike | Checkpoint, bench_dir: str | os.PathLike,
                     split: str = "test-scenes", protocol: str = "ranked", *,
                     method: str | None = None, batch_size: int = 8, device: str = "auto",
                     top_k: int | None = None, symmetric: bool = False, refine: bool = False,
                     thresholds: Sequence[float] | None = None,
                     refine_fields: str | os.PathLike | None = None) -> ScoreResult:
    """:func:`predict_split` then :func:`score_predictions` (metadata from the checkpoint).
    ``checkpoint``: a path or a loaded :class:`~nerflocbench.training.checkpoint.Checkpoint`
    (``score --checkpoint`` passes the one it loaded: the file is read once)."""
    get_protocol(protocol)
    bench_dir = _open_bench(bench_dir, split)  # fail early on a bad bench or split; read once
    gt = load_ground_truth(bench_dir, split)
    views, state = predict_split(checkpoint, bench_dir, split, method=method,
                                 batch_size=batch_size, device=device, top_k=top_k)
    checkpoint = getattr(checkpoint, "path", checkpoint)   # a Checkpoint's file
    meta = run_metadata(state, checkpoint)
    top_k = int(top_k if top_k is not None else state["config"].get("top_k", 10))  # its cut
    return score_predictions(views, bench_dir, split, protocol, symmetric=symmetric, top_k=top_k,
                             thresholds=thresholds, refine=refine, metadata=meta,
                             source=f"predictions of {checkpoint}", ground_truth=gt,
                             refine_fields=refine_fields)


def _write_json(path: Path, doc) -> None:
    """``doc`` (numpy values allowed, :func:`nerflocbench.jsonsafe.json_value`; no NaN) as JSON
    onto ``path``, atomically."""
    from ..jsonsafe import json_value
    write_json_atomic(path, doc, indent=1, default=json_value, allow_nan=False)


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
    from . import reports
    from .predictions import write_predictions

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
