"""Seconds per clip and per view of `nerflocbench build`, tiny and default presets.

    python benchmarks/build.py [--clips 1] [--frames 90] [--presets tiny,default] [--threads 2]

Writes synthetic clips to a temp folder, builds each preset, and prints the NeRF fit time,
the sampling/rendering time per view and the total per clip.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clips", type=int, default=1)
    ap.add_argument("--frames", type=int, default=90)
    ap.add_argument("--size", default="360x480")
    ap.add_argument("--presets", default="tiny,default")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--keep", type=Path, default=None,
                    help="build under this folder and keep it (default: a temp folder)")
    args = ap.parse_args()
    import torch
    torch.set_num_threads(args.threads)
    from nerflocbench.dataset.build import build
    from nerflocbench.dataset.torch_dataset import load_manifest
    from nerflocbench.io.synth import generate_clips
    w, h = (int(x) for x in args.size.split("x"))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = args.keep or Path(tmp)
        clips = generate_clips(Path(tmp) / "clips", num_clips=args.clips, seed=100,
                               num_frames=args.frames, width=w, height=h, progress=False)
        for preset in args.presets.split(","):
            out = Path(tmp) / f"bench_{preset}"
            t0 = time.perf_counter()
            build([str(c) for c in clips], out, preset=preset, threads=args.threads, progress=False)
            total = time.perf_counter() - t0
            entries = load_manifest(out)["shards"]
            views = sum(e["views"] for e in entries)
            fit = sum(e["seconds"]["fit"] for e in entries)
            render = sum(e["seconds"]["total"] - e["seconds"]["fit"] for e in entries)
            size = sum(e["bytes"] for e in entries) / 2 ** 20
            print(f"[{preset}] {len(entries)} clip(s), {views} views: {total / len(entries):.1f} s/clip "
                  f"(NeRF fit {fit / len(entries):.1f} s, sampling+rendering+writing "
                  f"{render / views:.2f} s/view), {size / len(entries):.1f} MiB/shard, "
                  f"mean held-out PSNR {sum(e['nerf_psnr_heldout'] for e in entries) / len(entries):.2f} dB")


if __name__ == "__main__":
    main()
