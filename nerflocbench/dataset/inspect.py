"""Human-readable summaries of shards and built benchmarks (``nerflocbench inspect``)."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from .reader import open_shard
from .schema import load_schema


def _mib(n: int) -> str:
    return f"{n / 2 ** 20:.1f} MiB"


def shard_summary(path: str | Path) -> str:
    """Views, objects, PSNR, sizes and storage of one shard."""
    path = Path(path)
    lines = []
    with open_shard(path) as shard:
        a = shard.attrs
        s = shard["views/fine/samples"]
        v, h, w, n, _ = s.shape
        lines.append(f"shard {path.name}: clip {a['clip_id']}, schema v{a['schema_version']}, "
                     f"toolkit {a['toolkit_version']}")
        lines.append(f"  views: {v} ({int(shard['views/is_novel'][()].sum())} novel), rays "
                     f"{h}x{w} (HxW), {n} samples, depth range [{a['near']:.3f}, {a['far']:.3f}] m,"
                     f" coarse focal f/{a['coarse_focal_divisor']:g}")
        lines.append(f"  NeRF held-out PSNR: {a['nerf_psnr_heldout']:.2f} dB; config "
                     f"{str(a['config_hash'])[:12]}")
        cats = shard.categories()
        vis = shard["views/gt_visibility"][()]
        scale = shard["objects/scale"][()]
        ids = shard["objects/instance_id"][()]
        lines.append(f"  objects: {len(cats)}")
        for j, c in enumerate(cats):
            seen = int((vis[:, j] > 0).sum()) if vis.size else 0
            size = " x ".join(f"{x:.3f}" for x in scale[j])
            lines.append(f"    id {int(ids[j])}: {c}, {size} m, visible in {seen}/{v} views")
        lines.append(f"  file size: {_mib(path.stat().st_size)}")
        for stream in load_schema().streams:
            ds = shard[f"views/{stream}/samples"]
            raw = int(np.prod(ds.shape)) * ds.dtype.itemsize
            lines.append(f"    {stream} samples: {ds.dtype}, chunks {ds.chunks}, "
                         f"{ds.compression or 'uncompressed'}, {_mib(raw)} raw")
    return "\n".join(lines)


def bench_summary(manifest: dict) -> str:
    """Splits, clips, views and classes of a built benchmark from its manifest."""
    shards = manifest["shards"]
    lines = [f"benchmark: {len(shards)} shards, schema v{manifest['schema_version']}, "
             f"preset {manifest['config']['preset']['name']}"]
    for split, ids in manifest["splits"].items():
        views = sum(e["views"] for e in shards if e["clip_id"] in set(ids))
        lines.append(f"  {split}: {len(ids)} clips, {views} views")
    cats = Counter(c for e in shards for c in e["categories"])
    lines.append("  objects by class: " + ", ".join(f"{k} {n}" for k, n in sorted(cats.items())))
    if manifest.get("poor_fits"):
        lines.append(f"  poor NeRF fits: {', '.join(manifest['poor_fits'])}")
    if manifest.get("failures"):
        lines.append(f"  failed clips: {', '.join(manifest['failures'])}")
    total = sum(e["bytes"] for e in shards)
    lines.append(f"  total size: {_mib(total)}")
    return "\n".join(lines)
