"""Forward + backward time of one training batch of NeRF-Loc, per modality and model size (CPU).

    python benchmarks/train_step.py [--sizes tiny,default] [--modalities X,C,...] [--reps 3]
                                    [--threads 1] [--tokens preset,slice,patch]
                                    [--heads preset,corners]

For each (size, tokens, head, modality) it builds the network of that preset (``preset``: the
preset's own tokens / head, with everything else the preset sets, e.g. the tiny preset's crop
refinement) on random inputs of the build preset's shape (the shapes of
:data:`nerflocbench.dataset.build_config.PRESETS`: tiny 48 x 36 rays x 32 samples, batch 4; default
240 x 180 rays x 64 samples, batch ``--default-batch``, 2 by default to keep a CPU run short;
the paper trains with 8 per GPU), runs one warm-up step, then ``--reps`` timed steps of
forward, set loss (with Hungarian matching on two fake objects per view) and backward, and
prints the median seconds per batch and views per second. Inputs are random: the cost does not depend on their values.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from nerflocbench.dataset.build_config import PRESETS as BUILD_PRESETS
from nerflocbench.dataset.torch_dataset import parse_modality
from nerflocbench.detection.frame import normalise
from nerflocbench.detection.losses import SetCriterion
from nerflocbench.training.config import PRESETS

SHAPES = {k: (BUILD_PRESETS[k].height, BUILD_PRESETS[k].width, BUILD_PRESETS[k].num_samples)
          for k in ("tiny", "default")}                   # H, W, N of the build presets
ALL_MODALITIES = ["X", "C", "D", "X+C", "X+D", "C+D", "X+C+D"]


def fake_batch(b: int, h: int, w: int, n: int, modality: tuple[str, ...]) -> dict:
    g = torch.Generator().manual_seed(0)
    batch = {"t": torch.linspace(0.5, 4.0, n).repeat(b, 1),
             "up": torch.tensor([[0.0, -0.9, 0.44]]).repeat(b, 1)}   # a camera pitched down
    for s in ("fine", "coarse"):
        k = torch.tensor([[0.9 * w, 0, w / 2], [0, 0.9 * w, h / 2], [0, 0, 1.0]])
        batch[f"{s}_K"] = k.repeat(b, 1, 1)
        if "X" in modality:
            x = torch.rand(b, h, w, n, 4, generator=g)
            x[..., 3] *= 30
            batch[f"{s}_samples"] = x
        if "C" in modality:
            batch[f"{s}_rgb"] = torch.rand(b, h, w, 3, generator=g)
        if "D" in modality:
            batch[f"{s}_depth"] = torch.rand(b, h, w, generator=g) * 3
            batch[f"{s}_opacity"] = torch.rand(b, h, w, generator=g)
    corners = torch.rand(b, 2, 8, 3, generator=g) * 0.3 + torch.tensor([0.0, 0.0, 2.0])
    corners = normalise(corners, batch["t"])
    targets = [{"labels": torch.tensor([1, 6]), "corners": corners[i]} for i in range(b)]
    return batch, targets


def time_step(size: str, tokens: str, modality: str, head: str, batch_size: int, reps: int):
    from nerflocbench.model import NeRFLoc, NeRFLocConfig
    h, w, n = SHAPES[size]
    # the model options a NeRF-Loc run of this preset starts from (the preset's own NeRF-Loc
    # values, e.g. the tiny preset's crop steps and depth groups, included)
    opts = {**PRESETS[size].method_model("nerfloc"), "modality": modality, "num_samples": n,
            "height": h, "width": w}
    if tokens != "preset":
        opts["tokens"] = tokens
    if head != "preset":
        opts["head"] = head
        opts["upright"] = opts.get("upright", False) and head == "box"   # upright needs a box
    if opts.get("decoder") == "dense" and opts.get("tokens") == "slice":
        opts["decoder"] = "queries"                      # slices have no cell anchors
    torch.manual_seed(0)
    model = NeRFLoc(NeRFLocConfig.from_dict(opts)).train()
    crit = SetCriterion()
    batch, targets = fake_batch(batch_size, h, w, n, parse_modality(modality))
    times = []
    for r in range(reps + 1):
        model.zero_grad(set_to_none=True)
        t0 = time.perf_counter()
        loss = crit(model(batch), targets)["loss"]
        loss.backward()
        if r:
            times.append(time.perf_counter() - t0)
    sec = statistics.median(times)
    nparam = sum(p.numel() for p in model.parameters())
    return sec, batch_size / sec, nparam


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="tiny,default")
    ap.add_argument("--modalities", default=",".join(ALL_MODALITIES))
    ap.add_argument("--tokens", default="preset,slice,patch")
    ap.add_argument("--heads", default="preset")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--tiny-batch", type=int, default=4)
    ap.add_argument("--default-batch", type=int, default=2)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, CPU, {args.threads} thread(s), median of {args.reps}")
    print(f"{'size':8s} {'tokens':6s} {'head':7s} {'modality':8s} {'batch':>5s} {'params':>8s} "
          f"{'s/batch':>8s} {'views/s':>8s}")
    for size in args.sizes.split(","):
        bs = args.tiny_batch if size == "tiny" else args.default_batch
        for tokens in args.tokens.split(","):
            for head in args.heads.split(","):
                for mod in args.modalities.split(","):
                    if tokens == "slice" and "X" not in mod:
                        continue
                    sec, vps, nparam = time_step(size, tokens, mod, head, bs, args.reps)
                    print(f"{size:8s} {tokens:6s} {head:7s} {mod:8s} {bs:5d} "
                          f"{nparam / 1e6:7.2f}M {sec:8.3f} {vps:8.1f}", flush=True)


if __name__ == "__main__":
    main()
