"""The one-command demo: synthetic clips -> benchmark -> four trained methods -> leaderboard.

``nerflocbench demo [--out DIR]`` runs, on an embedded default (procedural clips, tiny
presets), every stage a real study runs:

1. ``synth``: ``num_clips`` clips in the Objectron format under ``DIR/clips/``;
2. ``build``: their NeRFs and shards under ``DIR/bench/`` (tiny build preset);
3. ``train-model``: NeRF-Loc and the 3DETR-, CDPN- and DETR3D-style baselines (tiny presets),
   each under ``DIR/runs/<method>/``;
4. ``score``: each on ``test-scenes`` (ranked protocol) into the same run folder
   (predictions.json, metrics.json, per_class.csv, plots);
5. ``leaderboard``: ``DIR/leaderboard.csv`` and ``DIR/leaderboard.md``.

Every stage is resumable: rerunning the demo skips what is finished.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from .errors import NerfLocBenchError

DEMO_METHODS = ("nerfloc", "3detr", "cdpn", "detr3d")


@dataclass(frozen=True)
class DemoConfig:
    num_clips: int = 8          # seeds 0..7 put 5 clips in train, 2 in val, 1 in test-scenes
    num_frames: int = 40
    width: int = 180
    height: int = 240
    seed: int = 0
    methods: tuple[str, ...] = DEMO_METHODS
    epochs: int | None = None   # None: each method's tiny preset


def run_demo(out_dir: str | os.PathLike = "demo_out", config: DemoConfig = DemoConfig(), *,
             device: str = "auto", threads: int | None = None,
             log: Callable[[str], None] = print, progress: bool = True) -> dict:
    """Run the demo; returns ``{"leaderboard": csv path, "table": markdown text, ...}``."""
    import torch

    from .dataset.build import build
    from .evaluation.leaderboard import export_leaderboard
    from .evaluation.scoring import save_result, score_checkpoint
    from .io.synth import generate_clips
    from .training.trainer import TrainConfig, train

    if threads:
        torch.set_num_threads(threads)
    out = Path(out_dir)
    t0 = time.perf_counter()
    stamp = lambda: f"[{time.perf_counter() - t0:6.0f} s]"  # noqa: E731

    log(f"{stamp()} 1/5 synthetic clips -> {out / 'clips'}")
    clips = _synth_resumable(out / "clips", config, generate_clips, progress)

    log(f"{stamp()} 2/5 build (NeRF fits and shards) -> {out / 'bench'}")
    result = build([str(c) for c in clips], out / "bench", preset="tiny", seed=config.seed,
                   device=device, threads=threads, progress=progress)
    if result["failed"]:
        raise NerfLocBenchError(f"demo build failed for {', '.join(result['failed'])}")

    runs = out / "runs"
    for i, method in enumerate(config.methods):
        run_dir = runs / method
        log(f"{stamp()} 3/5 train {method} ({i + 1}/{len(config.methods)}) -> {run_dir}")
        ckpt = run_dir / "last.pt"
        trained = ckpt.is_file() and _finished(ckpt)
        if not trained:
            train(TrainConfig(bench=str(out / "bench"), out=str(run_dir), method=method,
                              preset="tiny", seed=config.seed, device=device,
                              epochs=config.epochs, resume=ckpt.is_file(),
                              progress=progress), log=lambda s: None)
        log(f"{stamp()} 4/5 score {method} on test-scenes")
        scored = score_checkpoint(ckpt, out / "bench", "test-scenes", "ranked", device=device)
        save_result(scored, run_dir)

    log(f"{stamp()} 5/5 leaderboard -> {out / 'leaderboard.csv'}")
    export_leaderboard(runs, "csv", out / "leaderboard.csv")
    table, _ = export_leaderboard(runs, "md", out / "leaderboard.md")
    log(table)
    log(f"{stamp()} done. leaderboard: {out / 'leaderboard.csv'}; shards: {out / 'bench'}/shards; "
        f"runs: {runs}/<method>/ (last.pt, predictions.json, metrics.json, plots)")
    return {"leaderboard": str(out / "leaderboard.csv"), "table": table,
            "bench": str(out / "bench"), "runs": str(runs),
            "seconds": time.perf_counter() - t0}


def _synth_resumable(root: Path, config: DemoConfig, generate_clips, progress: bool) -> list[Path]:
    """Generate the demo clips, skipping the ones already on disk (complete folders)."""
    paths = []
    for i in range(config.num_clips):
        seed = config.seed + i
        folder = root / f"synth_{seed:05d}"
        if not all((folder / f).is_file() for f in ("video.MOV", "geometry.pbdata",
                                                     "annotation.pbdata")):
            generate_clips(root, num_clips=1, seed=seed, num_frames=config.num_frames,
                           width=config.width, height=config.height, progress=progress)
        paths.append(folder)
    return paths


def _finished(ckpt: Path) -> bool:
    """Whether a checkpoint reached its configured last epoch."""
    from .training.trainer import load_checkpoint
    state = load_checkpoint(ckpt)
    return int(state["epoch"]) >= int(state["config"]["train"]["epochs"])
