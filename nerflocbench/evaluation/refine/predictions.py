"""Refinement of predicted views (the shared detection format) against each clip's fitted
field: :func:`refine_predictions`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ...errors import NerfLocBenchError
from .boxes import refine_boxes
from .config import RefineConfig

__all__ = ["check_same_capture", "field_presets", "refine_predictions"]


def _fit_metrics(field: Path) -> dict:
    """The fit's ``metrics.json`` beside ``field`` (``nerflocbench fit`` / ``build`` write it),
    or {} when it is missing or unreadable."""
    import json
    try:
        doc = json.loads((field.parent / "metrics.json").read_text())
    except (OSError, ValueError):
        return {}
    return doc if isinstance(doc, dict) else {}


def check_same_capture(bench_field: Path, other_field: Path, clip_id: str) -> None:
    """A field from ``fields_dir`` must be a fit of the bench's capture: the scene bounds its
    fit derived from the capture's cameras (``metrics.json`` beside each field) must agree
    with those of the bench's own field (when both are recorded); else a one-line error."""
    def bounds(field: Path):
        b = _fit_metrics(field).get("bounds")
        return None if b is None else np.asarray(b, dtype=np.float64)
    a, b = bounds(bench_field), bounds(other_field)
    if a is not None and b is not None and (a.shape != b.shape or not np.allclose(a, b, atol=1e-4)):
        raise NerfLocBenchError(f"clip {clip_id}: {other_field} is not a fit of this capture "
                                f"(its scene bounds {b.round(3).tolist()} differ from the "
                                f"bench's field's {a.round(3).tolist()})")


def field_presets(bench_dir, clip_ids, fields_dir: str | Path | None = None) -> dict[str, str]:
    """clip id -> the fit preset its refinement field was fitted with (``metrics.json`` beside
    ``field.pt``; clips whose preset is not recorded are left out). ``bench_dir``: a
    :class:`~nerflocbench.dataset.bench.Bench` or its folder (read, not verified)."""
    from ...dataset.bench import Bench
    bench = Bench.of(bench_dir, verify=False)
    out = {}
    for clip_id in clip_ids:
        preset = _fit_metrics(bench.field_path(clip_id, fields_dir)).get("preset")
        if isinstance(preset, str):
            out[clip_id] = preset
    return out


def refine_predictions(views: list[dict], bench_dir, split: str | None = None, *,
                       source: str = "fitted_corners", min_score: float = 0.0,
                       config: RefineConfig | None = None,
                       fields_dir: str | Path | None = None) -> list[dict]:
    """Refine every box of predicted views (the shared detection format) against each clip's
    fitted field ``BENCH/fields/<shard stem>/field.pt``.

    Args:
        views: ``[{"shard": clip id, "view": v, "boxes": [{"corners", "fitted_corners",
            "category", "score"}, ...]}, ...]`` (e.g. ``score_predictions(...).predictions``:
            a file checked by :func:`~nerflocbench.evaluation.predictions.check_predictions`,
            which drops a submitted box's ``raw_score``, ``raw_corners``, ``hidden_faces``
            and ``refined``). ``raw_score`` is read only from a box this function refined
            before (``"refined": True``), so that refining again does not lower a score
            twice; any other box's unrefined score is its ``score``.
        bench_dir: the benchmark (``manifest.json``, ``shards/``, ``fields/``): a
            :class:`~nerflocbench.dataset.bench.Bench` or its folder (read, not verified).
        split: unused except for messages (views are refined whatever their split).
        source: which corners to start from (``fitted_corners`` or ``corners``).
        min_score: boxes scoring below this are copied unchanged with ``"refined": False``
            (refinement is the costly step: a few density queries of whole grids per box).
        config: the options of :func:`~.boxes.refine_boxes` (default: :class:`RefineConfig`).
        fields_dir: refine against the fields in this folder instead of the bench's own
            (``fields_dir/<shard stem>/field.pt``, the layout of ``BENCH/fields/``: e.g. each
            test clip fitted again with ``nerflocbench fit --preset default``, a sharper
            field than the one the shards were sampled from). Each must be a fit of the same
            capture (:func:`check_same_capture`).

    The shard's observation views (not its novel ones) are the capture's cameras: a face
    none of them sees may not collapse the box (``RefineConfig.unseen_faces``), and each such
    side face multiplies the box's score by ``RefineConfig.unseen_score``.

    Returns:
        New view dicts (other keys copied): each refined box's ``corners`` and
        ``fitted_corners`` are the refined true box (camera frame, metres: what is scored),
        ``raw_corners`` the network's raw prediction, plus ``"refined": True``;
        ``score`` is the refined score, ``raw_score`` the given one and ``hidden_faces``
        the count of side faces no camera sees. A clip whose field is missing raises
        :class:`NerfLocBenchError` naming the file.
    """
    from ...dataset.bench import Bench
    from ...dataset.reader import open_shard
    from ...nerf import load_field
    cfg = RefineConfig() if config is None else config
    bench = Bench.of(bench_dir, verify=False)
    by_clip: dict[str, list[int]] = {}
    for i, v in enumerate(views):
        by_clip.setdefault(v["shard"], []).append(i)
    out: list[dict | None] = [None] * len(views)
    for clip_id, idx in by_clip.items():
        shard_path = bench.shard_path(clip_id)
        own = bench.field_path(clip_id)
        fpath = own if fields_dir is None else bench.field_path(clip_id, fields_dir)
        if not fpath.is_file():
            raise NerfLocBenchError(f"clip {clip_id}: no fitted field at {fpath} (needed for "
                                    f"--refine{'' if split is None else f' on {split}'})")
        if fpath != own:
            check_same_capture(own, fpath, clip_id)
        field = load_field(fpath)
        with open_shard(shard_path) as shard:
            poses = shard["views/cam_to_world"][()]
            novel = shard["views/is_novel"][()].astype(bool)
        cameras = poses[~novel]          # where the capture looked from (step 8)
        for i in idx:
            v = views[i]
            boxes = v["boxes"]
            new = dict(v)
            todo = [j for j, b in enumerate(boxes) if float(b.get("score", 1.0)) >= min_score]
            new["boxes"] = [{**b, "refined": False} for b in boxes]
            if todo:
                start = np.asarray([boxes[j][source] for j in todo],
                                   dtype=np.float64).reshape(-1, 8, 3)
                ref, info = refine_boxes(field, start, poses[int(v["view"])], cfg,
                                         cameras=cameras, return_info=True)
                for j, r, hidden in zip(todo, ref, info["hidden_faces"]):
                    # the unrefined score, also when these predictions were refined before;
                    # never a raw_score of a box not refined here (a submitted file's)
                    b = boxes[j]
                    score = float(b["raw_score"] if b.get("refined") is True and "raw_score" in b
                                  else b.get("score", 1.0))
                    new["boxes"][j] = {**boxes[j], "corners": r.tolist(),
                                       "fitted_corners": r.tolist(), "refined": True,
                                       "raw_corners": boxes[j].get("raw_corners",
                                                                   boxes[j]["corners"]),
                                       "score": score * cfg.unseen_score ** int(hidden),
                                       "raw_score": score, "hidden_faces": int(hidden)}
            out[i] = new
    return out  # type: ignore[return-value]
