"""Generalisation of the trained methods: seen views, unseen views of seen clips, unseen scenes.

What it measures. Every method (``--methods``, default NeRF-Loc and the 3DETR-, CDPN- and
DETR3D-style baselines) is trained once per seed (``--seeds``) for ``--epochs`` epochs with the
tiny presets on the benchmark's ``train`` split; the chosen checkpoint (``best.pt``, the best
validation Average, else ``last.pt``) is scored (``ranked`` protocol, on the CPU) on

- ``train``       the views it was trained on (fit),
- ``test-views``  the held-out views (index % 5 == 4) of the training clips (new viewpoints of
                  seen scenes),
- ``test-scenes`` whole clips never seen (new scenes).

The gap train -> test-views -> test-scenes is the generalisation gap. Beside the methods, the
seed-independent reference rows: ``prior`` (per-class mean training box, looks at no input)
``gt-snapped`` (ground truth snapped to the sample grid: what the grid alone costs a perfect
detector, not a ceiling) and ``geometric`` (the classical occupancy detector, thresholds
chosen on val).
Printed: per method and split, mAP@0.1, mAP@0.5 and Average (mean mAP over the IoU
thresholds 0.1..0.9) in percent, as mean +- sample std [min-max] over the seeds; the wall
seconds of every training and scoring; and, with ``--curve K1,K2,...``, a learning curve:
NeRF-Loc (seed 0) trained on the first K usable train clips only (a sub-benchmark under
``OUT/curve/k<K>/bench`` whose manifest lists those K train clips plus every val and
test-scenes clip, its shards symlinked), scored on test-scenes (with the prior of the same K
clips beside it). With a fixed number of epochs a smaller K also means fewer optimiser
steps; ``--curve-match-steps`` scales the curve's epochs by (train clips / K) instead.

Over data seeds (new clips) instead, ``--data-seeds S1,S2,...`` runs (or resumes) the whole
demo once per data seed (``nerflocbench demo --suite SUITE --data-seed S`` into
``OUT/data<S>``: other clips, the same training seed 0) and prints each method's test-scenes
mAP@0.1, mAP@0.5 and Average per data seed and as mean +- sample std [min-max] over them; with
``--reference DEMO_DIR`` also whether each lies inside that demo's 95 % interval (its
``leaderboard.csv``, a bootstrap over its test clips).

Usage::

    python benchmarks/generalisation.py --bench demo_out/bench --seeds 0,1,2 --epochs 60 \\
        --curve 3,6,9
    python benchmarks/generalisation.py --data-seeds 100,200 --out gen_data \\
        --reference demo_out
    python benchmarks/generalisation.py --clips 16 --build-out gen_out --out gen_out/runs

The second synthesises 16 clips (30 frames, 180 x 240, three objects each from cereal box,
cup and laptop) under ``gen_out/clips`` and builds them (tiny preset, 12 observation and 12
novel views per clip) into ``gen_out/bench`` first. Resumable: a training whose ``last.pt``
reached its epochs is not run again (an interrupted one is resumed), so a rerun only scores;
runs go to ``OUT/runs/<method>/seed<S>-e<E>/``. Timings depend on the machine and its load
(``--threads``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

METHODS = ("nerfloc", "nerfloc-paper", "3detr", "cdpn", "detr3d")
SPLITS = ("train", "test-views", "test-scenes")
REFERENCES = ("prior", "gt-snapped", "geometric")
SYNTH_CATEGORIES = ("cereal_box", "cup", "laptop")
TIME_FILE = "generalisation_time.json"


# ------------------------------------------------------------------------------ arguments
def _int_list(text: str) -> list[int]:
    try:
        vals = [int(p) for p in text.split(",") if p.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected integers separated by commas, got {text!r}")
    if not vals:
        raise argparse.ArgumentTypeError("expected at least one integer")
    return vals


def _method_list(text: str) -> list[str]:
    vals = [p.strip() for p in text.split(",") if p.strip()]
    bad = [v for v in vals if v not in METHODS]
    if bad or not vals:
        raise argparse.ArgumentTypeError(f"unknown method(s) {', '.join(bad) or '(none)'}; "
                                         f"choose from {', '.join(METHODS)}")
    return vals


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    src = ap.add_argument_group("benchmark (one of)")
    src.add_argument("--bench", help="an already built benchmark (manifest.json + shards/)")
    src.add_argument("--clips", type=int, help="synthesise and build N clips first (with "
                     "--build-out)")
    src.add_argument("--build-out", help="folder for the synthesised clips (DIR/clips) and "
                     "the built benchmark (DIR/bench)")
    src.add_argument("--clip-seed", type=int, default=0,
                     help="seed of the first synthesised clip (clip i uses seed + i; default 0)")
    ap.add_argument("--methods", type=_method_list, default=list(METHODS),
                    help=f"comma-separated methods (default {','.join(METHODS)})")
    ap.add_argument("--seeds", type=_int_list, default=[0, 1, 2],
                    help="comma-separated training seeds (default 0,1,2)")
    ap.add_argument("--epochs", type=int, default=60, help="epochs per training (default 60)")
    ap.add_argument("--out", default="generalisation_out",
                    help="folder for the runs (default generalisation_out)")
    ap.add_argument("--curve", type=_int_list, default=None,
                    help="learning curve: NeRF-Loc (seed 0) on the first K train clips, e.g. "
                    "3,6,9")
    ap.add_argument("--curve-match-steps", action="store_true",
                    help="train the curve's runs for epochs x (train clips / K) epochs, so "
                    "that every K gets about as many optimiser steps as the full bench")
    ap.add_argument("--device", default="auto",
                    help="training device (default auto); scoring always runs on the CPU")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    ap.add_argument("--data-seeds", type=_int_list, default=None,
                    help="run the demo once per data seed (new clips) into OUT/data<S> and "
                         "report mean +- std over them")
    ap.add_argument("--suite", default="easy", help="the demo's suite with --data-seeds")
    ap.add_argument("--reference", default=None,
                    help="with --data-seeds: a demo folder whose leaderboard intervals each "
                         "data seed is checked against")
    args = ap.parse_args(argv)
    if args.data_seeds is not None:
        if args.bench is not None or args.clips is not None:
            ap.error("--data-seeds runs its own demos; give neither --bench nor --clips")
        return args
    if (args.bench is None) == (args.clips is None):
        ap.error("give either --bench DIR or --clips N --build-out DIR")
    if args.clips is not None:
        if args.build_out is None:
            ap.error("--clips needs --build-out DIR")
        if args.clips < 1:
            ap.error("--clips must be at least 1")
    elif args.build_out is not None:
        ap.error("--build-out goes with --clips (with --bench nothing is built)")
    if args.epochs < 1:
        ap.error("--epochs must be at least 1")
    if args.curve and min(args.curve) < 1:
        ap.error("--curve sizes must be at least 1")
    return args


# ------------------------------------------------------------------------------ benchmark
def synth_and_build(n: int, out: Path, seed: int, device: str, threads: int | None) -> Path:
    """Synthesise ``n`` clips under ``out/clips`` (skipping complete ones) and build them into
    ``out/bench`` (the build skips finished shards). Returns the bench folder."""
    from nerflocbench.dataset.build import build
    from nerflocbench.errors import NerfLocBenchError
    from nerflocbench.io.synth import generate_clips

    root = out / "clips"
    folders = []
    t0 = time.perf_counter()
    for i in range(n):
        folder = root / f"synth_{seed + i:05d}"
        if not all((folder / f).is_file()
                   for f in ("video.MOV", "geometry.pbdata", "annotation.pbdata")):
            generate_clips(root, num_clips=1, seed=seed + i, num_frames=30, width=180,
                           height=240, progress=False, category_pool=SYNTH_CATEGORIES,
                           num_objects=3)
        folders.append(folder)
    t1 = time.perf_counter()
    result = build([str(f) for f in folders], out / "bench", preset="tiny", views=12,
                   novel_views=12, device=device, threads=threads, progress=False)
    if result["failed"]:
        raise NerfLocBenchError("build failed for " + "; ".join(
            f"{k}: {v}" for k, v in sorted(result["failed"].items())))
    print(f"synthesised {n} clips in {t1 - t0:.0f} s, built {result['built']} shards in "
          f"{time.perf_counter() - t1:.0f} s -> {out / 'bench'}")
    return out / "bench"


def split_summary(bench) -> dict[str, tuple[int, int]]:
    """(clips, views) per split (views as the dataset counts them, poor fits excluded) of a
    :class:`~nerflocbench.dataset.bench.Bench` (or its folder)."""
    from nerflocbench.dataset.torch_dataset import NeRFLocDataset
    out = {}
    for split in ("train", "val", "test-views", "test-scenes"):
        ds = NeRFLocDataset(bench, split, streams=("fine",), modality="D")
        try:
            out[split] = (len({cid for _, cid, _ in ds.items}), len(ds))
        finally:
            ds.close()
    return out


# ------------------------------------------------------------------------------ metrics
def _ap_at(mAP: dict, thr: float):
    for key, val in (mAP or {}).items():
        try:
            if abs(float(key) - thr) < 1e-9:
                return val
        except ValueError:
            continue
    return None


def figures(metrics: dict) -> dict:
    """{"map10", "map50", "avg"} as fractions (None where undefined) and ``num_views``."""
    return {"map10": _ap_at(metrics.get("mAP"), 0.1), "map50": _ap_at(metrics.get("mAP"), 0.5),
            "avg": metrics.get("average"), "num_views": int(metrics.get("num_views") or 0)}


def score_one(fn) -> tuple[dict | None, str | None, float]:
    """Run a scoring call; (figures or None, reason when n/a, seconds)."""
    t0 = time.perf_counter()
    try:
        result = fn()
    except Exception as exc:  # noqa: BLE001 - a split that cannot be scored prints n/a
        return None, f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}", \
            time.perf_counter() - t0
    fig = figures(result.metrics)
    if fig["num_views"] == 0:
        return None, "no views", time.perf_counter() - t0
    return fig, None, time.perf_counter() - t0


def fmt_stats(vals: list) -> str:
    """Percent: ``mean +- std [min-max]`` over the defined values (sample std, n-1)."""
    v = [100.0 * x for x in vals if x is not None]
    if not v:
        return "n/a"
    if len(v) == 1:
        s = f"{v[0]:.1f}"
    else:
        a = np.asarray(v)
        s = f"{a.mean():.1f} ± {a.std(ddof=1):.1f} [{a.min():.1f}-{a.max():.1f}]"
    missing = len(vals) - len(v)
    return s + (f" ({missing} n/a)" if missing else "")


def fmt_pct(x) -> str:
    return "n/a" if x is None else f"{100.0 * x:.1f}"


def print_table(headers: list[str], rows: list[list[str]]) -> None:
    widths = [max(len(str(r[i])) for r in [headers] + rows) for i in range(len(headers))]
    line = lambda r: "  ".join(str(c).ljust(w) for c, w in zip(r, widths)).rstrip()  # noqa: E731
    print(line(headers))
    print("  ".join("-" * w for w in widths))
    for r in rows:
        print(line(r))


# ------------------------------------------------------------------------------ training
def _read_time(run_dir: Path) -> float:
    try:
        return float(json.loads((run_dir / TIME_FILE).read_text())["train_seconds"])
    except (OSError, ValueError, KeyError, TypeError):
        return float("nan")


def ensure_trained(bench: Path, run_dir: Path, method: str, seed: int, epochs: int,
                   device: str) -> tuple[Path, str, float]:
    """Train (or resume, or skip a finished) run. Returns (checkpoint to score, status,
    training wall seconds: this invocation's plus earlier ones recorded in the run folder)."""
    from nerflocbench.dataset.manifest import manifest_hash
    from nerflocbench.errors import NerfLocBenchError
    from nerflocbench.evaluation.validation import validation_callback
    from nerflocbench.training.checkpoint import config_differences, load_checkpoint
    from nerflocbench.training.config import TrainConfig
    from nerflocbench.training.trainer import train

    last = run_dir / "last.pt"
    status = "trained"
    earlier = 0.0
    cfg = TrainConfig(bench=str(bench), out=str(run_dir), method=method, preset="tiny",
                      seed=seed, epochs=epochs, device=device, resume=last.is_file(),
                      progress=False)
    if last.is_file():
        state = load_checkpoint(last)
        if state["manifest_hash"] != manifest_hash(bench):
            raise NerfLocBenchError(f"{last} was trained on a benchmark with another manifest; "
                                    f"choose another --out or remove {run_dir}")
        differ = config_differences(state["config"], cfg)
        if differ:   # e.g. a run of an older preset: it would be reported as today's
            raise NerfLocBenchError(f"{last} was trained with another configuration: "
                                    f"{differ}; choose another --out or remove {run_dir}")
        done, planned = int(state["epoch"]), int(state["config"]["train"]["epochs"])
        del state
        if done >= planned and planned == epochs:
            status = "done earlier"
        else:
            status = f"resumed after epoch {done}"
            prev = _read_time(run_dir)
            earlier = 0.0 if math.isnan(prev) else prev
    if status != "done earlier":
        t0 = time.perf_counter()
        train(cfg, log=lambda *_: None, score_val=validation_callback())
        seconds = earlier + time.perf_counter() - t0
        (run_dir / TIME_FILE).write_text(json.dumps({"train_seconds": round(seconds, 3)}) + "\n")
    else:
        seconds = _read_time(run_dir)
    best = run_dir / "best.pt"
    return (best if best.is_file() else last), status, seconds


# ------------------------------------------------------------------------------ sub-bench
def _link(src: Path, dst: Path) -> None:
    """``dst`` -> ``src`` (symlink, a copy where links are not possible); kept if it already
    points there. A shard is hard-linked instead: the verification refuses a shard file
    that is a symbolic link out of its benchmark."""
    src = src.resolve()
    if src.is_file():
        if dst.exists() and not dst.is_symlink() and dst.samefile(src):
            return
        dst.unlink(missing_ok=True)
        dst.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.link(src, dst)
        except OSError:
            shutil.copy2(src, dst)
        return
    if dst.is_symlink() or dst.exists():
        if dst.is_symlink() and Path(os.readlink(dst)) == src:
            return
        if dst.is_dir() and not dst.is_symlink():
            shutil.rmtree(dst)
        else:
            dst.unlink()
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        dst.symlink_to(src, target_is_directory=src.is_dir())
    except OSError:
        (shutil.copytree if src.is_dir() else shutil.copy2)(src, dst)


def make_subbench(bench: Path, k: int, dest: Path) -> tuple[Path, list[str]]:
    """A benchmark at ``dest`` with the first ``k`` usable train clips (manifest order, poor
    fits skipped since the dataset drops them) and every val / test-scenes clip; shards (and
    ``fields/<stem>`` where present) symlinked. The manifest is the source's, filtered, and
    rewritten only when it changes (so its hash, which the runs record, is stable)."""
    from nerflocbench.atomic import write_text_atomic
    from nerflocbench.dataset.layout import BenchLayout
    from nerflocbench.dataset.manifest import read_manifest
    from nerflocbench.hashing import file_sha256

    man = read_manifest(bench)
    by_id = {e["clip_id"]: e for e in man["shards"]}
    usable = [c for c in man["splits"].get("train", []) if c in by_id
              and not by_id[c].get("poor_fit")]
    keep_train = usable[:k]
    keep = set(keep_train)
    shards = [e for e in man["shards"] if e.get("split") != "train" or e["clip_id"] in keep]
    kept_ids = {e["clip_id"] for e in shards}
    sub = dict(man)
    sub["shards"] = shards
    sub["splits"] = {s: ([c for c in ids if c in keep] if s == "train"
                         else [c for c in ids if c in kept_ids])
                     for s, ids in man["splits"].items()}
    if "poor_fits" in man:
        sub["poor_fits"] = [c for c in man["poor_fits"] if c in kept_ids]
    dest.mkdir(parents=True, exist_ok=True)
    src, out = BenchLayout(bench), BenchLayout(dest)
    for e in shards:
        _link(src.entry_path(e), out.entry_path(e))
        field = src.field_dir(e["file"])
        if field.is_dir():
            _link(field, out.field_dir(e["file"]))
    text = json.dumps(sub, indent=2)
    path = out.manifest
    if not path.is_file() or path.read_text() != text:
        write_text_atomic(path, text)
    (dest / "subset.json").write_text(json.dumps(
        {"source": str(bench.resolve()), "source_manifest_sha256":
         file_sha256(src.manifest), "train_clips": keep_train}, indent=2) + "\n")
    return dest, keep_train


def check_subbench(sub: Path, expect_clips: int) -> int:
    """``NeRFLocDataset(sub, "train")`` opens, holds views of exactly the expected clips, and
    the manifest's sizes / checksums match the linked shards. Returns the train views."""
    from nerflocbench.dataset.verify import validate_bench
    from nerflocbench.dataset.torch_dataset import NeRFLocDataset
    from nerflocbench.errors import NerfLocBenchError

    problems = validate_bench(sub, check_shards=False)
    if problems:
        raise NerfLocBenchError(f"sub-benchmark {sub}: " + "; ".join(problems[:3]))
    ds = NeRFLocDataset(sub, "train")
    try:
        clips = {cid for _, cid, _ in ds.items}
        if len(clips) != expect_clips or len(ds) == 0:
            raise NerfLocBenchError(f"sub-benchmark {sub}: train holds {len(clips)} clips "
                                    f"({len(ds)} views), expected {expect_clips}")
        ds[0]  # one item really reads
        return len(ds)
    finally:
        ds.close()


# ------------------------------------------------------------------------------ main
def run(args: argparse.Namespace) -> int:
    import torch

    from nerflocbench.dataset.bench import Bench
    from nerflocbench.evaluation.reference import score_reference
    from nerflocbench.evaluation.scoring import score_checkpoint

    if args.threads:
        torch.set_num_threads(args.threads)
    t_all = time.perf_counter()
    if args.bench is not None:
        bench = Path(args.bench)
    else:
        bench = synth_and_build(args.clips, Path(args.build_out), args.clip_seed, args.device,
                                args.threads)
    opened = Bench.read(bench)  # read once; one-line error for a missing / broken manifest
    out = Path(args.out)
    summary = split_summary(opened)
    print(f"bench {bench}: " + ", ".join(f"{s} {c} clips / {v} views"
                                         for s, (c, v) in summary.items()))
    print(f"methods {','.join(args.methods)}; seeds {','.join(map(str, args.seeds))}; "
          f"{args.epochs} epochs (tiny presets); torch threads {torch.get_num_threads()}; "
          f"runs under {out / 'runs'}")
    if summary["val"][1] == 0:
        print("note: no val views, so no best.pt: every run is scored with last.pt")

    # reference rows (seed-independent)
    ref: dict[tuple[str, str], tuple] = {}
    for kind in REFERENCES:
        for split in SPLITS:
            ref[kind, split] = score_one(lambda k=kind, s=split: score_reference(opened, s, k))

    # the methods
    res: dict[tuple[str, int, str], tuple] = {}
    timing: list[list[str]] = []
    failed = 0
    for method in args.methods:
        for seed in args.seeds:
            run_dir = out / "runs" / method / f"seed{seed}-e{args.epochs}"
            try:
                ckpt, status, t_train = ensure_trained(bench, run_dir, method, seed,
                                                       args.epochs, args.device)
            except Exception as exc:  # noqa: BLE001 - one failed run must not stop the rest
                failed += 1
                print(f"{method} seed {seed}: training failed: {type(exc).__name__}: {exc}")
                timing.append([method, str(seed), "failed", "-", "-", "-"])
                continue
            t_score = 0.0
            for split in SPLITS:
                res[method, seed, split] = score_one(
                    lambda s=split: score_checkpoint(ckpt, opened, s, "ranked", device="cpu"))
                t_score += res[method, seed, split][2]
            print(f"{method} seed {seed}: {status}, {ckpt.name}, train {t_train:.1f} s, "
                  f"score {t_score:.1f} s")
            timing.append([method, str(seed), status, ckpt.name, f"{t_train:.1f}",
                           f"{t_score:.1f}"])

    print()
    print(f"== generalisation: ranked protocol, percent; methods: mean ± std [min-max] over "
          f"seeds {','.join(map(str, args.seeds))} ({args.epochs} epochs) ==")
    rows = []
    for method in args.methods:
        for split in SPLITS:
            got = [res[method, s, split] for s in args.seeds if (method, s, split) in res]
            figs = [g[0] for g in got if g[0] is not None]
            if not figs:
                why = next((g[1] for g in got if g[1]), "no run") if got else "no run"
                rows.append([method, split, "n/a", "n/a", "n/a", "0", why])
                continue
            rows.append([method, split, fmt_stats([f["map10"] for f in figs]),
                         fmt_stats([f["map50"] for f in figs]),
                         fmt_stats([f["avg"] for f in figs]), str(len(figs)),
                         str(figs[0]["num_views"])])
    for kind in REFERENCES:
        for split in SPLITS:
            fig, why, _ = ref[kind, split]
            if fig is None:
                rows.append([kind, split, "n/a", "n/a", "n/a", "-", why])
            else:
                rows.append([kind, split, fmt_pct(fig["map10"]), fmt_pct(fig["map50"]),
                             fmt_pct(fig["avg"]), "-", str(fig["num_views"])])
    print_table(["method", "split", "mAP@0.1", "mAP@0.5", "Average", "seeds", "views"], rows)

    # the gap, on the means (Average): train - test-views, train - test-scenes
    gap_rows = []
    for method in args.methods:
        means = {}
        for split in SPLITS:
            v = [res[method, s, split][0]["avg"] for s in args.seeds
                 if (method, s, split) in res and res[method, s, split][0] is not None
                 and res[method, s, split][0]["avg"] is not None]
            means[split] = float(np.mean(v)) if v else None
        d = lambda a, b: ("n/a" if means[a] is None or means[b] is None  # noqa: E731
                          else f"{100 * (means[a] - means[b]):+.1f}")
        gap_rows.append([method, d("train", "test-views"), d("train", "test-scenes"),
                         d("test-views", "test-scenes")])
    print()
    print("== gap of the mean Average, percentage points ==")
    print_table(["method", "train - test-views", "train - test-scenes",
                 "test-views - test-scenes"], gap_rows)

    print()
    print("== wall seconds per run (train: all invocations; score: the three splits, CPU) ==")
    print_table(["method", "seed", "status", "checkpoint", "train s", "score s"], timing)
    print(f"references scored in {sum(v[2] for v in ref.values()):.1f} s")

    if args.curve:
        failed += learning_curve(args, opened, out, res)
    print()
    print(f"total {time.perf_counter() - t_all:.0f} s")
    return 1 if failed else 0


def learning_curve(args, bench, out: Path, res: dict) -> int:
    """The learning curve on sub-benchmarks of ``bench`` (a
    :class:`~nerflocbench.dataset.bench.Bench`); returns the count of failed points."""
    from nerflocbench.dataset.manifest import manifest_hash
    from nerflocbench.evaluation.reference import score_reference
    from nerflocbench.evaluation.scoring import score_checkpoint

    man = bench.manifest
    by_id = {e["clip_id"]: e for e in man["shards"]}
    n_train = len([c for c in man["splits"].get("train", []) if c in by_id
                   and not by_id[c].get("poor_fit")])
    rows, failed = [], 0
    print()
    for k in sorted(set(args.curve)):
        if k > n_train:
            print(f"curve: K={k} skipped, the bench has only {n_train} usable train clips")
            continue
        epochs = (int(math.ceil(args.epochs * n_train / k)) if args.curve_match_steps
                  else args.epochs)
        base = out / "curve" / f"k{k}"
        try:
            sub, ids = make_subbench(bench.root, k, base / "bench")
            views = check_subbench(sub, k)
            run_dir = base / f"nerfloc-seed0-e{epochs}"
            main_run = out / "runs" / "nerfloc" / f"seed0-e{epochs}"
            if (k == n_train and (main_run / "last.pt").is_file()
                    and manifest_hash(sub) == bench.manifest_hash):
                run_dir = main_run  # the same data as the main seed-0 run: reuse it
            ckpt, status, t_train = ensure_trained(sub, run_dir, "nerfloc", 0, epochs,
                                                   args.device)
            if run_dir == main_run:
                status = "main run"
        except Exception as exc:  # noqa: BLE001
            failed += 1
            print(f"curve K={k}: failed: {type(exc).__name__}: {exc}")
            rows.append([str(k), "-", str(epochs), "failed", "", "", "", "", "", "-"])
            continue
        fig, why, t_score = score_one(
            lambda: score_checkpoint(ckpt, sub, "test-scenes", "ranked", device="cpu"))
        pfig, _, _ = score_one(lambda: score_reference(sub, "test-scenes", "prior"))
        print(f"curve K={k} ({', '.join(ids)}): {status}, {ckpt.name}, train {t_train:.1f} s, "
              f"score {t_score:.1f} s")
        g = lambda f, key: "n/a" if f is None else fmt_pct(f[key])  # noqa: E731
        rows.append([str(k), str(views), str(epochs), status, g(fig, "map10"), g(fig, "map50"),
                     g(fig, "avg"), g(pfig, "map10"), g(pfig, "map50"), f"{t_train:.1f}"])
    full = res.get(("nerfloc", 0, "test-scenes"))
    if n_train not in args.curve and full is not None and full[0] is not None:
        pfull = score_one(lambda: score_reference(bench, "test-scenes", "prior"))[0]
        g = lambda f, key: "n/a" if f is None else fmt_pct(f[key])  # noqa: E731
        rows.append([f"{n_train} (full)", "", str(args.epochs), "main run", g(full[0], "map10"),
                     g(full[0], "map50"), g(full[0], "avg"), g(pfull, "map10"),
                     g(pfull, "map50"), ""])
    print()
    print("== learning curve: NeRF-Loc seed 0 on the first K train clips, test-scenes, "
          "ranked, percent ==")
    print_table(["K", "train views", "epochs", "status", "mAP@0.1", "mAP@0.5", "Average",
                 "prior@0.1", "prior@0.5", "train s"], rows)
    return failed


def _leaderboard_rows(demo_dir: Path) -> dict[str, dict]:
    """``{method: row}`` of a demo's ``leaderboard.csv`` (unrefined rows, test-scenes)."""
    import csv
    rows = {}
    with open(demo_dir / "leaderboard.csv", newline="") as f:
        for r in csv.DictReader(f):
            if r["refined"] == "no" and r["split"] == "test-scenes":
                rows.setdefault(r["method"], r)
    return rows


def over_data_seeds(args: argparse.Namespace) -> int:
    """The ``--data-seeds`` mode (see the module docstring)."""
    from nerflocbench.demo import demo_config, run_demo

    out = Path(args.out)
    per_seed = {}
    for s in args.data_seeds:
        folder = out / f"data{s}"
        t0 = time.perf_counter()
        run_demo(folder, demo_config(args.suite, data_seed=s), device=args.device,
                 threads=args.threads, log=lambda line: print(line, flush=True),
                 progress=False)
        per_seed[s] = _leaderboard_rows(folder)
        print(f"data seed {s}: {time.perf_counter() - t0:.0f} s", flush=True)
    ref = _leaderboard_rows(Path(args.reference)) if args.reference else {}
    cols = ("mAP@0.1", "mAP@0.5", "Average")
    methods = sorted({m for rows in per_seed.values() for m in rows})
    print()
    print(f"== test-scenes over data seeds {','.join(map(str, args.data_seeds))} "
          f"(suite {args.suite}, training seed 0), ranked, percent ==")
    header = ["method"] + [f"{c} seed {s}" for s in args.data_seeds for c in cols[:2]] + \
        [f"{c} mean +- std [min-max]" for c in cols]
    if ref:
        header.append("inside the reference's 95 % interval (@0.1, @0.5)")
    rows = []
    for m in methods:
        vals = {c: [float(per_seed[s][m][c]) for s in args.data_seeds if m in per_seed[s]
                    and per_seed[s][m][c] not in ("", None)] for c in cols}
        row = [m] + [fmt_pct(float(per_seed[s][m][c])) if m in per_seed[s] else "-"
                     for s in args.data_seeds for c in cols[:2]]
        row += [fmt_stats(vals[c]) for c in cols]
        if ref:
            r = ref.get(m)
            marks = []
            for s in args.data_seeds:
                if r is None or m not in per_seed[s] or not r.get("mAP@0.1_lo"):
                    marks.append("-")
                    continue
                inside = [float(r[f"{c}_lo"]) <= float(per_seed[s][m][c]) <= float(r[f"{c}_hi"])
                          for c in ("mAP@0.1", "mAP@0.5")]
                marks.append("/".join("yes" if i else "no" for i in inside))
            row.append(", ".join(marks))
        rows.append(row)
    print_table(header, rows)
    return 0


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.data_seeds is not None:
        return over_data_seeds(args)
    from nerflocbench.errors import NerfLocBenchError
    try:
        return run(args)
    except NerfLocBenchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
