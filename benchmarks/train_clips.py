"""How many training clips a demo suite trains on: train-split sizes at one training budget,
chosen on val.

Each variant ``N:E`` is the demo (:mod:`nerflocbench.demo`) of ``--suite`` with N train clips
and E epochs, for ``--methods`` (NeRF-Loc alone by default) and the ``geometric`` row. The
val and test-scenes clips are the same in every variant: the demo takes the first seeds
whose clip ids fall in each split until the split is full (:func:`nerflocbench.demo.
demo_clip_seeds`), so a larger train split only adds train clips. N x E is best kept equal
across variants (the same optimiser steps: the same training time), so that the variants
differ in what they see, not in how long they train.

Variants are prepared smallest first, each starting from the previous one's clips and shards
(:func:`nerflocbench.demo.reuse_demo_inputs`: hard links; a clip and its shard depend on its
seed alone, so they are what a fresh run writes), then trained ``--lanes`` at a time, each in
its own process of ``--threads`` threads (the demo's default on 2 cores is 1 thread a lane;
results depend on the threads, never on the lanes).

Printed per variant and method: the val mAP@0.1 / @0.5 / Average of the checkpoint the demo
scores (``best.pt``, the best val Average), the training steps, then test-scenes' figures of
the same checkpoint, and ``geometric`` on test-scenes. The variant with the best val Average
of the first method is marked **chosen**; test-scenes is printed for the record, never used
to choose.

Usage::

    python benchmarks/train_clips.py --suite hard --variants 9:60,18:30,27:20,36:15 \\
        --out train_clips_out [--methods nerfloc] [--threads 1] [--lanes 2]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path


def parse_variants(text: str) -> list[tuple[int, int]]:
    """``"9:60,18:30"`` -> ``[(9, 60), (18, 30)]`` (train clips, epochs), sorted by clips."""
    out = []
    for part in [p for p in text.split(",") if p.strip()]:
        clips, _, epochs = part.partition(":")
        try:
            n, e = int(clips), int(epochs)
        except ValueError:
            raise SystemExit(f"--variants: {part!r} is not CLIPS:EPOCHS") from None
        if n < 1 or e < 1:
            raise SystemExit(f"--variants: {part!r} needs at least 1 clip and 1 epoch")
        out.append((n, e))
    if not out:
        raise SystemExit("--variants: none given")
    return sorted(set(out))


def variant_config(suite: str, clips: int, epochs: int, methods: tuple[str, ...],
                   data_seed: int = 0):
    """The demo configuration of one variant: the suite's, with ``clips`` train clips (val
    and test-scenes as the suite has them), ``epochs``, ``methods`` and the geometric row."""
    from nerflocbench.demo import demo_config
    base = demo_config(suite)
    return demo_config(suite, split_clips=(clips, *base.split_clips[1:]), epochs=epochs,
                       methods=methods, references=("geometric",), data_seed=data_seed)


def _run(folder: str, config, threads: int, device: str) -> str:
    from nerflocbench.demo import run_demo
    run_demo(folder, config, device=device, threads=threads, lanes=1,
             log=lambda s: None, progress=False)
    return folder


def _val_of_best(run: Path) -> dict:
    """The val figures of the epoch ``best.pt`` holds (``metrics.jsonl``), and its step."""
    import torch
    best = run / "best.pt"
    epoch = int(torch.load(best if best.is_file() else run / "last.pt", map_location="cpu",
                           weights_only=True)["epoch"])
    for line in (run / "metrics.jsonl").read_text().splitlines():
        row = json.loads(line)
        if int(row.get("epoch", -1)) == epoch and "val_average" in row:
            return {"0.1": row["val_mAP"]["0.1"], "0.5": row["val_mAP"]["0.5"],
                    "average": row["val_average"], "epoch": epoch, "step": row.get("step")}
    raise SystemExit(f"{run}: no validation of epoch {epoch} in metrics.jsonl")


def _test(run: Path) -> dict:
    m = json.loads((run / "metrics.json").read_text())
    return {"0.1": m["mAP"]["0.1"], "0.5": m["mAP"]["0.5"], "average": m["average"]}


def pct(x) -> str:
    return "-" if x is None else f"{100 * float(x):.1f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", default="hard", choices=("easy", "hard"))
    ap.add_argument("--variants", default="9:60,18:30,27:20,36:15",
                    help="CLIPS:EPOCHS,... (train clips and epochs of each variant)")
    ap.add_argument("--methods", default="nerfloc")
    ap.add_argument("--out", default="train_clips_out",
                    help="variant N:E goes to OUT/<suite>-<N>clips-<E>ep/")
    ap.add_argument("--data-seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1, help="torch threads per process")
    ap.add_argument("--lanes", type=int, default=2, help="processes side by side")
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args(argv)
    from nerflocbench.demo import prepare_demo

    variants = parse_variants(args.variants)
    methods = tuple(m for m in args.methods.split(",") if m)
    out = Path(args.out)
    folders, configs, previous = [], [], None
    for clips, epochs in variants:                    # smallest first: each reuses the last
        folder = out / f"{args.suite}-{clips}clips-{epochs}ep"
        cfg = variant_config(args.suite, clips, epochs, methods, args.data_seed)
        print(f"prepare {folder} ({clips} train clips)", flush=True)
        prepare_demo(folder, cfg, device=args.device, threads=args.threads, lanes=args.lanes,
                     log=lambda s: None, progress=False, reuse=previous)
        folders.append(folder)
        configs.append(cfg)
        previous = folder
    with ProcessPoolExecutor(max_workers=max(1, min(args.lanes, len(folders))),
                             mp_context=mp.get_context("spawn")) as pool:
        futures = [pool.submit(_run, str(f), c, args.threads, args.device)
                   for f, c in zip(folders, configs)]
        for fut in futures:
            print(f"trained and scored {fut.result()}", flush=True)

    rows = []
    for (clips, epochs), folder in zip(variants, folders):
        for method in methods:
            run = folder / "runs" / method
            rows.append({"clips": clips, "epochs": epochs, "method": method,
                         "val": _val_of_best(run), "test": _test(run),
                         "geometric": _test(folder / "runs" / "geometric")})
    first = [r for r in rows if r["method"] == methods[0]]
    chosen = max(first, key=lambda r: r["val"]["average"])
    print(f"\nsuite {args.suite}; val chooses (best val Average of {methods[0]}), test-scenes "
          "printed for the record; percent\n")
    print("| train clips | epochs | method | steps | val mAP@0.1 | val mAP@0.5 | val Average "
          "| test mAP@0.1 | test mAP@0.5 | test Average | geometric test @0.1 / @0.5 |")
    print("|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---|")
    for r in rows:
        mark = " **chosen**" if r is chosen else ""
        v, t, g = r["val"], r["test"], r["geometric"]
        print(f"| {r['clips']} | {r['epochs']} | {r['method']}{mark} | {v['step']} | "
              f"{pct(v['0.1'])} | {pct(v['0.5'])} | {pct(v['average'])} | {pct(t['0.1'])} | "
              f"{pct(t['0.5'])} | {pct(t['average'])} | {pct(g['0.1'])} / {pct(g['0.5'])} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
