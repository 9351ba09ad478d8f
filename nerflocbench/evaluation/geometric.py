"""``geometric``: a classical, non-learned detector over the same NeRF samples.

The reference row a reviewer expects beside the learned methods: what occupancy geometry
alone finds, with no training beyond the per-class mean sizes of the ``train`` split and
thresholds chosen on ``val`` (:func:`choose_geometric`). Per view (:func:`detect_view`):

1. **Occupied samples.** Every sample of the chosen streams (fine and coarse: the coarse
   stream's wider view sees objects the fine one cuts) with density ``sigma >=
   sigma_threshold`` (1/m) is a point ``t_k K^-1 (u, v, 1)`` of the camera frame (the pixel
   centre's ray at sample depth ``t_k``; both streams share the camera, so their points share
   the frame).
2. **Floor.** Heights ``h = p . up`` along the capture's up (``views/up``, from the capture's
   gravity, never from the boxes); the floor is the most populated 1 cm height bin of the
   lower half of the occupied points (a floor is the largest horizontal surface a capture
   sees), and every point below ``floor + floor_margin`` is dropped.
3. **Components.** The remaining points, in a gravity-aligned frame (two horizontal axes and
   ``up``), are binned into cubic voxels of ``voxel`` metres and split into 26-connected
   components (``scipy.ndimage.label``); a component of fewer than ``min_voxels`` voxels is
   noise.
4. **Boxes.** Each component is boxed upright: the minimum-area rectangle of its points'
   horizontal footprint (``cv2.minAreaRect``) from the floor to its highest point, ``pad``
   metres added on every side and on top (the samples are a grid: the surface lies up to half
   a sample spacing beyond the outermost occupied sample).
5. **Class and score.** A box's class is the training class whose mean size (footprint long
   side, short side, height; metres) is nearest in log size (the L2 norm of the difference of
   the three logs); its score is ``exp(-distance)``. A box farther than ``max_distance`` from
   every class (a wall, a table, the floor's remains) is dropped. At most ``max_boxes`` boxes a
   view, highest score first.

Objects lying on a side are boxed upright too (their height from the floor): this detector,
like every method with upright boxes, loses them, by design of the reference.
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, fields, replace
from typing import Callable, Iterable, Mapping, Sequence

import numpy as np

from ..errors import NerfLocBenchError

__all__ = ["GeometricConfig", "GEOMETRIC_GRID", "class_sizes", "upright_size",
           "view_points", "detect_view", "geometric_predictions", "choose_geometric",
           "score_geometric"]

#: Height bins of the floor search, metres.
FLOOR_BIN = 0.01


@dataclass(frozen=True)
class GeometricConfig:
    """The detector's thresholds (see the module docstring for each step).

    ``sigma_threshold``: density (1/m) above which a sample is occupied. ``floor_margin``:
    metres above the floor dropped with it. ``voxel``: voxel edge, metres. ``min_voxels``:
    smallest component kept. ``max_distance``: largest log-size distance to the nearest class.
    ``pad``: metres added to each side and the top of a box. ``max_boxes``: boxes kept per
    view. ``streams``: the sample streams read."""

    sigma_threshold: float = 20.0
    floor_margin: float = 0.02
    voxel: float = 0.04
    min_voxels: int = 2
    max_distance: float = 1.0
    pad: float = 0.01
    max_boxes: int = 10
    streams: tuple[str, ...] = ("fine", "coarse")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["streams"] = list(self.streams)
        return d

    @classmethod
    def from_dict(cls, doc: Mapping) -> "GeometricConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(doc) - known)
        if unknown:
            raise NerfLocBenchError(f"geometric: unknown option(s) {', '.join(unknown)}; "
                                    f"known: {', '.join(sorted(known))}")
        doc = dict(doc)
        if "streams" in doc:
            doc["streams"] = tuple(doc["streams"])
        return cls(**doc)


#: The values :func:`choose_geometric` tries, one option at a time (coordinate search).
GEOMETRIC_GRID: dict[str, tuple] = {
    "sigma_threshold": (5.0, 10.0, 20.0, 40.0, 80.0),
    "floor_margin": (0.01, 0.02, 0.03, 0.05),
    "voxel": (0.02, 0.03, 0.04, 0.05),
    "min_voxels": (1, 2, 4, 8),
    "max_distance": (0.5, 0.75, 1.0, 1.5),
    "pad": (0.0, 0.01, 0.02, 0.03),
}


def upright_size(corners: np.ndarray, up: np.ndarray) -> np.ndarray:
    """(3,) metres: a box's footprint long side, short side and height (the edge closest to
    ``up``). ``corners``: (8, 3) or (9, 3) keypoints (Objectron order; the centre is skipped
    for 9), any frame; ``up``: (3,) unit vector in that frame."""
    c = np.asarray(corners, np.float64).reshape(-1, 3)
    if len(c) == 9:
        c = c[1:]
    edges = np.stack([c[4] - c[0], c[2] - c[0], c[1] - c[0]])     # x, y, z edges
    lengths = np.linalg.norm(edges, axis=1)
    tilt = np.abs(edges @ np.asarray(up, np.float64)) / np.maximum(lengths, 1e-12)
    vert = int(np.argmax(tilt))
    flat = sorted((lengths[i] for i in range(3) if i != vert), reverse=True)
    return np.array([flat[0], flat[1], lengths[vert]])


def class_sizes(bench_dir: str | os.PathLike, split: str = "train") -> dict[str, np.ndarray]:
    """``{class: (3,) mean upright size, metres}`` over the counted boxes (not ignored,
    visibility > 0) of ``split`` (:func:`upright_size`; one box per object and view)."""
    from .ground_truth import load_ground_truth

    gt, _ = load_ground_truth(bench_dir, split)   # once per Bench (and split)
    per: dict[str, list[np.ndarray]] = {}
    for g in gt:
        keep = ~np.asarray(g.gt_ignore, bool) & (np.asarray(g.gt_visibility) > 0)
        for c, cat, k in zip(g.gt_corners, g.gt_categories, keep):
            if k:
                per.setdefault(cat, []).append(upright_size(c, g.up))
    if not per:
        raise NerfLocBenchError(f"{bench_dir}: the geometric detector needs counted boxes in "
                                f"split {split!r} and there are none")
    return {cat: np.exp(np.log(np.stack(v)).mean(axis=0)) for cat, v in sorted(per.items())}


def view_points(item: Mapping, streams: Sequence[str], sigma_threshold: float) -> np.ndarray:
    """(P, 3) float64 camera-frame points (metres) of the occupied samples of one dataset
    item (:class:`~nerflocbench.dataset.torch_dataset.NeRFLocDataset`, modality X)."""
    t = np.asarray(item["t"], np.float64)
    out = []
    for s in streams:
        samples = np.asarray(item[f"{s}_samples"])                  # (H, W, N, 4) float16
        h, w = samples.shape[:2]
        sigma = samples[..., 3]
        iy, ix, ik = np.nonzero(sigma >= sigma_threshold)
        if not len(ik):
            continue
        kinv = np.linalg.inv(np.asarray(item[f"{s}_K"], np.float64))
        pix = np.stack([ix + 0.5, iy + 0.5, np.ones_like(ix, dtype=np.float64)], -1)
        rays = pix @ kinv.T                                          # z = 1
        out.append(rays * t[ik][:, None])
    return np.concatenate(out) if out else np.zeros((0, 3))


def _gravity_frame(up: np.ndarray) -> np.ndarray:
    """(3, 3) rows e1, e2, up: two horizontal unit axes and ``up`` (right-handed)."""
    up = np.asarray(up, np.float64)
    up = up / np.linalg.norm(up)
    seed = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    e1 = seed - (seed @ up) * up
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    return np.stack([e1, e2, up])


def detect_view(points: np.ndarray, up: np.ndarray, sizes: Mapping[str, np.ndarray],
                config: GeometricConfig) -> list[dict]:
    """Boxes of one view.

    Args:
        points: (P, 3) occupied sample points, metres, camera frame (:func:`view_points`).
        up: (3,) the capture's up in the camera frame.
        sizes: :func:`class_sizes`.
        config: the thresholds.

    Returns:
        ``[{"corners": (8, 3) list, metres, camera frame, Objectron order (x, y, z axes:
        footprint side, up, the other footprint side), "category", "score"}]``, best first.
    """
    import cv2
    from scipy import ndimage

    from ..geometry.boxes import corners_from_box

    if len(points) < 1:
        return []
    frame = _gravity_frame(up)
    q = points @ frame.T                                             # (P, 3): e1, e2, height
    h = q[:, 2]
    low = h[h <= np.median(h)]
    bins = np.floor(low / FLOOR_BIN).astype(np.int64)
    vals, counts = np.unique(bins, return_counts=True)
    floor = (vals[np.argmax(counts)] + 1) * FLOOR_BIN                # the top of the bin
    q = q[h >= floor + config.floor_margin]
    if not len(q):
        return []
    idx = np.floor(q / config.voxel).astype(np.int64)
    lo = idx.min(axis=0)
    idx -= lo
    shape = tuple(idx.max(axis=0) + 1)
    if math.prod(shape) > 64_000_000:
        raise NerfLocBenchError(f"geometric: the occupied region spans {shape} voxels of "
                                f"{config.voxel} m; choose a larger voxel")
    grid = np.zeros(shape, bool)
    grid[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    labels, n = ndimage.label(grid, structure=np.ones((3, 3, 3), bool))
    point_label = labels[idx[:, 0], idx[:, 1], idx[:, 2]]
    voxel_counts = np.bincount(labels.reshape(-1), minlength=n + 1)
    names = list(sizes)
    logs = np.log(np.stack([sizes[c] for c in names]))               # (C, 3)
    boxes = []
    for lab in range(1, n + 1):
        if voxel_counts[lab] < config.min_voxels:
            continue
        pts = q[point_label == lab]
        (cx, cy), (w, l), angle = cv2.minAreaRect(pts[:, :2].astype(np.float32))
        w, l = float(w) + 2 * config.pad, float(l) + 2 * config.pad
        top = float(pts[:, 2].max()) + config.pad
        height = top - floor
        if height <= 0:
            continue
        size = np.array([max(w, l), min(w, l), height])
        if np.any(size <= 0):            # one column of samples, no padding: no volume
            continue
        dist = np.linalg.norm(logs - np.log(size)[None], axis=1)
        best = int(np.argmin(dist))
        if dist[best] > config.max_distance:
            continue
        a = math.radians(angle)
        ax = np.array([math.cos(a), math.sin(a), 0.0])               # side of length w
        az = np.cross(ax, [0.0, 0.0, 1.0])                           # x, up, z right-handed
        rot_g = np.stack([ax, [0.0, 0.0, 1.0], az], axis=1)          # gravity-frame axes
        centre_g = np.array([cx, cy, 0.5 * (floor + top)])
        rot = frame.T @ rot_g                                        # camera-frame axes
        centre = frame.T @ centre_g
        kp = np.asarray(corners_from_box(rot, centre, np.array([w, height, l])))
        boxes.append({"corners": kp[1:].tolist(), "category": names[best],
                      "score": float(math.exp(-dist[best]))})
    boxes.sort(key=lambda b: -b["score"])
    return boxes[:config.max_boxes]


def _split_items(bench_dir, split: str, streams: Sequence[str]) -> list[dict]:
    """The dataset items (modality X, the given streams) of ``split``, in dataset order."""
    from ..dataset.torch_dataset import NeRFLocDataset

    ds = NeRFLocDataset(bench_dir, split, streams=tuple(streams), modality="X")
    try:
        return [{k: (v.numpy() if hasattr(v, "numpy") else v) for k, v in ds[i].items()}
                for i in range(len(ds))]
    finally:
        ds.close()


def geometric_predictions(bench_dir: str | os.PathLike, split: str,
                          config: GeometricConfig = GeometricConfig(),
                          sizes: Mapping[str, np.ndarray] | None = None,
                          items: list[dict] | None = None) -> list[dict]:
    """Predictions (the shared format: ``[{"shard", "view", "boxes": [{"corners",
    "fitted_corners", "category", "score"}]}]``) of the detector for every view of ``split``;
    ``sizes`` default to :func:`class_sizes` of ``train``."""
    from ..dataset.bench import Bench
    bench_dir = Bench.of(bench_dir, verify=False)  # read once; the loads below verify
    sizes = class_sizes(bench_dir, "train") if sizes is None else sizes
    items = _split_items(bench_dir, split, config.streams) if items is None else items
    views = []
    for item in items:
        pts = view_points(item, config.streams, config.sigma_threshold)
        boxes = detect_view(pts, np.asarray(item["up"], np.float64), sizes, config)
        for b in boxes:
            b["fitted_corners"] = b["corners"]
        views.append({"shard": item["shard"], "view": int(item["view"]), "boxes": boxes})
    return views


def _val_average(bench_dir, split, config, sizes, items, gt) -> float:
    from .scoring import score_predictions
    views = geometric_predictions(bench_dir, split, config, sizes, items)
    result = score_predictions(views, bench_dir, split, "ranked", ground_truth=gt,
                               source="geometric", intervals=False)
    return float(result.metrics.get("average") or 0.0)


def choose_geometric(bench_dir: str | os.PathLike, split: str = "val",
                     start: GeometricConfig = GeometricConfig(),
                     grid: Mapping[str, Iterable] = GEOMETRIC_GRID, rounds: int = 2,
                     log: Callable[[str], None] | None = None) -> tuple[GeometricConfig, list]:
    """Thresholds chosen on ``split`` (``val``; never a test split): a coordinate search
    from ``start`` over ``grid`` (each option in turn, the value of the highest ranked
    Average kept; the first of equals, so the start wins ties), ``rounds`` times.

    Returns ``(config, trials)`` with ``trials`` = ``[{"options": dict, "average": float}]``
    in the order tried."""
    from .ground_truth import load_ground_truth

    from ..dataset.bench import Bench

    if split.startswith("test"):
        raise NerfLocBenchError(f"geometric thresholds are chosen on val, not on {split!r}")
    bench_dir = Bench.of(bench_dir, verify=False)  # read once; the loads below verify
    sizes = class_sizes(bench_dir, "train")
    gt = load_ground_truth(bench_dir, split)
    items = _split_items(bench_dir, split, start.streams)
    seen: dict[tuple, float] = {}
    trials = []

    def value(cfg: GeometricConfig) -> float:
        key = tuple(sorted(cfg.to_dict().items(), key=lambda kv: kv[0]))
        key = tuple((k, tuple(v) if isinstance(v, list) else v) for k, v in key)
        if key not in seen:
            seen[key] = _val_average(bench_dir, split, cfg, sizes, items, gt)
            trials.append({"options": cfg.to_dict(), "average": seen[key]})
            if log:
                log(f"geometric on {split}: {cfg.to_dict()} -> Average {seen[key]:.4f}")
        return seen[key]

    best, best_value = start, value(start)
    for _ in range(rounds):
        changed = False
        for name, values in grid.items():
            for v in values:
                cand = replace(best, **{name: v})
                score = value(cand)
                if score > best_value:
                    best, best_value, changed = cand, score, True
        if not changed:
            break
    return best, trials


def score_geometric(bench_dir: str | os.PathLike, split: str = "test-scenes",
                    config: GeometricConfig | None = None, protocol: str = "ranked", *,
                    choose_on: str = "val", symmetric: bool = False, refine: bool = False,
                    log: Callable[[str], None] | None = None):
    """The ``geometric`` row: thresholds chosen on ``choose_on`` (:func:`choose_geometric`)
    unless ``config`` is given, then ``split`` scored once. ``metrics["geometric"]`` records
    the options used and the split that chose them. Returns a ``ScoreResult``."""
    from .ground_truth import load_ground_truth
    from .metadata import run_metadata
    from .protocols import get_protocol
    from .scoring import score_predictions

    from ..dataset.bench import Bench

    get_protocol(protocol)
    bench_dir = Bench.of(bench_dir, verify=False)  # read once; the loads below verify
    chosen_by = "given"
    if config is None:
        config, _ = choose_geometric(bench_dir, choose_on, log=log)
        chosen_by = choose_on
    gt = load_ground_truth(bench_dir, split)
    views = geometric_predictions(bench_dir, split, config)
    meta = run_metadata()
    meta["method"] = "geometric"
    meta["geometric"] = {"options": config.to_dict(), "chosen_on": chosen_by}
    meta["train_manifest_hash"] = gt[1]["manifest_hash"]
    return score_predictions(views, bench_dir, split, protocol, symmetric=symmetric,
                             refine=refine, metadata=meta, source="geometric reference",
                             ground_truth=gt)
