"""A PyTorch ``Dataset`` over the shards of a built benchmark.

Files are opened lazily, once per worker process (h5py handles must not cross a fork), and
each item reads one view: the datasets its streams and modality need, nothing else.
"""

from __future__ import annotations

import os
from typing import Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from ..errors import NerfLocBenchError
from ..geometry.cameras import outside_image
from .bench import Bench
from .reader import open_shard
from .splits import view_in_split
from .verify import check_entry_file

STREAMS = ("fine", "coarse")
#: A method's ``streams`` option (``both``, ``fine`` or ``coarse``) -> the streams of
#: :data:`STREAMS` its dataset reads and its network encodes.
STREAM_CHOICES = {"both": STREAMS, "fine": ("fine",), "coarse": ("coarse",)}


def parse_modality(text: str) -> tuple[str, ...]:
    """``"X+C"`` -> ("X", "C"); any non-empty subset of {X, C, D}, returned in X, C, D order."""
    parts = {p.strip().upper() for p in text.replace(",", "+").split("+") if p.strip()}
    if not parts or not parts <= {"X", "C", "D"}:
        raise NerfLocBenchError(f"modality must be a non-empty subset of X, C, D joined by '+', "
                                f"got {text!r}")
    return tuple(m for m in ("X", "C", "D") if m in parts)


def pool_hw(arr: np.ndarray, k: int) -> np.ndarray:
    """Average-pool the leading two (H, W) axes by ``k`` (H and W divisible by k)."""
    if k == 1:
        return arr
    h, w = arr.shape[:2]
    if h % k or w % k:
        raise NerfLocBenchError(f"downsample factor {k} does not divide the view size {h}x{w}")
    return arr.reshape(h // k, k, w // k, k, *arr.shape[2:]).mean(axis=(1, 3))


class NeRFLocDataset(Dataset):
    """Views of one split of a benchmark, as tensors.

    Args:
        bench_dir: a :class:`~.bench.Bench`, or the folder with ``manifest.json`` and
            ``shards/`` (read once here, :meth:`~.bench.Bench.read`: not verified).
        split: ``train``, ``val``, ``test-scenes``, ``test-views`` or ``all``.
        streams: which of ``fine``, ``coarse`` to read.
        modality: subset of X (samples), C (rendered colour), D (rendered depth).
        downsample: average-pool factor on H and W (K scaled by 1/k, exact for pixel areas).
        exclude_poor_fits: drop clips the manifest marks as poor NeRF fits.
        augment: training augmentations, deterministic per (``seed``, epoch, item): a
            horizontal mirror with probability 1/2 (:func:`flip_horizontal`, exact) and a
            colour jitter (:func:`jitter_colour`); call :meth:`set_epoch` every epoch.
        cache_mb: keep up to this many MiB of items in memory as read (before any
            augmentation; later epochs then skip the shard reads); 0: none. Each process
            (a DataLoader worker) keeps its own.

    Each item is a dict (per stream s):
        ``{s}_samples`` (H, W, N, 4) float16 (as stored; cast on the device) rgb + sigma
        (1/m), if X;
        ``{s}_rgb`` (H, W, 3) float32 in [0, 1], if C; ``{s}_depth`` (H, W) metres, if D;
        ``{s}_opacity`` (H, W) with D; ``{s}_K`` (3, 3); ``t`` (N,) the view's sample
        depths, metres; ``up`` (3,) the capture's up direction in the camera frame (unit);
        ``gt_corners`` (O, 9, 3) metres camera frame; ``gt_category_id`` (O,) int64;
        ``gt_visibility`` (O,); ``gt_ignore`` (O,) bool, the scorer's ignore rule (centre
        behind the camera or outside the full-size fine image, for every stream choice);
        ``shard`` (clip id), ``view`` (index along V).
    """

    def __init__(self, bench_dir: str | os.PathLike, split: str = "train",
                 streams: Sequence[str] = STREAMS, modality: str = "X+C+D", downsample: int = 1,
                 exclude_poor_fits: bool = True, augment: bool = False, seed: int = 0,
                 scale_jitter: float = 0.0, cache_mb: float = 0.0):
        if scale_jitter < 0:
            raise NerfLocBenchError(f"scale_jitter must be >= 0, got {scale_jitter}")
        if cache_mb < 0:
            raise NerfLocBenchError(f"cache_mb must be >= 0, got {cache_mb}")
        self.cache_bytes = int(cache_mb * 2 ** 20)
        self._cache: dict[int, dict] = {}
        self._cached_bytes = 0
        self.scale_jitter = float(scale_jitter)
        self.bench = Bench.of(bench_dir, verify=False)
        self.bench_dir = self.bench.root
        self.manifest = self.bench.manifest
        self.split = split
        self.streams = tuple(streams)
        if not self.streams or not set(self.streams) <= set(STREAMS):
            raise NerfLocBenchError(f"streams must be fine, coarse or both, got {streams}")
        self.modality = parse_modality(modality)
        self.downsample = int(downsample)
        self.items: list[tuple[str, str, int]] = []  # (file, clip_id, view)
        self.classes: list[str] | None = None
        for entry in self.manifest["shards"]:
            check_entry_file(self.bench_dir, entry)  # never a shard outside the bench
            if exclude_poor_fits and entry.get("poor_fit"):
                continue
            for v in range(entry["views"]):
                if view_in_split(split, entry["split"], v):
                    self.items.append((entry["file"], entry["clip_id"], v))
        self._handles: dict[str, object] = {}
        self._pid = None
        self.augment, self.seed, self.epoch = bool(augment), int(seed), 0

    def set_epoch(self, epoch: int) -> None:
        """Choose the augmentations of ``epoch`` (the same epoch draws the same ones)."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.items)

    def _shard(self, file: str):
        if self._pid != os.getpid():  # a new worker process: never reuse inherited handles
            self._handles, self._pid = {}, os.getpid()
        if file not in self._handles:
            self._handles[file] = open_shard(self.bench_dir / file)
        return self._handles[file]

    def __getitem__(self, idx: int) -> dict:
        item = self._cache.get(idx)
        if item is None:
            item = self._read(idx)
            size = sum(x.numel() * x.element_size() for x in item.values() if torch.is_tensor(x))
            if self._cached_bytes + size <= self.cache_bytes:
                self._cache[idx] = item
                self._cached_bytes += size
        item = dict(item)      # the augmentations make new tensors: the cached ones stay as read
        if self.augment:
            rng = np.random.default_rng([self.seed, self.epoch, idx])
            if rng.uniform() < 0.5:
                item = flip_horizontal(item)
            if self.scale_jitter > 0:
                j = np.log1p(self.scale_jitter)
                item = scale_world(item, float(np.exp(rng.uniform(-j, j))))
            item = jitter_colour(item, rng)
        return item

    def _read(self, idx: int) -> dict:
        """Item ``idx`` as stored (before any augmentation)."""
        file, clip_id, v = self.items[idx]
        shard = self._shard(file)
        k = self.downsample
        item: dict = {"shard": clip_id, "view": v}
        for s in self.streams:
            kmat = shard[f"views/{s}/K"][v].copy()
            kmat[:2] /= k
            item[f"{s}_K"] = torch.from_numpy(kmat)
            if "X" in self.modality:
                samples = shard[f"views/{s}/samples"][v]  # float16, as stored
                if k > 1:
                    samples = pool_hw(samples.astype(np.float32), k).astype(np.float16)
                item[f"{s}_samples"] = torch.from_numpy(np.ascontiguousarray(samples))
            if "C" in self.modality:
                rgb = shard[f"views/{s}/rgb"][v].astype(np.float32) / 255.0
                item[f"{s}_rgb"] = torch.from_numpy(np.ascontiguousarray(pool_hw(rgb, k)))
            if "D" in self.modality:
                for name in ("depth", "opacity"):
                    arr = shard[f"views/{s}/{name}"][v].astype(np.float32)
                    item[f"{s}_{name}"] = torch.from_numpy(np.ascontiguousarray(pool_hw(arr, k)))
        item["t"] = torch.from_numpy(shard[f"views/{self.streams[0]}/t"][v].astype(np.float32))
        item["up"] = torch.from_numpy(shard["views/up"][v].astype(np.float32))
        item["gt_corners"] = torch.from_numpy(shard["views/gt_corners"][v].astype(np.float32))
        item["gt_category_id"] = torch.from_numpy(
            shard["objects/category_id"][()].astype(np.int64))
        item["gt_visibility"] = torch.from_numpy(shard["views/gt_visibility"][v].astype(np.float32))
        item["gt_ignore"] = torch.from_numpy(_ignored(shard, v, item["gt_corners"].numpy()))
        bad = [key for key, x in item.items() if torch.is_tensor(x) and x.is_floating_point()
               and not bool(torch.isfinite(x).all())]   # built shards never hold NaN or inf
        if bad:
            raise NerfLocBenchError(f"{self.bench_dir / file}: view {v}: {', '.join(bad)} hold "
                                    f"NaN or infinity (damaged: a build never writes them)")
        return item

    def close(self) -> None:
        for h in self._handles.values():
            h.close()
        self._handles = {}

    def __getstate__(self):  # handles never travel to workers
        state = dict(self.__dict__)
        state["_handles"], state["_pid"] = {}, None
        state["_cache"], state["_cached_bytes"] = {}, 0     # nor does the cache
        return state


#: Objectron corner k = 4 [x > 0] + 2 [y > 0] + [z > 0]: mirroring x swaps k and k ^ 4.
_FLIP_X_ORDER = [0] + [1 + (k ^ 4) for k in range(8)]


def flip_horizontal(item: dict) -> dict:
    """The item seen in a mirror: image columns reversed, exactly.

    Pixel u of a W-wide view becomes W - u, so the camera frame's x is negated: every ray
    array (samples, renders) is reversed along W, each K gets ``cx' = W - cx`` (zero skew),
    ``up`` and the keypoints get x -> -x, and the corners are relabelled (k <-> k ^ 4) so
    that the mirrored box is again a right-handed box in Objectron order (a box with its
    local x axis negated). ``gt_visibility`` and ``gt_ignore`` are unchanged (the mirror
    of an inside point is inside).
    """
    out = dict(item)
    for key, val in item.items():
        if not torch.is_tensor(val):
            continue
        if key.endswith(("_samples", "_rgb", "_depth", "_opacity")):
            out[key] = torch.flip(val, dims=[1])
        elif key.endswith("_K"):
            stream = key[:-2]
            rays = [item[f"{stream}_{n}"] for n in ("samples", "rgb", "depth")
                    if f"{stream}_{n}" in item]
            if not rays:
                raise NerfLocBenchError(f"cannot mirror {key}: no ray array of stream {stream}")
            k = val.clone()
            k[0, 2] = rays[0].shape[1] - k[0, 2]           # W - cx
            out[key] = k
    sign = torch.tensor([-1.0, 1.0, 1.0])
    out["up"] = item["up"] * sign
    out["gt_corners"] = (item["gt_corners"] * sign)[:, _FLIP_X_ORDER]
    return out


def scale_world(item: dict, s: float) -> dict:
    """The item of the world scaled by ``s`` about the camera centre, exactly.

    A pinhole camera cannot tell: every pixel sees the same colours and K is unchanged, while
    every length scales: the sample depths ``t`` and the rendered depths by ``s``, the box
    corners (centre and 8, camera frame) by ``s``, and the densities sigma (1/m) by 1 / s, so
    that each sample's opacity ``1 - exp(-sigma dt)`` is unchanged. Colours, opacities, ``up``,
    ``gt_visibility`` and ``gt_ignore`` (projections) are unchanged. A network can then no
    longer read an object's size off its class alone; it has to measure it.
    """
    if not s > 0:
        raise NerfLocBenchError(f"scale must be > 0, got {s}")
    out = dict(item)
    for key, val in item.items():
        if key.endswith("_samples"):
            x = val.float().clone()
            x[..., 3] /= s
            out[key] = x.to(val.dtype)
        elif key.endswith("_depth"):
            out[key] = val * s
    out["t"] = item["t"] * s
    out["gt_corners"] = item["gt_corners"] * s
    return out


def jitter_colour(item: dict, rng: np.random.Generator, strength: float = 0.15) -> dict:
    """Photometric augmentation: one gain per channel and one offset (``strength``: their
    spread) applied to every colour of the view (sample rgb and rendered C alike), clipped to
    [0, 1]; geometry (sigma, depth, K, boxes) untouched."""
    gain = torch.as_tensor(1.0 + rng.uniform(-strength, strength, 3), dtype=torch.float32)
    offset = float(rng.uniform(-strength, strength) * 0.5)
    out = dict(item)
    for key, val in item.items():
        if key.endswith("_samples"):
            # rgb in float32, sigma as it is; on a channel-major copy, so that every operation
            # runs on one whole contiguous channel (2.8x faster than on the interleaved
            # channels, the same numbers: benchmarks/train_speedups.py)
            x = val.movedim(-1, 0).to(torch.float32, copy=True)  # (4, H, W, N), a copy
            for c in range(3):
                x[c].mul_(gain[c]).add_(offset).clamp_(0, 1)
            out[key] = x.to(val.dtype).movedim(0, -1).contiguous()
        elif key.endswith("_rgb"):
            out[key] = (val * gain + offset).clamp(0, 1)
    return out


def _ignored(shard, v: int, corners: np.ndarray) -> np.ndarray:
    """(O,) bool: the evaluation's ignore rule (docs/EVALUATION.md) for view ``v``: the box centre
    (``corners`` (O, 9, 3), camera frame) is behind the camera or projects outside the
    full-size fine image (its stored K and H x W, whichever streams are read)."""
    kmat = np.asarray(shard["views/fine/K"][v], dtype=np.float64)
    h, w = shard["views/fine/rgb"].shape[1:3]
    return outside_image(corners[:, 0, :].astype(np.float64), kmat, h, w)


def collate_views(items: list[dict]) -> dict:
    """Stack a list of items; objects are padded to the largest O with ``gt_mask`` (B, O)."""
    out: dict = {}
    max_o = max(it["gt_corners"].shape[0] for it in items)
    for key in items[0]:
        vals = [it[key] for it in items]
        if key in ("shard", "view"):
            out[key] = vals
        elif key.startswith("gt_"):
            padded = []
            for val in vals:
                pad = max_o - val.shape[0]
                fill = -1 if key == "gt_category_id" else 0
                padded.append(torch.cat([val, torch.full((pad, *val.shape[1:]), fill,
                                                         dtype=val.dtype)]) if pad else val)
            out[key] = torch.stack(padded)
        else:
            out[key] = torch.stack(vals)
    out["gt_mask"] = torch.stack([
        torch.arange(max_o) < it["gt_corners"].shape[0] for it in items])
    return out
