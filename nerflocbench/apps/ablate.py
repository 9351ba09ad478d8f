"""The paper's ablations in one call (``nerflocbench ablate``): train and score a grid of runs.

Grid (:func:`ablation_grid`), NeRF-Loc unless stated, defaults X (NeRF-Loc's; the baselines
X+C+D, see ``registry.default_modality``) / attention / both:

* modality: X, C, D, X+C, X+D, C+D, X+C+D (docs/EVALUATION.md, "Modality ablation");
* fusion: attention, mlp;
* streams: fine, coarse, both;
* baselines ``3detr``, ``cdpn``, ``detr3d`` in single-view (``streams fine``) and multi-view
  (``streams both``) mode - only those registered in the trainer's ``METHODS``; the others are
  listed in ``skipped`` (and printed), never dropped silently.

Rows that describe the same configuration (X / attention / both appears in all three
NeRF-Loc groups) share one trained run. Each run lives in
``OUT/<method>_<modality>_<fusion>_<streams>-<config hash[:10]>/`` (trainer files) with its
scores in ``score-<split>-<protocol>/`` (``metrics.json`` etc., see
:mod:`nerflocbench.evaluation.scoring`).

Resumable: a run whose scores exist with the same ``config_hash`` (sha256 of the resolved
training config), split, protocol and benchmark manifest is reused without training or
scoring; an interrupted training continues from its ``last.pt`` (the folder name carries the
config hash, so a changed config never resumes another's checkpoint); a finished training
without scores is only scored. Training goes through
:func:`nerflocbench.training.trainer.train` (no subprocesses). Because it trains, it sits
above evaluation (layer 8 of ``docs/ARCHITECTURE.md``), beside the demo.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable, Collection, Mapping

from ..atomic import write_text_atomic
from ..dataset.manifest import is_manifest_hash
from ..errors import NerfLocBenchError
from ..evaluation.metadata import config_hash
from ..evaluation.reports import pct
from ..evaluation.scoring import save_result, score_checkpoint
from ..evaluation.validation import validation_callback

__all__ = ["BASELINES", "MODALITIES", "AblationRun", "ablation_grid", "run_ablation",
           "format_ablation_table"]

MODALITIES = ("X", "C", "D", "X+C", "X+D", "C+D", "X+C+D")
FUSIONS = ("attention", "mlp")
STREAMS = ("fine", "coarse", "both")
BASELINES = ("3detr", "cdpn", "detr3d")
BASELINE_MODES = (("single-view", "fine"), ("multi-view", "both"))


@dataclass(frozen=True)
class AblationRun:
    """One row of the ablation table: ``group`` (modality, fusion, streams, baselines),
    ``label`` (what the row shows), and the run's method / modality / fusion / streams."""

    group: str
    label: str
    method: str = "nerfloc"
    modality: str = "X"
    fusion: str = "attention"
    streams: str = "both"


def ablation_grid(methods: Collection[str]) -> tuple[list[AblationRun], list[str]]:
    """``(rows, skipped)``: the grid of the module doc for the registered ``methods``;
    ``skipped`` names the baselines that are not registered."""
    from ..training.registry import default_modality
    rows = [AblationRun("modality", m, modality=m) for m in MODALITIES]
    base = default_modality("nerfloc")
    rows += [AblationRun("fusion", f, modality=base, fusion=f) for f in FUSIONS]
    rows += [AblationRun("streams", s, modality=base, streams=s) for s in STREAMS]
    skipped = []
    for b in BASELINES:
        if b not in methods:
            skipped.append(b)
            continue
        rows += [AblationRun("baselines", f"{b} {mode}", method=b, modality=default_modality(b),
                             streams=s)
                 for mode, s in BASELINE_MODES]
    return rows, skipped


def _run_name(run: AblationRun, chash: str) -> str:
    return (f"{run.method}_{run.modality.replace('+', '')}_{run.fusion}_{run.streams}"
            f"-{chash[:10]}")


def _finished_scores(path: Path, chash: str, split: str, protocol: str,
                     bench_hash: str, bench) -> dict | None:
    if not path.is_file():
        return None
    try:
        m = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    ok = (m.get("config_hash") == chash and m.get("split") == split
          and m.get("protocol") == protocol
          and is_manifest_hash(m.get("manifest_hash"), bench, bench_hash))
    return m if ok else None


def format_ablation_table(rows: list[Mapping], skipped: list[str] = ()) -> str:
    """Markdown pipe table like the paper's: one row per run, mAP@0.1 / @0.5 / @0.9 and
    Average in percent (two decimals); the skipped baselines are named below it."""
    lines = ["| group | run | mAP@0.1 | mAP@0.5 | mAP@0.9 | Average |",
             "| --- | --- | ---: | ---: | ---: | ---: |"]
    for r in rows:
        if r.get("status", "").startswith("failed"):
            cells = ["failed"] * 4
        else:
            cells = [pct(r.get(k)) for k in ("mAP@0.1", "mAP@0.5", "mAP@0.9", "Average")]
        lines.append(f"| {r['group']} | {r['label']} | " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    if skipped:
        text += (f"\nskipped (not registered in the trainer's METHODS): "
                 f"{', '.join(skipped)}\n")
    return text


def run_ablation(bench: str | os.PathLike, preset: str = "tiny",
                 out: str | os.PathLike = "runs/ablate", split: str = "test-scenes",
                 protocol: str = "ranked", *, epochs: int | None = None,
                 batch_size: int | None = None, device: str = "auto", seed: int = 0,
                 model_overrides: Mapping | None = None,
                 train_overrides: Mapping | None = None, score_batch_size: int = 8,
                 figures: bool = False, progress: bool = False,
                 log: Callable[[str], None] = print) -> dict:
    """Train (or reuse) and score every run of :func:`ablation_grid`.

    Args:
        bench: the benchmark folder; preset: trainer preset (``tiny`` / ``default``);
        out: folder of the runs and the table; split / protocol: what is scored;
        epochs, batch_size, model_overrides, train_overrides, seed, device: passed to
        :class:`~nerflocbench.training.trainer.TrainConfig` (they enter the config hash);
        score_batch_size: batch size of prediction; figures: also write PR curves and
        qualitative PNGs per run.

    Returns:
        ``{"rows": [per row: group, label, method, modality, fusion, streams, run, status
        (trained | scored | reused | failed: message), mAP@0.1, mAP@0.5, mAP@0.9, Average],
        "skipped": [baselines not registered], "failed": [labels], "table": markdown,
        "paths": {"md", "csv", "json"}}``. A failing run is recorded and the others go on.
    """
    from ..dataset.bench import Bench
    from ..training.checkpoint import Checkpoint
    from ..training.config import TrainConfig
    from ..training.registry import METHODS, load_methods
    from ..training.trainer import train

    load_methods()
    # the one read and verification, before any run; every training and score gets this Bench
    given, bench = bench, Bench.open(bench, ["train", "val", split])
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    bench_hash = bench.manifest_hash
    grid, skipped = ablation_grid(METHODS)
    if skipped:
        log(f"ablate: skipping baselines not registered in METHODS: {', '.join(skipped)}")
    done: dict[str, dict] = {}  # config hash -> outcome, shared by identical rows
    rows = []
    for i, run in enumerate(grid):
        cfg = TrainConfig(bench=bench, method=run.method, preset=preset,
                          modality=run.modality, fusion=run.fusion, streams=run.streams,
                          seed=seed, device=device, epochs=epochs, batch_size=batch_size,
                          resume=True, model_overrides=dict(model_overrides or {}),
                          train_overrides=dict(train_overrides or {}), progress=progress)
        row = {**asdict(run), "run": None}
        chash = None
        try:
            chash = config_hash(cfg.resolve())
            run_dir = out / _run_name(run, chash)
            row["run"] = run_dir.name
            if chash not in done:
                done[chash] = _do_run(cfg, run_dir, chash, bench, split, protocol, bench_hash,
                                      score_batch_size, device, figures, log,
                                      f"[{i + 1}/{len(grid)}] {run.group} {run.label}",
                                      Checkpoint.load, train)
        except Exception as exc:  # noqa: BLE001 - one failing run must not stop the grid
            msg = str(exc).splitlines()[0] if str(exc) else ""
            log(f"ablate: {run.group} {run.label} failed: {type(exc).__name__}: {msg}")
            outcome = {"status": f"failed: {type(exc).__name__}: {msg}", "metrics": None}
            if chash is not None:
                done[chash] = outcome
        else:
            outcome = done[chash]
        row["status"] = outcome["status"]
        m = outcome["metrics"]
        if m is not None:
            row.update({"mAP@0.1": m["mAP"].get("0.1"), "mAP@0.5": m["mAP"].get("0.5"),
                        "mAP@0.9": m["mAP"].get("0.9"), "Average": m["average"]})
        rows.append(row)
    table = format_ablation_table(rows, skipped)
    paths = {"md": out / "ablation.md", "csv": out / "ablation.csv", "json": out / "ablation.json"}
    header = (f"# Ablation ({preset} preset, split {split}, protocol {protocol}, AP in %)\n\n")
    write_text_atomic(paths["md"], header + table)
    import pandas as pd
    write_text_atomic(paths["csv"], pd.DataFrame(rows).to_csv(index=False))
    write_text_atomic(paths["json"], json.dumps({"bench": str(given), "manifest_hash": bench_hash,
                                         "preset": preset, "split": split,
                                         "protocol": protocol, "rows": rows,
                                         "skipped": skipped}, indent=1))
    failed = [r["label"] for r in rows if r["status"].startswith("failed")]
    return {"rows": rows, "skipped": skipped, "failed": failed, "table": table, "paths": paths}


def _do_run(cfg, run_dir: Path, chash: str, bench, split, protocol, bench_hash,
            score_batch_size, device, figures, log, title, load, train) -> dict:
    """One row's run: reused when its scores are there, else trained (or resumed) unless
    ``run_dir/last.pt`` is finished, then scored. ``load``: :meth:`Checkpoint.load`; a
    ``last.pt`` is read once for the check, the resume and the score (a trained one again)."""
    score_dir = run_dir / f"score-{split}-{protocol}"
    m = _finished_scores(score_dir / "metrics.json", chash, split, protocol, bench_hash, bench)
    if m is not None:
        log(f"ablate {title}: finished earlier, reused ({run_dir.name})")
        return {"status": "reused", "metrics": m}
    ckpt = run_dir / "last.pt"
    epochs = cfg.resolve()["train"]["epochs"]
    status = "scored"
    loaded = load(ckpt) if ckpt.is_file() else None
    if loaded is None or loaded.epoch < epochs:
        log(f"ablate {title}: training ({run_dir.name})")
        cfg.out = str(run_dir)
        was = loaded   # the resume reads the last.pt read above, not the file again
        train(cfg, log=log, score_val=validation_callback(),
              open_checkpoint=lambda p: was if was is not None and Path(p) == ckpt else load(p))
        status, loaded = "trained", None   # last.pt written anew: scored from the file
    result = score_checkpoint(ckpt if loaded is None else loaded, bench, split, protocol,
                              batch_size=score_batch_size, device=device)
    if result.metrics["config_hash"] != chash:
        raise NerfLocBenchError(f"{ckpt} holds another configuration than its folder name "
                                f"says; remove {run_dir} to retrain it")
    save_result(result, score_dir, figures=figures, num_qualitative=4 if figures else 0)
    log(f"ablate {title}: mAP@0.5 {pct(result.metrics['mAP'].get('0.5'))}  Average "
        f"{pct(result.metrics['average'])}")
    return {"status": status, "metrics": result.metrics}
