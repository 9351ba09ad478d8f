"""The one-command demo: synthetic clips -> benchmark -> trained methods -> leaderboard.

``nerflocbench demo [--out DIR] [--suite easy|hard] [--data-seed S]`` runs, on an embedded
default (procedural clips, tiny presets), every stage a real study runs:

1. ``synth``: clips in the Objectron format under ``DIR/clips/``: the first seeds from
   ``data_seed`` on whose clip ids the split hash puts in train, val and test-scenes until
   each split holds its quota (``split_clips``: 9 train, 4 val, 7 test-scenes clips on the
   easy suite, 27 train on the hard one), so that val can choose and test-scenes is not
   tiny, whatever the data seed;
2. ``build``: their NeRFs and shards under ``DIR/bench/`` (tiny build preset);
3. ``train-model``: NeRF-Loc, the paper's NeRF-Loc design (``nerfloc-paper``) and the
   3DETR-, CDPN- and DETR3D-style baselines (tiny presets, ``epochs`` each), each under
   ``DIR/runs/<method>/``;
4. ``score``: each (its ``best.pt``, the checkpoint of the best ``val`` Average: chosen on
   val) once on ``test-scenes`` (ranked protocol, with 95 % intervals from a bootstrap over
   clips) into the same run folder, and the reference rows ``prior`` (the training split's
   mean box per class, looks at no input), ``gt-snapped`` (the ground truth snapped to the
   sample grid; not a ceiling) and ``geometric`` (a classical occupancy detector, its
   thresholds chosen on val) under ``DIR/runs/<row>/``;
5. ``leaderboard``: ``DIR/leaderboard.csv`` and ``DIR/leaderboard.md``, every row with its
   interval and every learned row with its margin over ``prior``.

Every stage is resumable: rerunning the demo skips what is finished (in a folder holding a
demo of another configuration it stops with an error instead of mixing the two).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable

from .atomic import write_text_atomic
from .errors import NerfLocBenchError
from .presets import PresetTable

if TYPE_CHECKING:
    from .dataset.bench import Bench

DEMO_METHODS = ("nerfloc", "nerfloc-paper", "3detr", "cdpn", "detr3d")
#: The demo's reference rows (:mod:`nerflocbench.evaluation.reference`).
DEMO_REFERENCES = ("prior", "gt-snapped", "geometric")
#: Relative cost of each method's tiny training and scoring in a demo lane, in seconds of one
#: thread as last timed (docs/MEASUREMENTS.md, "Demo lanes", says how): only their order is
#: used. The lanes start the longest first, so that the last lane to finish is a short one
#: and the lanes end close together; a method missing here counts as 0 and starts last.
LANE_SECONDS = {"cdpn": 222.0, "nerfloc": 219.0, "nerfloc-paper": 150.0, "3detr": 127.0,
                "detr3d": 117.0}


#: The demo's classes: every test-scenes class must be seen in training (per-class AP of a
#: class never trained on is 0 by construction), so the clips draw from three.
DEMO_CATEGORIES = ("cereal_box", "cup", "laptop")


@dataclass(frozen=True)
class DemoConfig:
    """The embedded default. Clip seeds from ``data_seed`` on, split by the clip-id hash with
    ``fractions`` (55/20/25), the first to fill ``split_clips`` (9 train, 4 val, 7
    test-scenes; the hard suite 27 train; :func:`demo_clip_seeds`; ``num_clips`` instead
    takes seeds ``data_seed`` .. ``data_seed + num_clips - 1`` as they fall), each holding
    ``objects`` objects (easy suite: all three classes, balanced); ``views`` observation views and ``novel_views`` novel
    poses rendered from its NeRF per clip (tiny build preset: 48 x 36 rays, 32 samples);
    ``epochs`` per method (None: the tiny presets' 200), scored with the best validation
    checkpoint. ``seed`` seeds the build and the trainings."""

    num_clips: int | None = None
    split_clips: tuple[int, int, int] = (9, 4, 7)
    fractions: tuple[float, float, float] = (0.55, 0.20, 0.25)
    data_seed: int = 0
    suite: str = "easy"
    num_frames: int = 30
    width: int = 180
    height: int = 240
    seed: int = 0
    methods: tuple[str, ...] = DEMO_METHODS
    epochs: int | None = 60
    categories: tuple[str, ...] | None = DEMO_CATEGORIES
    views: int | None = 12
    novel_views: int | None = 8
    objects: int | None = 3
    references: tuple[str, ...] = DEMO_REFERENCES
    #: hard suite only: the annotated classes (the others drawn are unannotated distractors)
    #: and the fewest of them a clip holds.
    targets: tuple[str, ...] | None = None
    min_targets: int = 1


#: The suites' configurations, a :class:`~nerflocbench.presets.PresetTable` of
#: :class:`DemoConfig` named by ``suite`` (their other fields as :class:`DemoConfig`'s
#: defaults): easy holds the three demo classes, one of each, in every clip; hard draws 1-6
#: objects of all nine classes per clip (:mod:`nerflocbench.io.synth`'s hard suite: several
#: of a class, lying ones, tables and boxes, walls, coloured lights, partial orbits), of which
#: the three demo classes are the annotated targets (at least two a clip) and the other six
#: unannotated distractors. The hard suite trains on 27 clips for 20 epochs (the optimiser
#: steps of 9 clips for 60), chosen on val among 9, 18, 27 and 36 clips at those steps
#: (``benchmarks/train_clips.py --suite hard``; docs/MEASUREMENTS.md); a larger train split
#: only adds train clips, its val and test-scenes seeds are the easy suite's.
SUITES: PresetTable[DemoConfig] = PresetTable("suite", DemoConfig, {
    "easy": DemoConfig(suite="easy"),
    "hard": DemoConfig(suite="hard", categories=None, objects=None, targets=DEMO_CATEGORIES,
                       min_targets=2, split_clips=(27, 4, 7), epochs=20),
}, name_field="suite")


def demo_config(suite: str = "easy", **overrides) -> DemoConfig:
    """The demo's configuration of ``suite`` (:data:`SUITES`) with ``overrides``
    (:meth:`~nerflocbench.presets.PresetTable.with_overrides`: an unknown suite, field or a
    value of the wrong type is a one-line error)."""
    return SUITES.with_overrides(suite, **overrides)


#: Candidate seeds :func:`demo_clip_seeds` looks through before it gives up.
MAX_SEED_SEARCH = 1000


def demo_clip_seeds(config: DemoConfig) -> list[int]:
    """The clip seeds of a demo, in increasing order: ``data_seed .. data_seed + num_clips -
    1`` with ``num_clips``, else the first seeds from ``data_seed`` on whose clip id
    (``synth_{seed:05d}``) the split hash (``fractions``) puts in a split that still has room
    in ``split_clips`` (train, val, test-scenes), until every split is full."""
    from .dataset.splits import CLIP_SPLITS, split_of_clip
    if config.num_clips is not None:
        return list(range(config.data_seed, config.data_seed + config.num_clips))
    room = dict(zip(CLIP_SPLITS, config.split_clips))
    seeds = []
    for seed in range(config.data_seed, config.data_seed + MAX_SEED_SEARCH):
        split = split_of_clip(_clip_name(seed), config.fractions)
        if room[split] > 0:
            room[split] -= 1
            seeds.append(seed)
        if not any(room.values()):
            return seeds
    raise NerfLocBenchError(f"no {config.split_clips} clips of fractions {config.fractions} "
                            f"among {MAX_SEED_SEARCH} seeds from {config.data_seed}")


def prepare_demo(out_dir: str | os.PathLike, config: DemoConfig, *, device: str = "auto",
                 threads: int = 1, lanes: int = 1, log: Callable[[str], None] = print,
                 progress: bool = True, stamp: Callable[[], str] = lambda: "",
                 reuse: str | os.PathLike | None = None) -> Bench:
    """Steps 1 and 2 of the demo: record ``config`` in ``out_dir/demo_config.json`` (refusing a
    folder of another configuration), generate the clips under ``out_dir/clips`` and build
    them into ``out_dir/bench`` (both resumable: what is on disk is skipped). Returns the
    opened and verified :class:`~.dataset.bench.Bench`. ``threads`` per process, ``lanes``
    processes (the shards depend on ``threads`` only).

    ``reuse``: another demo folder to start from (:func:`reuse_demo_inputs`): the clips and
    shards of this demo's seeds that it holds are linked in before the missing ones are made."""
    from .dataset.bench import Bench
    from .dataset.build import build
    from .dataset.layout import BenchLayout

    out = Path(out_dir)
    bench = BenchLayout(out / "bench")
    _check_config(out, config)
    if reuse is not None:
        reused = reuse_demo_inputs(reuse, out, config)
        log(f"{stamp()} reused {reused} clip(s) and their shards from {reuse}")
    log(f"{stamp()} 1/5 synthetic clips -> {out / 'clips'}")
    clips = _synth_resumable(out / "clips", config, progress, lanes)

    log(f"{stamp()} 2/5 build (NeRF fits and shards) -> {bench.root}")
    result = build([str(c) for c in clips], bench.root, preset="tiny", seed=config.seed,
                   device=device, threads=threads, progress=progress, views=config.views,
                   novel_views=config.novel_views, workers=max(1, lanes),
                   fractions=tuple(config.fractions))
    if result["failed"]:
        raise NerfLocBenchError(f"demo build failed for {', '.join(result['failed'])}")
    # the one read and verification of the built bench, before any method reads it
    return Bench.open(bench.root)


def run_demo(out_dir: str | os.PathLike = "demo_out", config: DemoConfig = DemoConfig(), *,
             device: str = "auto", threads: int | None = None, lanes: int | None = None,
             log: Callable[[str], None] = print, progress: bool = True) -> dict:
    """Run the demo; returns ``{"leaderboard": csv path, "table": markdown text, ...}``.

    ``threads``: torch threads per process (None: :mod:`nerflocbench.threads`' default);
    ``lanes``: processes that build clips and train methods side by side (None: the usable
    CPUs divided by ``threads``; 1 runs everything in this process). No result depends on
    the lanes, only on ``threads`` (torch's sums are split by thread)."""
    import torch

    from .dataset.layout import BenchLayout
    from .evaluation.leaderboard import export_leaderboard
    from .evaluation.scoring import save_result
    from .threads import resolve_threads, usable_cpus

    threads = resolve_threads(threads)[0]
    torch.set_num_threads(threads)
    if lanes is None:
        lanes = max(1, usable_cpus() // threads)
    out = Path(out_dir)
    bench = BenchLayout(out / "bench")
    t0 = time.perf_counter()
    stamp = lambda: f"[{time.perf_counter() - t0:6.0f} s]"  # noqa: E731

    # the opened Bench is handed to every training, score and reference row (a lane's
    # process gets a copy: nothing read again there)
    opened = prepare_demo(out, config, device=device, threads=threads, lanes=lanes, log=log,
                          progress=progress, stamp=stamp)

    runs = out / "runs"
    jobs = [dict(bench=opened, run_dir=str(runs / m), method=m, seed=config.seed,
                 device=device, epochs=config.epochs, threads=threads) for m in config.methods]
    if lanes <= 1 or len(jobs) <= 1:
        for i, job in enumerate(jobs):
            log(f"{stamp()} 3/5 train and score {job['method']} ({i + 1}/{len(jobs)}) -> "
                f"{job['run_dir']}")
            _train_and_score(**job, progress=progress)
    else:
        # one process per lane, each with ``threads`` threads: the cores are used without
        # more threads than cores per process (results depend on the thread count only)
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed
        log(f"{stamp()} 3/5 train and score {', '.join(config.methods)} in {lanes} processes "
            f"of {threads} thread(s) -> {runs}/<method>")
        longest_first = sorted(jobs, key=lambda j: -LANE_SECONDS.get(j["method"], 0.0))
        with ProcessPoolExecutor(max_workers=min(lanes, len(jobs)),
                                 mp_context=mp.get_context("spawn")) as pool:
            futures = {pool.submit(_train_and_score, **job, progress=False): job["method"]
                       for job in longest_first}
            for fut in as_completed(futures):
                fut.result()
                log(f"{stamp()} 4/5 {futures[fut]} trained and scored on test-scenes")
    from .evaluation.reference import score_reference
    for kind in config.references:
        log(f"{stamp()} 4/5 score the {kind} reference on test-scenes")
        save_result(score_reference(opened, "test-scenes", kind), runs / kind)

    log(f"{stamp()} 5/5 leaderboard -> {out / 'leaderboard.csv'}")
    export_leaderboard(runs, "csv", out / "leaderboard.csv")
    table, _ = export_leaderboard(runs, "md", out / "leaderboard.md")
    log(table)
    log(f"{stamp()} done. leaderboard: {out / 'leaderboard.csv'}; shards: "
        f"{bench.shards_dir}; runs: {runs}/<method>/ (last.pt, best.pt, "
        f"predictions.json, metrics.json, plots)")
    return {"leaderboard": str(out / "leaderboard.csv"), "table": table,
            "bench": str(bench.root), "runs": str(runs),
            "seconds": time.perf_counter() - t0}


def _train_and_score(bench, run_dir: str, method: str, seed: int, device: str,
                     epochs: int | None, threads: int | None, progress: bool = False) -> str:
    """Train ``method`` on ``bench`` (an opened :class:`~.dataset.bench.Bench`, or its folder)
    into ``run_dir`` (resuming an unfinished run, skipping a finished one) and score its best
    validation checkpoint on test-scenes (ranked) into the same folder. Runs in the demo's
    process or in one of its lanes (a worker process)."""
    import torch

    from .evaluation.scoring import save_result, score_checkpoint
    from .evaluation.validation import validation_callback
    from .training.checkpoint import Checkpoint, config_differences
    from .training.config import TrainConfig
    from .training.trainer import train
    if threads:
        torch.set_num_threads(int(threads))
    run = Path(run_dir)
    ckpt = run / "last.pt"
    # an earlier last.pt is read once: for the finished check, the resume and the score
    loaded = Checkpoint.load(ckpt) if ckpt.is_file() else None
    cfg = TrainConfig(bench=bench, out=run_dir, method=method, preset="tiny", seed=seed,
                      device=device, epochs=epochs, resume=ckpt.is_file(), progress=progress)
    if loaded is not None and _finished(loaded):
        # a finished run is reused only if it is the run this toolkit would train now (one
        # left by an older version with other preset options would enter the leaderboard)
        differ = config_differences(loaded.config, cfg)
        if differ:
            raise NerfLocBenchError(f"{ckpt}: a finished run of another configuration than "
                                    f"this demo's: {differ}; remove {run} to train it anew, "
                                    f"or choose another --out")
    else:
        was = loaded
        train(cfg, log=lambda s: None,
              score_val=validation_callback(),
              open_checkpoint=lambda p: was if was is not None and Path(p) == ckpt
              else Checkpoint.load(p))
        loaded = None   # last.pt written anew
    best = run / "best.pt"
    chosen = best if best.is_file() else ckpt
    scored = loaded if chosen == ckpt and loaded is not None else chosen
    save_result(score_checkpoint(scored, bench, "test-scenes", "ranked", device=device), run)
    return str(chosen)


#: The :class:`DemoConfig` fields in which a demo may differ from one whose clips and shards
#: it reuses (:func:`reuse_demo_inputs`): which seeds it draws and what it trains on them;
#: every other field changes what a clip or a shard of a seed holds.
REUSABLE_DIFFERENCES = ("num_clips", "split_clips", "data_seed", "epochs", "methods",
                        "references")


def reuse_demo_inputs(source: str | os.PathLike, out: str | os.PathLike,
                      config: DemoConfig) -> int:
    """Link (hard links; copies where the file system refuses them) into demo folder ``out``
    the clips of ``config``'s seeds that demo folder ``source`` holds, with their shards and
    fitted fields, where ``out`` lacks them. A clip and its shard depend on the clip's seed,
    the fields outside :data:`REUSABLE_DIFFERENCES` and the build's torch threads, so a reused
    one is the file a fresh run with the source's threads would write (the build still
    refuses a shard of another build configuration). ``source`` must hold a demo whose
    configuration differs from ``config`` in :data:`REUSABLE_DIFFERENCES` alone, else a
    one-line :class:`NerfLocBenchError`. The manifest is not copied: the build writes
    ``out``'s own. Returns the number of clips taken."""
    import json
    import shutil

    src, out = Path(source), Path(out)
    path = src / "demo_config.json"
    if not path.is_file():
        raise NerfLocBenchError(f"{src} holds no demo (no demo_config.json) to reuse")
    differ = _config_diff(json.loads(path.read_text()), _config_doc(config),
                          ignore=REUSABLE_DIFFERENCES)
    if differ:
        raise NerfLocBenchError(f"{src}: its clips are not this demo's ({differ})")

    def link(a: Path, b: Path) -> None:
        try:
            os.link(a, b)
        except OSError:
            shutil.copy2(a, b)

    from .dataset.layout import BenchLayout
    have_bench, out_bench = BenchLayout(src / "bench"), BenchLayout(out / "bench")
    taken = 0
    for seed in demo_clip_seeds(config):
        name = _clip_name(seed)
        clip, dst = src / "clips" / name, out / "clips" / name
        if not _complete_clip(clip) or dst.exists():
            continue                  # (an unfinished source clip is made anew, not linked)
        shutil.copytree(clip, dst, copy_function=link)
        taken += 1
        shard = have_bench.shard_path(name)
        if not shard.is_file() or out_bench.shard_path(name).exists():
            continue
        out_bench.shard_path(name).parent.mkdir(parents=True, exist_ok=True)
        if have_bench.field_dir(shard).is_dir():
            shutil.copytree(have_bench.field_dir(shard), out_bench.field_dir(shard),
                            copy_function=link, dirs_exist_ok=True)
        link(shard, out_bench.shard_path(name))
    return taken


def _check_config(out: Path, config: DemoConfig) -> None:
    """Record the configuration in ``out/demo_config.json``; refuse a folder that holds a demo
    of another one (its clips, shards and runs would be reused as if they matched)."""
    import json
    doc = _config_doc(config)
    path = out / "demo_config.json"
    if path.is_file():
        old = json.loads(path.read_text())
        if old != doc:
            diff = _config_diff(old, doc)
            raise NerfLocBenchError(f"{out} holds a demo run with another configuration ({diff});"
                                    f" choose another --out or remove it")
        return
    if out.is_dir() and any(out.iterdir()):
        raise NerfLocBenchError(f"{out} is not empty and holds no demo_config.json; choose "
                                f"another --out")
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, json.dumps(doc, indent=2) + "\n")


def _config_doc(config: DemoConfig) -> dict:
    """A configuration as the JSON dict ``demo_config.json`` holds (tuples as lists)."""
    import json
    from dataclasses import asdict
    return json.loads(json.dumps(asdict(config)))


def _config_diff(old: dict, new: dict, ignore: tuple[str, ...] = ()) -> str:
    """``"key: old -> new, ..."`` for every key (but ``ignore``) whose value differs between
    two configuration dicts; empty when none does."""
    return ", ".join(f"{k}: {old.get(k)!r} -> {new.get(k)!r}"
                     for k in sorted(set(old) | set(new))
                     if k not in ignore and old.get(k) != new.get(k))


def _clip_name(seed: int) -> str:
    """The folder name and clip id of a demo clip seed."""
    return f"synth_{seed:05d}"


def _synth_resumable(root: Path, config: DemoConfig, progress: bool, lanes: int = 1
                     ) -> list[Path]:
    """Generate the demo clips, skipping the ones already on disk (complete folders), in
    ``lanes`` processes (each clip depends on its seed only: the same files either way)."""
    seeds = demo_clip_seeds(config)
    folders = [root / _clip_name(seed) for seed in seeds]
    missing = [seed for seed, folder in zip(seeds, folders) if not _complete_clip(folder)]
    if lanes > 1 and len(missing) > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor
        with ProcessPoolExecutor(max_workers=min(lanes, len(missing)),
                                 mp_context=mp.get_context("spawn")) as pool:
            for fut in [pool.submit(_synth_one, root, seed, config, False) for seed in missing]:
                fut.result()
    else:
        for seed in missing:
            _synth_one(root, seed, config, progress)
    return folders


def _complete_clip(folder: Path) -> bool:
    """Whether a synthetic clip folder holds every file of a clip."""
    return all((folder / f).is_file() for f in ("video.MOV", "geometry.pbdata",
                                                "annotation.pbdata"))


def _synth_one(root: Path, seed: int, config: DemoConfig, progress: bool) -> None:
    from .io.synth import generate_clips
    suite = {} if config.suite == "easy" else {          # easy: the call as before
        "suite": config.suite, "targets": config.targets, "min_targets": config.min_targets}
    generate_clips(root, num_clips=1, seed=seed, num_frames=config.num_frames,
                   width=config.width, height=config.height, progress=progress, **suite,
                   category_pool=config.categories, num_objects=config.objects)


def _finished(ckpt) -> bool:
    """Whether a checkpoint (a loaded :class:`~.training.checkpoint.Checkpoint`) reached its
    configured last epoch."""
    return ckpt.epoch >= int(ckpt.config["train"]["epochs"])
