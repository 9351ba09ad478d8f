"""Views/s through NeRFLocDataset beside a plain sequential h5py read of the same shard.

    python benchmarks/shard_read.py [--bench DIR] [--views 20]

Without --bench it writes a synthetic default-size shard (240x180 rays, 64 samples, both
streams) with plausible content (empty space with a few dense surfaces) to a temp folder.
Prints both rates and their ratio (goal: Dataset >= 50% of the plain read).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np


def synthetic_bench(root: Path, views: int) -> Path:
    from nerflocbench.dataset.build_config import BuildConfig, PRESETS
    from nerflocbench.dataset.manifest import write_manifest
    from nerflocbench.dataset.schema import OBJECTRON_CLASSES
    from nerflocbench.dataset.writer import write_shard
    rng = np.random.default_rng(0)
    h, w, n = 240, 180, 64
    arrays = {"views/frame_index": np.arange(views), "views/cam_to_world": np.tile(np.eye(4), (views, 1, 1)),
              "views/is_novel": np.zeros(views, np.uint8), "views/up": np.tile([0.0, -1.0, 0.0], (views, 1)),
              "views/gt_corners": rng.normal(size=(views, 2, 9, 3)),
              "views/gt_visibility": np.ones((views, 2)), "objects/category": ["cup", "book"],
              "objects/category_id": [6, 1], "objects/instance_id": [0, 1],
              "objects/scale": np.ones((2, 3))}
    for s in ("fine", "coarse"):
        samples = np.zeros((views, h, w, n, 4), np.float32)
        surf = rng.integers(10, n - 5, size=(views, h, w))
        for k in range(3):  # a few dense, coloured samples per ray, as behind a surface
            idx = np.clip(surf + k, 0, n - 1)
            vals = rng.uniform(size=(views, h, w, 4)).astype(np.float32)
            vals[..., 3] *= 200
            np.put_along_axis(samples, idx[..., None, None].repeat(4, -1), vals[:, :, :, None], axis=3)
        arrays[f"views/{s}/samples"] = samples
        arrays[f"views/{s}/K"] = np.tile(np.eye(3), (views, 1, 1))
        arrays[f"views/{s}/rgb"] = rng.integers(0, 255, (views, h, w, 3), dtype=np.uint8)
        arrays[f"views/{s}/depth"] = rng.uniform(size=(views, h, w))
        arrays[f"views/{s}/opacity"] = rng.uniform(size=(views, h, w))
        arrays[f"views/{s}/t"] = np.tile(np.linspace(0.3, 5, n, endpoint=False), (views, 1))
    (root / "shards").mkdir(parents=True, exist_ok=True)
    path = write_shard(root / "shards" / "synthetic.h5", arrays, {
        "clip_id": "synthetic", "nerf_psnr_heldout": 30.0, "config_hash": "x", "near": 0.3,
        "far": 5.0, "classes": list(OBJECTRON_CLASSES), "coarse_focal_divisor": 1.5,
        "sample_spacing": 4.7 / n, "fit_iterations": 0})
    from nerflocbench.dataset.build import manifest_entry
    cfg = BuildConfig(PRESETS["default"], fractions=(1.0, 0.0, 0.0))
    write_manifest(root, [manifest_entry(path, cfg)], cfg, {})
    return root


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bench", type=Path, default=None)
    ap.add_argument("--views", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    from nerflocbench.dataset.torch_dataset import NeRFLocDataset
    with tempfile.TemporaryDirectory() as tmp:
        bench = args.bench or synthetic_bench(Path(tmp), args.views)
        ds = NeRFLocDataset(bench, split="all", modality="X+C+D")
        manifest = json.loads((bench / "manifest.json").read_text())
        files = [bench / e["file"] for e in manifest["shards"]]
        names = [f"views/{s}/{k}" for s in ("fine", "coarse") for k in ("samples", "rgb", "depth", "opacity")]
        best_plain = best_ds = float("inf")
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            for f in files:
                with h5py.File(f, "r") as h:
                    for v in range(h["views/frame_index"].shape[0]):
                        for n in names:
                            h[n][v]
            best_plain = min(best_plain, time.perf_counter() - t0)
            t0 = time.perf_counter()
            for i in range(len(ds)):
                ds[i]
            best_ds = min(best_ds, time.perf_counter() - t0)
        n = len(ds)
        print(f"views: {n} (both streams, X+C+D)")
        print(f"plain sequential h5py read: {n / best_plain:8.1f} views/s")
        print(f"NeRFLocDataset:             {n / best_ds:8.1f} views/s")
        print(f"ratio Dataset / plain:      {best_plain / best_ds:8.2f}")
        ds.close()


if __name__ == "__main__":
    main()
