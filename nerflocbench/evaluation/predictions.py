"""``predictions.json``, the shared detection format: reading, writing and checking it.

The file (``data_specs/predictions.schema.json``)::

    {"views": [{"shard": clip id, "view": index along the shard's V axis,
                "boxes": [{"corners": 8 x 3 raw (metres, camera frame, Objectron order),
                           "fitted_corners": 8 x 3 of the nearest true box,
                           "category": class name, "score": float}, ...]}, ...],
     "meta": {...} (optional: method, modality, ...)}

the format :func:`nerflocbench.training.detections.predict` returns views in.

* :func:`write_predictions` / :func:`read_predictions` - the file (atomic write; the
  ``views`` list back);
* :func:`read_predictions_file` - the parsed document, one-line errors for unreadable files;
* :func:`check_predictions` - validation by hand against the schema (one-line errors naming
  the entry), then against the benchmark (unknown shard, view out of range, duplicate views).
  The raw ``corners`` are the submission: the scorer fits every set to its nearest true box
  itself (:func:`~nerflocbench.geometry.boxes.fit_box_corners`) and scores that; a file's
  ``fitted_corners`` are only checked against that fit (to 1e-6 m) and a disagreeing one is
  refused naming the view and box, so a file cannot choose its own IoU. Nothing else a file
  says steers its score (``docs/EVALUATION.md``, "What a submission cannot choose"): each
  view keeps its :data:`MAX_BOXES_PER_VIEW` highest-scored boxes, as a checkpoint does (more
  boxes ranked last can add recall to the ranked protocols' AP and never take any away, so
  without a cap the number of boxes would be the submitter's choice); the fields the
  refinement writes itself (:data:`REFINEMENT_FIELDS`: ``raw_score``, which ``score
  --refine`` would otherwise take for the box's score, ...) are dropped from a submitted
  box; other extra fields are carried to the written files and never read;
* :func:`records_to_predictions` - the ``views`` of scored records, to be written back.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..atomic import write_json_atomic
from ..schemas import validate_against_schema
from .ap import EvaluationError
from .ground_truth import BenchIndex

__all__ = ["PredictionsError", "MAX_BOXES_PER_VIEW", "REFINEMENT_FIELDS", "write_predictions",
           "read_predictions", "read_predictions_file", "check_predictions", "cap_boxes",
           "records_to_predictions"]

#: The per-view box cap of every scored predictions file (``docs/EVALUATION.md``): the number
#: of boxes a checkpoint keeps per view (``TrainConfig.top_k``'s default, that of
#: :func:`nerflocbench.training.detections.decode`), so that a file is cut as a model is.
MAX_BOXES_PER_VIEW = 10

#: Largest magnitude of a submitted corner coordinate, metres: a thousand times any scene,
#: so that every honest (or merely wrong) box is scored, while the fit of 1e308 would
#: overflow to a failed SVD instead of a one-line error naming the box.
MAX_CORNER_METRES = 1e6

#: The box fields :func:`nerflocbench.evaluation.refine.refine_predictions` writes: the
#: unrefined score and corners of a refined box, its hidden faces, whether it moved. The
#: refinement sets them itself (``raw_score`` from the submitted ``score``); a submitted file's
#: are dropped, never read.
REFINEMENT_FIELDS = ("raw_score", "raw_corners", "hidden_faces", "refined")


class PredictionsError(EvaluationError):
    """A predictions file that does not follow the schema or does not fit the benchmark."""


def write_predictions(path: str | os.PathLike, views: list[dict]) -> Path:
    """Write ``predictions.json`` atomically (:func:`nerflocbench.atomic.write_json_atomic`);
    only shard, view and boxes kept."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {"views": [{"shard": v["shard"], "view": int(v["view"]),
                      "boxes": [{"corners": [list(map(float, c)) for c in b["corners"]],
                                 "fitted_corners": [list(map(float, c))
                                                    for c in b["fitted_corners"]],
                                 "category": str(b["category"]), "score": float(b["score"])}
                                for b in v["boxes"]]} for v in views]}
    return write_json_atomic(path, doc)


def read_predictions_file(path: str | os.PathLike) -> dict:
    """Parse a ``predictions.json`` (not yet validated); one-line errors for unreadable files."""
    path = Path(path)
    try:
        text = path.read_bytes()
    except OSError as exc:
        raise PredictionsError(f"{path}: cannot read ({exc.strerror or exc})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise PredictionsError(f"{path}: not valid JSON ({exc})") from None
    except (UnicodeDecodeError, RecursionError) as exc:  # not text, or nested past reading
        from ..reporting import reason
        raise PredictionsError(f"{path}: {reason(exc)}") from None


def read_predictions(path: str | os.PathLike) -> list[dict]:
    """The ``views`` list of a ``predictions.json`` (:func:`read_predictions_file`; not
    validated)."""
    return read_predictions_file(path)["views"]


@dataclass
class _ViewPreds:
    corners: np.ndarray            # (P, 8, 3) raw, metres
    fitted: np.ndarray             # (P, 8, 3) the scorer's fit of ``corners``, metres
    given: np.ndarray              # (P, 8, 3) the file's fitted_corners (NaN where absent)
    categories: list[str]
    scores: np.ndarray             # (P,)
    extra: list[dict] = field(default_factory=list)  # other keys of each box (raw_corners...)


def cap_boxes(boxes: Sequence[Mapping], top_k: int) -> list:
    """The boxes a view keeps under a cap of ``top_k``: its ``top_k`` boxes of highest
    ``score``, equal scores taken in the file's order (a stable sort, as ``torch.topk``
    breaks a checkpoint's ties by index). They stay in the file's order: the ranked walk is a
    stable sort by score, so sorting them first would change nothing, and a view under the
    cap is exactly as given."""
    if len(boxes) <= top_k:
        return list(boxes)
    order = sorted(range(len(boxes)), key=lambda j: -float(boxes[j]["score"]))
    return [boxes[j] for j in sorted(order[:top_k])]


def check_predictions(doc, index: BenchIndex, where: str = "predictions.json",
                      top_k: int | None = None, *,
                      refinement_output: bool = False) -> tuple[dict, dict]:
    """Validate a predictions document and normalise it.

    Args:
        doc: the parsed file (``{"views": [...]}``) or its ``views`` list.
        index: from :func:`~.ground_truth.load_ground_truth`.
        top_k: keep each view's ``top_k`` highest-scoring boxes (:func:`cap_boxes`; None =
            :data:`MAX_BOXES_PER_VIEW`, the cap of every scored run).
        refinement_output: the views are the refinement's own output
            (:func:`~nerflocbench.evaluation.refine.refine_predictions`): keep their
            :data:`REFINEMENT_FIELDS`. False (a submitted file): drop them.

    Returns:
        ``(preds, stats)``: ``preds`` maps ``(clip id, view)`` of the split to
        :class:`_ViewPreds` (fitted corners filled in); ``stats`` has
        ``num_views_outside_split``, ``unknown_categories`` {name: count}, ``meta``,
        ``top_k`` (the cap applied) and ``num_boxes_cut`` (boxes of the split's views left
        out by it).

    Raises:
        PredictionsError: one line naming the entry - schema deviations (missing keys, wrong
        types, wrong corner shape, non-finite values), unknown shard, view out of range,
        a view listed twice, ``fitted_corners`` that are not the fit of the box's ``corners``.
    """
    fit_tol = 1e-6
    top_k = MAX_BOXES_PER_VIEW if top_k is None else int(top_k)
    if top_k < 1:
        raise PredictionsError(f"{where}: the per-view box cap must be at least 1, got {top_k}")
    dropped = () if refinement_output else REFINEMENT_FIELDS
    num_cut = 0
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
        boxes = cap_boxes(v["boxes"], top_k)
        num_cut += len(v["boxes"]) - len(boxes)
        n = len(boxes)
        corners = np.asarray([b["corners"] for b in boxes], dtype=np.float64).reshape(n, 8, 3)
        if n and np.abs(corners).max() > MAX_CORNER_METRES:  # its fit would overflow
            j = int(np.abs(corners).reshape(n, -1).max(axis=1).argmax())
            raise PredictionsError(f"{label}: boxes[{j}].corners hold "
                                   f"{np.abs(corners[j]).max():.3g} m, beyond the limit of "
                                   f"{MAX_CORNER_METRES:g} m")
        given = np.full((n, 8, 3), np.nan)
        for j, b in enumerate(boxes):
            if "fitted_corners" in b:
                given[j] = np.asarray(b["fitted_corners"], dtype=np.float64).reshape(8, 3)
        cats = [b["category"] for b in boxes]
        for c in cats:
            if c not in index.classes:
                unknown[c] = unknown.get(c, 0) + 1
        extra = [{k: b[k] for k in b if k not in ("corners", "fitted_corners", "category",
                                                   "score") and k not in dropped}
                 for b in boxes]
        vp = _ViewPreds(corners, np.zeros((n, 8, 3)), given, cats,
                        np.asarray([b["score"] for b in boxes], dtype=np.float64).reshape(n),
                        extra)
        preds[(shard, view)] = vp
        to_fit.append((label, vp))
    if to_fit:  # one batched fit of every submitted corner set
        from ..geometry.boxes import fit_box_corners

        raw = np.concatenate([vp.corners for _, vp in to_fit])
        fit = np.asarray(fit_box_corners(raw))[:, 1:]     # the nearest true boxes, metres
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
                   "meta": meta, "top_k": top_k, "num_boxes_cut": num_cut}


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
