"""Ground truth of a benchmark split, as the scorer reads it.

:func:`load_ground_truth`: the views of the split in dataset order (the split rules of
:mod:`nerflocbench.dataset.splits` through
:class:`~nerflocbench.dataset.torch_dataset.NeRFLocDataset`, poor NeRF fits excluded as there),
their gt keypoints (G, 9, 3) in the view's camera frame (metres), class names, and the ignore
mask of ``docs/EVALUATION.md`` (centre behind the camera or projecting outside the fine image),
computed by :func:`nerflocbench.training.detections.gt_ignore`, the rule the trainer's
validation uses; plus the :class:`BenchIndex` that predictions files are checked against.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..dataset.splits import SCORING_SPLITS
from ..errors import NerfLocBenchError

__all__ = ["SCORING_SPLITS", "GroundTruthView", "BenchIndex", "check_split",
           "load_ground_truth"]


@dataclass
class GroundTruthView:
    """Ground truth of one view: ``gt_corners`` (G, 9, 3) keypoints (centre first, Objectron
    order) in the view's OpenCV camera frame, metres; ``gt_categories`` (G,) class names;
    ``gt_ignore`` (G,) bool (docs/EVALUATION.md); ``K`` (3, 3) fine-stream intrinsics, pixels;
    ``height``, ``width`` of the fine image, pixels; ``file`` the shard, relative to the bench;
    ``up`` (3,) the capture's up direction in the view's camera frame (the symmetric IoU's
    axis for upright classes)."""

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
    up: np.ndarray | None = None              # (3,) the capture's up, camera frame, unit


@dataclass
class BenchIndex:
    """What the checks of a predictions file need: ``views`` per clip id (all shards of the
    manifest), ``in_split`` the (clip id, view) keys of the scored views, ``classes`` known."""

    views: dict[str, int]
    in_split: set
    classes: set


def check_split(split: str) -> None:
    """Refuse a split name that is not one of :data:`SCORING_SPLITS`."""
    if split not in SCORING_SPLITS:
        raise NerfLocBenchError(f"unknown split {split!r}; choose one of "
                                f"{', '.join(SCORING_SPLITS)}")


def load_ground_truth(bench_dir: str | os.PathLike, split: str = "test-scenes",
                      exclude_poor_fits: bool = True) -> tuple[list[GroundTruthView], dict]:
    """Ground truth of the views of ``split``, in dataset order.

    ``bench_dir``: a :class:`~nerflocbench.dataset.bench.Bench`, or its folder (opened here).
    The ground truth of a split is read once per :class:`~nerflocbench.dataset.bench.Bench`
    (:meth:`~nerflocbench.dataset.bench.Bench.memo`): a second call with the same bench,
    split and ``exclude_poor_fits`` returns the same objects, which callers must not change.

    Returns ``(views, info)`` with ``info`` = ``{"manifest_hash", "schema_version",
    "index": BenchIndex, "excluded_poor_fits": [clip ids]}``.

    Raises:
        ShardError: the bench fails :func:`~nerflocbench.dataset.verify.verify_bench` for
            ``split`` (values and manifest consistency; the checksums are the commands' to
            check), one line naming the file.
    """
    from ..dataset.bench import Bench

    check_split(split)
    # the one verification (values and manifest; the commands have checked the checksums):
    # no NaN intrinsics dropping boxes, no phantom class ids, each clip once, in its split
    bench = Bench.of(bench_dir, [split], checksums=False)
    return bench.memo(("ground_truth", split, bool(exclude_poor_fits)),
                      lambda: _read_ground_truth(bench, split, exclude_poor_fits))


def _read_ground_truth(bench, split: str, exclude_poor_fits: bool
                       ) -> tuple[list[GroundTruthView], dict]:
    """:func:`load_ground_truth` of a verified :class:`~nerflocbench.dataset.bench.Bench`,
    read from its shards."""
    import torch

    from ..dataset.reader import open_shard
    from ..dataset.schema import OBJECTRON_CLASSES
    from ..dataset.torch_dataset import NeRFLocDataset
    from ..training.detections import gt_ignore

    bench_dir = bench.root
    ds = NeRFLocDataset(bench, split, streams=("fine",), modality="C",
                        exclude_poor_fits=exclude_poor_fits)
    manifest = ds.manifest
    by_file: dict[str, list[tuple[str, int]]] = {}
    for file, clip_id, v in ds.items:
        by_file.setdefault(file, []).append((clip_id, v))
    cache: dict[str, dict] = {}
    classes: set = set(OBJECTRON_CLASSES)
    for file in by_file:
        with open_shard(Path(bench_dir) / file) as sh:
            corners = np.asarray(sh["views/gt_corners"][()], dtype=np.float64)  # (V, O, 9, 3)
            kmats = np.asarray(sh["views/fine/K"][()], dtype=np.float64)  # (V, 3, 3)
            h, w = sh["views/fine/rgb"].shape[1:3]
            vis = np.asarray(sh["views/gt_visibility"][()], dtype=np.float64)  # (V, O)
            ups = np.asarray(sh["views/up"][()], dtype=np.float64)  # (V, 3)
            names = list(sh.classes) if "classes" in sh.attrs else list(OBJECTRON_CLASSES)
            ids = np.asarray(sh["objects/category_id"][()], dtype=np.int64)
        if ids.size and (ids.min() < 0 or ids.max() >= len(names)):   # verified above
            raise NerfLocBenchError(f"{Path(bench_dir) / file}: objects/category_id out of "
                                    f"range of the classes attribute")
        cats = [names[i] for i in ids]
        classes.update(cats)
        if corners.shape[1]:
            batch = {"gt_corners": torch.from_numpy(corners), "fine_K": torch.from_numpy(kmats),
                     "fine_rgb": torch.empty(corners.shape[0], h, w, 0)}
            ign = gt_ignore(batch).numpy().astype(bool)  # (V, O)
        else:
            ign = np.zeros(corners.shape[:2], bool)
        cache[file] = {"corners": corners, "K": kmats, "hw": (int(h), int(w)), "cats": cats,
                       "ignore": ign, "vis": vis, "up": ups}
    views = []
    for file, clip_id, v in ds.items:
        c = cache[file]
        views.append(GroundTruthView(clip_id, int(v), file, c["corners"][v], list(c["cats"]),
                                     c["ignore"][v], c["K"][v], *c["hw"], c["vis"][v],
                                     c["up"][v]))
    index = BenchIndex({e["clip_id"]: int(e["views"]) for e in manifest["shards"]},
                       {(g.shard, g.view) for g in views}, classes)
    excluded = [e["clip_id"] for e in manifest["shards"]
                if exclude_poor_fits and e.get("poor_fit")]
    return views, {"manifest_hash": bench.manifest_hash,
                   "schema_version": manifest.get("schema_version"), "index": index,
                   "excluded_poor_fits": excluded}
