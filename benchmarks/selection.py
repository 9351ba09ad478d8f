"""Rerun a named selection of variants and print val and test-scenes side by side.

A *selection* (``benchmarks/selections.yaml``, each variant's ``model`` and ``train`` overrides
and optionally its own ``epochs``, on top of the selection's own ``model`` and ``train``
overrides, which keep the defaults it was made with where they have changed since; ``--selection geometric`` is the geometric
reference row's own threshold search) is a list of variants of one method, each given by its
overrides as data. Every variant is trained on the bench (``train(TrainConfig(bench,
method=..., preset=..., epochs=..., seed=..., model_overrides=..., train_overrides=...))``,
one-thread processes, ``--lanes`` at a time), its ``best.pt`` (the best val Average of the
training) scored with the ranked protocol on ``val`` and on ``test-scenes``, and the variant
with the highest **val** Average is chosen (the first of equals). The table says so: the
``chosen`` column marks the val choice; test-scenes is printed for the record and never used
to choose. Each run's ``config.json`` (written by the trainer) records its overrides.

Usage::

    python benchmarks/selection.py --bench demo_out/bench --selection nerfloc-paper \\
        --out selection_out [--lanes 2]
    python benchmarks/selection.py --bench demo_out/bench --selection geometric

Resumable: a variant whose run folder holds a finished ``last.pt`` is only scored again.
Figures also go to ``OUT/<selection>/selection.json``.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path

import yaml

HERE = Path(__file__).resolve().parent
SELECTIONS = HERE / "selections.yaml"


def load_selections(path: Path = SELECTIONS) -> dict:
    """The named selections of ``path`` (see its header), checked: every selection has a
    method and a list of named variants whose keys are ``name``, ``model``, ``train``."""
    doc = yaml.safe_load(path.read_text())
    if not isinstance(doc, dict):
        raise SystemExit(f"{path}: expected a mapping of named selections")
    for name, sel in doc.items():
        if not isinstance(sel, dict) or "method" not in sel or not sel.get("variants"):
            raise SystemExit(f"{path}: selection {name!r} needs a method and variants")
        bad = set(sel) - {"about", "method", "epochs", "seed", "preset", "model", "train",
                          "variants"}
        if bad:
            raise SystemExit(f"{path}: {name}: unknown key(s) {sorted(bad)}")
        for v in sel["variants"]:
            bad = set(v) - {"name", "model", "train", "epochs"}
            if "name" not in v or bad:
                raise SystemExit(f"{path}: {name}: a variant needs a name and only model / "
                                 f"train overrides or epochs (got {sorted(v)})")
    return doc


def slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-")[:60] or "variant"


def figures(metrics: dict) -> dict:
    m = metrics["mAP"]
    return {"mAP@0.1": m.get("0.1"), "mAP@0.5": m.get("0.5"), "Average": metrics["average"]}


def overrides(sel: dict, variant: dict, part: str) -> dict:
    """A variant's ``part`` (``model`` or ``train``) overrides: the selection's own (the
    defaults of the time it was made, where they have changed since), then the variant's."""
    return {**(sel.get(part) or {}), **(variant.get(part) or {})}


def run_variant(bench: str, run_dir: str, sel: dict, variant: dict, device: str) -> dict:
    """Train one variant (resuming / skipping a finished run) and score its best.pt on val
    and test-scenes. Runs in a worker process of one torch thread."""
    import torch

    from nerflocbench.evaluation.scoring import score_checkpoint
    from nerflocbench.evaluation.validation import validation_callback
    from nerflocbench.training.checkpoint import config_differences, load_checkpoint
    from nerflocbench.training.config import TrainConfig
    from nerflocbench.training.trainer import train
    torch.set_num_threads(1)
    run = Path(run_dir)
    last = run / "last.pt"
    t0 = time.perf_counter()
    cfg = TrainConfig(bench=bench, out=run_dir, method=sel["method"],
                      preset=sel.get("preset", "tiny"), seed=int(sel.get("seed", 0)),
                      device=device, epochs=variant.get("epochs", sel.get("epochs")),
                      resume=last.is_file(), model_overrides=overrides(sel, variant, "model"),
                      train_overrides=overrides(sel, variant, "train"), progress=False)
    done = False
    if last.is_file():
        state = load_checkpoint(last)
        done = int(state["epoch"]) >= int(state["config"]["train"]["epochs"])
        differ = config_differences(state["config"], cfg) if done else ""
        if differ:   # a finished run of another variant (or an older default): not its row
            raise SystemExit(f"{last}: a finished run of another configuration than variant "
                             f"{variant['name']!r}: {differ}; remove {run} or choose another "
                             f"--out")
    if not done:
        train(cfg, log=lambda s: None, score_val=validation_callback())
    seconds = time.perf_counter() - t0
    ckpt = run / "best.pt" if (run / "best.pt").is_file() else last
    out = {"name": variant["name"], "run": run_dir, "train_seconds": seconds,
           "model": overrides(sel, variant, "model"), "train": overrides(sel, variant, "train"),
           "epochs": variant.get("epochs", sel.get("epochs"))}
    for split in ("val", "test-scenes"):
        out[split] = figures(score_checkpoint(ckpt, bench, split, "ranked",
                                              device=device).metrics)
    return out


def run_geometric(bench: str) -> list[dict]:
    """The geometric row's coordinate search on val, each tried setting also scored on
    test-scenes (for the record)."""
    from nerflocbench.evaluation.geometric import (GeometricConfig, choose_geometric,
                                                   score_geometric)
    chosen, trials = choose_geometric(bench, "val")
    rows = []
    seen = set()
    for t in trials:
        key = json.dumps(t["options"], sort_keys=True)
        if key in seen:
            continue
        seen.add(key)
        cfg = GeometricConfig.from_dict(t["options"])
        val = score_geometric(bench, "val", config=cfg).metrics
        test = score_geometric(bench, "test-scenes", config=cfg).metrics
        diff = {k: v for k, v in t["options"].items()
                if v != GeometricConfig().to_dict()[k]}
        rows.append({"name": ", ".join(f"{k}={v}" for k, v in diff.items()) or "the defaults",
                     "options": t["options"], "val": figures(val),
                     "test-scenes": figures(test), "chosen": cfg == chosen})
    return rows


def pct(x) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


def print_table(name: str, about: str, rows: list[dict]) -> str:
    lines = [f"selection {name}: {about}", "chosen on: val (the highest val Average; "
             "test-scenes printed for the record only)", "",
             "| variant | chosen | val mAP@0.1 / @0.5 / Average | test-scenes mAP@0.1 / @0.5 / "
             "Average |", "|---|---|---|---|"]
    for r in rows:
        v, t = r["val"], r["test-scenes"]
        lines.append(f"| {r['name']} | {'**yes**' if r['chosen'] else ''} | "
                     f"{pct(v['mAP@0.1'])} / {pct(v['mAP@0.5'])} / {pct(v['Average'])} | "
                     f"{pct(t['mAP@0.1'])} / {pct(t['mAP@0.5'])} / {pct(t['Average'])} |")
    text = "\n".join(lines)
    print(text, flush=True)
    return text


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bench", required=True, help="a built benchmark (e.g. demo_out/bench)")
    ap.add_argument("--selection", required=True,
                    help="a name in benchmarks/selections.yaml, or 'geometric'")
    ap.add_argument("--out", default="selection_out", help="runs go to OUT/<selection>/")
    ap.add_argument("--lanes", type=int, default=2, help="variants trained side by side")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--only", default=None,
                    help="comma-separated variant numbers (0 = the first) to run")
    args = ap.parse_args(argv)
    out = Path(args.out) / args.selection
    out.mkdir(parents=True, exist_ok=True)
    if args.selection == "geometric":
        rows = run_geometric(args.bench)
        about = "the geometric row's thresholds (a coordinate search on val)"
    else:
        selections = load_selections()
        if args.selection not in selections:
            raise SystemExit(f"unknown selection {args.selection!r}; known: geometric, "
                             f"{', '.join(selections)}")
        sel = selections[args.selection]
        about = str(sel.get("about", "")).strip()
        variants = list(enumerate(sel["variants"]))
        if args.only:
            keep = {int(x) for x in args.only.split(",")}
            variants = [(i, v) for i, v in variants if i in keep]
        jobs = [(args.bench, str(out / f"{i:02d}-{slug(v['name'])}"), sel, v, args.device)
                for i, v in variants]
        if args.lanes > 1 and len(jobs) > 1:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor
            with ProcessPoolExecutor(max_workers=args.lanes,
                                     mp_context=mp.get_context("spawn")) as pool:
                rows = list(pool.map(run_variant, *zip(*jobs)))
        else:
            rows = [run_variant(*job) for job in jobs]
        best = max(range(len(rows)), key=lambda i: (rows[i]["val"]["Average"] or -1.0, -i))
        for i, r in enumerate(rows):
            r["chosen"] = i == best
    text = print_table(args.selection, about, rows)
    (out / "selection.json").write_text(json.dumps({"selection": args.selection,
                                                    "bench": args.bench, "rows": rows,
                                                    "table": text}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
