"""The ``nerflocbench`` command line: click commands only, each a thin layer over the Python API.

Errors a user can cause print one line: usage errors exit 2 (click), runtime failures exit 1,
``build --keep-going`` with clips that failed exits 3, Ctrl-C prints "interrupted" and exits
130. ``nerflocbench --debug COMMAND ...`` prints the traceback instead of the one line.

One dialect: every command that runs torch takes :func:`device_option` and
:func:`threads_option`; every output folder gets the ``config.json`` it was made with
(:func:`write_config`).
"""

from __future__ import annotations

import json
import sys
import traceback
import warnings
from contextlib import nullcontext
from pathlib import Path

import click

from . import __version__
from .devices import DEVICE_CHOICES as DEVICES  # the choices of every command's --device
from .errors import NerfLocBenchError, one_line
from .locking import FolderLock
from .reporting import one_line_warnings, processing, unexpected_line


def _cli_hints() -> dict[str, dict]:
    """Hints of the Python API's messages -> what the command line says instead, per command
    (``None``: every other command; an empty text drops the hint). The API's messages keep
    naming its arguments; a user of the command line is told its options."""
    from .io.objectron import NO_VIDEO_HINT
    return {NO_VIDEO_HINT: {"inspect": " (inspect --no-video reads the annotation and "
                                       "geometry alone)",
                            None: ""}}


def cli_message(text: str, command: str | None = None) -> str:
    """``text`` (an error or failure line of the API) as the command line says it: the API's
    hints replaced by ``command``'s options (:func:`_cli_hints`); a multi-line message (a
    DataLoader worker's wrapped error: "Caught X in DataLoader worker ... Original
    Traceback ...") cut to the original error's own line."""
    lines = [line.strip() for line in str(text).splitlines() if line.strip()]
    if len(lines) > 1 and lines[0].startswith("Caught ") and "Original Traceback" in text:
        last = lines[-1]
        text = last.split(": ", 1)[1] if last.split(": ", 1)[0].endswith("Error") and \
            ": " in last else last
    elif lines:
        text = lines[0] if len(lines) == 1 else " ".join(lines)
    for api, per_command in _cli_hints().items():
        if api in text:
            text = text.replace(api, per_command.get(command, per_command[None]))
    return text


def _command_name(ctx: click.Context) -> str:
    """The command's names below the root (``score``, ``leaderboard-export``): its program
    name depends on how it was started."""
    names, c = [], ctx
    while c.parent is not None:
        names.append(c.info_name)
        c = c.parent
    return "-".join(reversed(names)) or ctx.info_name


class _Command(click.Command):
    """A command whose failures nobody foresaw still name its input: the block runs in
    :func:`~nerflocbench.reporting.processing` of the path arguments and options it reads
    (click paths that must exist), so the one error line names them and the command."""

    def invoke(self, ctx):
        inputs = []
        for param in self.params:
            if isinstance(param.type, click.Path) and param.type.exists:
                value = ctx.params.get(param.name)
                values = value if isinstance(value, (tuple, list)) else [value]
                inputs += [str(v) for v in values if v is not None]
        block = (processing(", ".join(inputs), _command_name(ctx)) if inputs else
                 nullcontext())
        with block:
            return super().invoke(ctx)


class _Group(click.Group):
    """A click group that turns every error of a command into one line and exit status 1
    (Ctrl-C: "interrupted", exit status 130); with the root's ``--debug``, the traceback.
    While a command runs, warnings print as one line each
    (:func:`~nerflocbench.reporting.one_line_warnings`)."""

    command_class = _Command

    def invoke(self, ctx):
        try:
            with one_line_warnings():
                return super().invoke(ctx)
        except (click.ClickException, click.exceptions.Exit, click.exceptions.Abort):
            raise
        except KeyboardInterrupt:
            if ctx.find_root().params.get("debug"):
                traceback.print_exc()
            click.echo("interrupted", err=True)
            raise click.exceptions.Exit(130) from None
        except Exception as exc:  # noqa: BLE001 - every failure a user can cause is one line
            if ctx.find_root().params.get("debug"):
                traceback.print_exc()
                raise click.exceptions.Exit(1) from None
            command = ctx.invoked_subcommand
            if isinstance(exc, NerfLocBenchError):
                raise click.ClickException(cli_message(str(exc), command)) from None
            raise click.ClickException(f"{cli_message(unexpected_line(exc), command)} "
                                       f"(nerflocbench --debug ... shows the traceback)") from None


def _load_checkpoint(checkpoint: Path):
    """The :class:`~nerflocbench.training.checkpoint.Checkpoint` at ``checkpoint`` (the file
    read once) with its network built; anything wrong with the file (empty, truncated, not a
    checkpoint, a foreign pickle refused by ``weights_only``, weights that do not fit) becomes
    one :class:`NerfLocBenchError` naming it."""
    from .training.checkpoint import Checkpoint
    try:
        with warnings.catch_warnings():  # torch warns (two lines) about foreign pickles
            warnings.simplefilter("ignore")
            ckpt = Checkpoint.load(checkpoint)
            ckpt.network   # built here, so that a misfit is this one line too
            return ckpt
    except NerfLocBenchError:
        raise
    except Exception as exc:  # noqa: BLE001 - whatever the bytes are, one line naming the file
        if isinstance(exc, EOFError):
            reason = "empty file" if checkpoint.stat().st_size == 0 else "truncated file"
        else:
            reason = one_line(exc, limit=160)
        raise NerfLocBenchError(f"{checkpoint}: not a nerflocbench checkpoint ({reason})") \
            from exc


def _threads(threads: int | None, workers: int = 1) -> int:
    """Apply the thread policy (``--threads``, else ``OMP_NUM_THREADS``, else the default of
    :mod:`nerflocbench.threads`); returns the count."""
    from .threads import apply_threads
    return apply_threads(threads, workers=workers)


def device_option(f):
    """The one ``--device`` option of every command that runs torch."""
    return click.option("--device", type=click.Choice(DEVICES), default="auto",
                        show_default=True,
                        help="Torch device: auto (CUDA when available, else CPU), cpu or "
                             "cuda.")(f)


def threads_option(f):
    """The one ``--threads`` option of every command that runs torch."""
    return click.option("--threads", type=click.IntRange(min=1), default=None,
                        help="torch CPU threads per process (default: OMP_NUM_THREADS, else "
                             "half the CPUs this process may use, divided among its worker "
                             "processes, at most 8; nerflocbench.threads).")(f)


#: The file every output folder holds: the command and options it was made with.
CONFIG_NAME = "config.json"
#: The NeRF fit presets (nerflocbench.nerf.presets.PRESETS; named here so that the CLI loads
#: without torch; a test keeps the two the same).
FIT_PRESET_NAMES = ["tiny", "default", "refine"]


def write_config(folder: Path, ctx: click.Context, **resolved) -> Path:
    """Record in ``folder`` the command and options that made it: ``config.json``
    (``{"format": "nerflocbench-config", "command", "toolkit_version", "options"}``; the
    options as given, with ``resolved`` values such as the thread count actually used).

    A folder whose ``config.json`` another writer made (the trainer's in a run folder that
    ``score --out`` reuses, another command's) keeps it, and this command's goes to
    ``config.<command>.json`` beside it."""
    from .atomic import write_json_atomic
    from .jsonsafe import to_jsonable
    command = _command_name(ctx)
    doc = {"format": "nerflocbench-config", "command": command, "toolkit_version": __version__,
           "options": to_jsonable({**ctx.params, **resolved}, fallback=str)}
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / CONFIG_NAME
    if path.exists():
        try:
            old = json.loads(path.read_text())
        except (OSError, ValueError):
            old = None
        if not (isinstance(old, dict) and old.get("format") == doc["format"]
                and old.get("command") == command):
            path = folder / f"config.{command}.json"
    return write_json_atomic(path, doc, indent=2)


def _parse_rgb(value: str) -> tuple[int, int, int]:
    """``"R,G,B"`` (0..255 integers) -> a tuple; a bad value is one line."""
    try:
        rgb = tuple(int(v) for v in value.split(","))
    except ValueError:
        rgb = ()
    if len(rgb) != 3 or not all(0 <= v <= 255 for v in rgb):
        raise click.BadParameter(f"expected white, black or R,G,B with 0..255 integers, got "
                                 f"{value!r}", param_hint="--background")
    return rgb


def _parse_size(value: str) -> tuple[int, int]:
    try:
        w, h = value.lower().split("x")
        w, h = int(w), int(h)
    except ValueError:
        raise click.BadParameter(f"expected WIDTHxHEIGHT such as 360x480, got {value!r}")
    if w <= 0 or h <= 0:
        raise click.BadParameter(f"sizes must be positive, got {value!r}")
    return w, h


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="nerflocbench")
@click.option("--debug", is_flag=True,
              help="On an error, print the full traceback instead of one line.")
def main(debug: bool) -> None:
    """NeRFLocBench: build, train and score 3D object localization inside NeRFs."""
    from .threads import env_threads
    env_threads()  # an invalid OMP_NUM_THREADS: one line, before torch is imported


@main.command()
@click.argument("out", type=click.Path(file_okay=False, path_type=Path))
@click.option("--clips", "num_clips", type=click.IntRange(min=1), default=1, show_default=True,
              help="Number of clips to write.")
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed (clip i uses seed+i).")
@click.option("--frames", type=click.IntRange(min=2), default=90, show_default=True,
              help="Frames per clip.")
@click.option("--size", default="360x480", show_default=True,
              help="Portrait frame size WIDTHxHEIGHT.")
@click.option("--categories", default=None, metavar="A,B,...",
              help="Draw the objects' categories from these only (default: all nine).")
@click.option("--objects", "num_objects", type=click.IntRange(min=1, max=6), default=None,
              help="Objects per clip: easy 1-3 distinct (default 1 to 3 at random), hard 1-6 "
                   "(repeats possible; default 1 to 6 at random).")
@click.option("--suite", type=click.Choice(["easy", "hard"]), default="easy", show_default=True,
              help="easy: objects upright on the floor, one light (the demo's); hard: lying "
                   "objects, tables and boxes, near walls, coloured lights, partial orbits.")
@click.option("--targets", default=None, metavar="A,B,...",
              help="Hard suite: annotate only objects of these classes; objects of the other "
                   "classes drawn (--categories) are rendered as unannotated distractors "
                   "(default: annotate every object).")
@click.option("--min-targets", "min_targets", type=click.IntRange(min=1, max=6), default=1,
              show_default=True, help="With --targets: at least this many target objects in "
                                      "every clip.")
def synth(out: Path, num_clips: int, seed: int, frames: int, size: str,
          categories: str | None, num_objects: int | None, suite: str,
          targets: str | None, min_targets: int) -> None:
    """Write synthetic clips in the exact Objectron format to OUT/<clip>/."""
    from .io.synth import check_category_pool, check_targets, generate_clips
    if suite == "easy" and num_objects is not None and num_objects > 3:
        raise click.BadParameter(f"{num_objects} is more than the easy suite's 3 (the hard "
                                 f"suite holds up to 6)", param_hint="--objects")
    if suite == "easy" and targets is not None:
        raise click.BadParameter("needs --suite hard (the easy suite annotates every object)",
                                 param_hint="--targets")
    if targets is None and min_targets != 1:
        raise click.BadParameter("needs --targets (without it every object is annotated)",
                                 param_hint="--min-targets")
    width, height = _parse_size(size)
    pool = None
    if categories is not None:
        try:
            pool = check_category_pool(c.strip() for c in categories.split(",") if c.strip())
        except ValueError as exc:
            raise click.BadParameter(str(exc), param_hint="--categories")
    target_list = None
    if targets is not None:
        try:
            target_list = check_targets([c.strip() for c in targets.split(",") if c.strip()],
                                        pool, min_targets, num_objects)
        except ValueError as exc:
            raise click.BadParameter(str(exc), param_hint="--targets")
    paths = generate_clips(out, num_clips=num_clips, seed=seed, num_frames=frames,
                           width=width, height=height, progress=True, category_pool=pool,
                           num_objects=num_objects, suite=suite, targets=target_list,
                           min_targets=min_targets)
    for p in paths:
        click.echo(str(p))


@main.command()
@click.argument("clips", nargs=-1, required=True)
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Folder for shards/, fields/ and manifest.json.")
@click.option("--preset", type=click.Choice(["tiny", "default"]), default="default",
              show_default=True)
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True,
              help="Local worker processes (one clip each).")
@click.option("--keep-going", is_flag=True,
              help="Record failed clips in build_failures.json and go on (exit 3 if any failed).")
@click.option("--input-format", type=click.Choice(["auto", "objectron", "nerfstudio"]),
              default="auto", show_default=True)
@click.option("--clip-id", "clip_ids", multiple=True,
              help="Clip id in the public Objectron layout under the single CLIPS root (repeatable).")
@click.option("--index", "index_file", type=click.Path(exists=True, dir_okay=False),
              help="File of clip ids (one per line) under the single CLIPS root.")
@click.option("--splits", default="70/10/20", show_default=True,
              help="train/val/test-scenes fractions for the clip-id hash.")
@click.option("--min-psnr", type=float, default=None,
              help="Mark clips whose NeRF held-out PSNR is below this (dB) as poor fits.")
@click.option("--seed", type=int, default=0, show_default=True)
@device_option
@threads_option
@click.option("--executor", type=click.Choice(["local", "ray"]), default="local", show_default=True,
              help="local processes, or one task per clip on a Ray cluster (RAY_ADDRESS, else local).")
@click.option("--views", type=click.IntRange(min=1), default=None,
              help="Observation views per clip (default: the preset's; tiny 6, default 20).")
@click.option("--nerf-preset", type=click.Choice(FIT_PRESET_NAMES), default=None,
              help="NeRF fit preset (default: the build preset's own).")
@click.option("--novel-views", type=click.IntRange(min=0), default=None,
              help="Novel poses per clip, interpolated between its cameras and rendered from "
                   "its NeRF (default: the preset's; 0).")
@click.option("--time-budget", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Cap each NeRF fit at this many training seconds (default: none, the fit "
                   "preset's fixed iteration count; a budget makes shards depend on the "
                   "machine's speed and is recorded in the manifest).")
@click.option("--like", "like", type=click.Path(exists=True, file_okay=False, path_type=Path),
              default=None, help="Build with exactly the configuration of this built bench "
                                 "(preset, views, sampling, NeRF preset, seed, splits), so that "
                                 "its models can be scored on the new shards.")
@click.pass_context
def build(ctx, clips, out_dir, preset, workers, keep_going, input_format, clip_ids, index_file,
          splits, min_psnr, seed, device, threads, executor, views, nerf_preset, novel_views,
          time_budget, like) -> None:
    """Build NeRFLocBench shards from CLIPS (clip folders, nerfstudio scenes, or a public-layout root)."""
    from .dataset.build import build as run_build
    from .dataset.splits import parse_fractions
    if like is not None:
        src = click.core.ParameterSource.COMMANDLINE
        clash = [f"--{n.replace('_', '-')}" for n in ("preset", "seed", "splits", "min_psnr")
                 if ctx.get_parameter_source(n) == src]
        if clash:
            raise click.UsageError(f"--like takes the whole configuration of {like}; leave "
                                   f"out {', '.join(clash)}")
    try:
        fractions = parse_fractions(splits)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--splits")
    threads = _threads(threads, workers)
    result = run_build(list(clips), out_dir, preset=preset, workers=workers, keep_going=keep_going,
                       input_format=input_format, clip_ids=clip_ids, index_file=index_file,
                       seed=seed, fractions=fractions, min_psnr=min_psnr, device=device,
                       threads=threads, executor=executor, views=views,
                       nerf_preset=nerf_preset, novel_views=novel_views,
                       time_budget=time_budget, like=like)
    click.echo(f"built {result['built']} shard(s); manifest {result['manifest']}")
    write_config(out_dir, ctx, threads=threads)
    if result["failed"]:
        for cid, reason in result["failed"].items():
            click.echo(f"failed: {cid}: {cli_message(reason, 'build')}", err=True)
        from .dataset.layout import BenchLayout
        click.echo(f"{len(result['failed'])} clip(s) failed; see {BenchLayout(out_dir).failures}",
                   err=True)
        sys.exit(3)


@main.command()
@click.argument("path", type=click.Path(exists=True, path_type=Path))
def validate(path: Path) -> None:
    """Check a shard (.h5) or a built benchmark folder (manifest + shards) against the schema."""
    from .dataset.shard_checks import validate_shard
    from .dataset.verify import bench_problems, validate_bench
    import numpy as np
    with np.errstate(all="ignore"):  # NaN / inf values are reported as problems, not warned
        if path.is_dir():
            problems = validate_bench(path)
            problems += [p for p in bench_problems(path, values=False, checksums=False)
                         if p not in problems]
        else:
            problems = validate_shard(path)
    if problems:
        for line in problems:
            click.echo(line, err=True)
        raise click.ClickException(f"{len(problems)} problem(s) in {path}")
    click.echo(f"{path}: valid")


def _bench_summary(bench) -> str:
    """``inspect``'s summary of a built benchmark (a :class:`~.dataset.layout.BenchLayout`);
    a manifest whose structure the summary cannot read is one line naming it: the first
    problem the validator finds in it, else what failed."""
    from .dataset.inspect import bench_summary
    from .dataset.manifest import read_manifest
    from .reporting import reason
    manifest = read_manifest(bench.root)
    try:
        return bench_summary(manifest)
    except (TypeError, KeyError, AttributeError, ValueError, IndexError) as exc:
        from .dataset.verify import bench_problems
        problems = bench_problems(bench.root, values=False, checksums=False)
        raise NerfLocBenchError(problems[0] if problems else
                                f"{bench.manifest}: cannot be summarised ({reason(exc)})") \
            from None


@main.command()
@click.argument("path", type=click.Path(exists=True, path_type=Path))
@click.option("--no-video", is_flag=True, help="Read annotation + geometry only (no video.MOV).")
@click.option("--draw", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Draw the annotated boxes over a few frames into this PNG.")
def inspect(path: Path, no_video: bool, draw: Path | None) -> None:
    """Print a summary of a clip (folder, nerfstudio scene), a shard (.h5) or a benchmark folder."""
    from .dataset.layout import BenchLayout
    bench = BenchLayout(path)
    if path.suffix == ".h5" or bench.is_bench():
        from .dataset.inspect import shard_summary
        if draw is not None:
            raise click.UsageError("--draw applies to clips only")
        click.echo(shard_summary(path) if path.suffix == ".h5" else _bench_summary(bench))
        return
    from .io import read_clip
    from .io.inspect import clip_summary, draw_clip
    clip = read_clip(path, video=not no_video)
    click.echo(clip_summary(clip))
    if draw is not None:
        draw_clip(clip, draw)
        click.echo(f"wrote {draw}")


@main.command()
@click.option("--root", type=click.Path(file_okay=False, path_type=Path), default=Path("objectron"),
              show_default=True, help="Folder to fill in the bucket's layout (videos/, "
                                      "annotations/, v1/index/); read_clip(ROOT, clip_id=...) reads it.")
@click.option("--classes", default=None, metavar="A,B,...",
              help="Download clips listed in these classes' index (bike, book, bottle, camera, "
                   "cereal_box, chair, cup, laptop, shoe).")
@click.option("--split", default=None, metavar="train|test",
              help="The index split read with --classes (default: train).")
@click.option("--limit", type=click.IntRange(min=1), default=None,
              help="At most N clips per class (the index's first); with --ids, the first N ids.")
@click.option("--ids", "ids_file", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              default=None, help="File of clip ids, one per line (e.g. chair/batch-24/33), "
                                 "instead of --classes.")
@click.option("--base-url", default=None,
              help="The bucket's HTTP(S) address (default: https://storage.googleapis.com/objectron).")
@click.option("--workers", type=click.IntRange(min=1), default=4, show_default=True,
              help="Parallel downloads (threads).")
@click.pass_context
def download(ctx, root: Path, classes: str | None, split: str | None, limit: int | None,
             ids_file: Path | None, base_url: str | None, workers: int) -> None:
    """Fetch Objectron clips (video, geometry, annotation) over HTTPS into ROOT (resumable)."""
    from .io.download import download_clips, format_summary
    if classes is None and ids_file is None:
        raise click.UsageError("name the clips: --classes A,B,... (from the index) or --ids FILE")
    if classes is not None and ids_file is not None:
        raise click.UsageError("--classes reads the index, --ids names the clips: give one")
    summary = download_clips(root, classes=classes, split=split, limit=limit, ids=ids_file,
                             base_url=base_url, workers=workers, progress=True)
    click.echo(format_summary(summary))
    write_config(root, ctx)
    if summary["failed"]:
        for cid, reason in summary["failed"].items():
            click.echo(f"failed: {cid}: {reason}", err=True)
        sys.exit(1)


@main.command("train-model")
@click.option("--method", default="nerfloc", show_default=True,
              help="Registered method (nerflocbench.training.METHODS).")
@click.option("--bench", required=True, type=click.Path(exists=True, file_okay=False, path_type=Path),
              help="Built benchmark folder (manifest.json + shards/).")
@click.option("--modality", default=None,
              help="Non-empty subset of X (samples), C (colour), D (depth), joined by '+' "
                   "(default: X for nerfloc, as in the paper; X+C+D for the baselines).")
@click.option("--fusion", type=click.Choice(["attention", "mlp"]), default="attention",
              show_default=True)
@click.option("--streams", type=click.Choice(["both", "fine", "coarse"]), default="both",
              show_default=True)
@click.option("--head", type=click.Choice(["corners", "box"]), default=None,
              help="Box head (default: the preset's; tiny box, default corners, the paper's).")
@click.option("--tokens", type=click.Choice(["auto", "slice", "patch", "spatial"]), default=None,
              help="NeRF-Loc input tokens (default: the preset's; tiny: spatial cells with 3D "
                   "encodings, default: auto = the paper's depth slices with X).")
@click.option("--decoder", type=click.Choice(["queries", "dense"]), default=None,
              help="NeRF-Loc decoder (default: the preset's; queries = the paper's J learned "
                   "queries with Hungarian matching, dense = one box per spatial token, "
                   "assigned by location; tiny: dense).")
@click.option("--crop-refine", type=click.IntRange(min=0), default=None,
              help="The shared second stage of nerfloc, 3detr, detr3d and cdpn (model/crop.py): "
                   "side of the opacity grid read around each likely box, 0 for none "
                   "(default: the preset's; tiny: 8; default: none).")
@click.option("--preset", type=click.Choice(["tiny", "default"]), default="default",
              show_default=True)
@click.option("--out", "out_dir", default=None, type=click.Path(file_okay=False, path_type=Path),
              help="Run folder (default: runs/<method>/); it holds the trainer's config.json.")
@click.option("--resume", is_flag=True, help="Continue from OUT/last.pt.")
@click.option("--seed", type=int, default=0, show_default=True)
@device_option
@click.option("--epochs", type=click.IntRange(min=1), default=None, help="Override the preset's.")
@click.option("--batch-size", type=click.IntRange(min=1), default=None,
              help="Override the preset's (per process).")
@click.option("--stop-after", type=click.IntRange(min=1), default=None,
              help="Stop after this many epochs in this invocation (continue with --resume).")
@click.option("--tensorboard", is_flag=True,
              help="Also write each epoch's losses and validation metrics as TensorBoard "
                   "scalars under OUT/tensorboard/ (pip install 'nerflocbench[tensorboard]').")
@threads_option
def train_model(method, bench, modality, fusion, streams, head, tokens, decoder, crop_refine,
                preset, out_dir, resume, seed, device, epochs, batch_size, stop_after,
                tensorboard, threads) -> None:
    """Train a localization network on a benchmark (under torchrun: one process per GPU)."""
    from .dataset.bench import Bench
    from .dataset.torch_dataset import parse_modality
    from .evaluation.validation import validation_callback
    from .training.config import TrainConfig
    from .training.trainer import train
    try:
        if modality is not None:
            parse_modality(modality)
    except NerfLocBenchError as exc:
        raise click.BadParameter(str(exc), param_hint="--modality")
    out_dir = out_dir if out_dir is not None else Path("runs") / method
    # read and verified once (schema version, checksums, finite ground truth), handed down to
    # the trainer and its datasets; a resume's last.pt is read once, by the trainer under the
    # folder's lock, through _load_checkpoint (a broken last.pt: one line naming it)
    bench = Bench.open(bench, ["train", "val"])
    _threads(threads)
    on_epoch = None
    if tensorboard:  # the scalars are flushed every epoch: a run cut short loses none
        from .training.tensorboard import TENSORBOARD_DIR, tensorboard_scalars
        on_epoch = tensorboard_scalars(out_dir / TENSORBOARD_DIR)
    result = train(TrainConfig(bench=bench, out=str(out_dir), method=method, preset=preset,
                               modality=modality, fusion=fusion, streams=streams, head=head,
                               seed=seed, device=device, epochs=epochs, batch_size=batch_size,
                               resume=resume, stop_after=stop_after,
                               model_overrides={k: v for k, v in (("tokens", tokens),
                                                                  ("decoder", decoder),
                                                                  ("crop_refine", crop_refine))
                                                if v is not None}),
                  log=click.echo, score_val=validation_callback(), on_epoch=on_epoch,
                  open_checkpoint=_load_checkpoint)
    if on_epoch is not None:
        on_epoch.close()
    click.echo(f"checkpoint {result['checkpoint']} (epoch {result['epoch']})")



def _fitted_already(out: Path, preset: str, seed: int) -> bool:
    """Whether the fit folder ``out`` holds a finished fit of ``preset`` and ``seed``; a
    fit of another preset or seed is a one-line error (never overwritten), and so is a
    ``metrics.json`` that cannot be read."""
    if not ((out / "field.pt").is_file() and (out / "metrics.json").is_file()):
        return False
    from .reporting import reason
    try:
        done = json.loads((out / "metrics.json").read_bytes())
    except (OSError, ValueError, RecursionError) as exc:
        raise NerfLocBenchError(f"{out / 'metrics.json'}: not a fit's metrics.json "
                                f"({reason(exc)}); remove {out} or use another --fields-dir") \
            from None
    if not isinstance(done, dict):
        raise NerfLocBenchError(f"{out / 'metrics.json'}: not a fit's metrics.json (a JSON "
                                f"{type(done).__name__}, not an object); remove {out} or use "
                                f"another --fields-dir")
    if done.get("preset") != preset or done.get("seed", seed) != seed:
        raise NerfLocBenchError(
            f"{out} holds a fit of preset {done.get('preset')!r}, seed "
            f"{done.get('seed')!r}, not {preset!r}, seed {seed}: remove it or use "
            f"another --fields-dir")
    return True


@main.command()
@click.argument("clip_paths", metavar="CLIP...", nargs=-1, required=True,
                type=click.Path(exists=True, path_type=Path))
@click.option("--preset", type=click.Choice(FIT_PRESET_NAMES), default="default",
              show_default=True, help="Fitting preset (refine: the sharpest, for "
                                      "score --refine-fields).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Folder for field.pt, metrics.json and heldout.png (one CLIP).")
@click.option("--fields-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Instead of --out: each CLIP's fit goes to DIR/<its shard name>/, the "
                   "layout of BENCH/fields/ that score --refine-fields reads; several CLIPs "
                   "allowed, and a clip already fitted there is skipped.")
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed.")
@device_option
@threads_option
@click.option("--time-budget", type=click.FloatRange(min=0), default=None,
              help="Training seconds (default: the preset's).")
@click.option("--strict", is_flag=True,
              help="nerfstudio scenes: a frame whose image is missing is an error (default: "
                   "skipped, with one warning that counts them).")
@click.option("--background", default=None,
              help="nerfstudio scenes: background under RGBA images, white, black or R,G,B "
                   "(default white).")
@click.pass_context
def fit(ctx, clip_paths: tuple[Path, ...], preset: str, out_dir: Path | None,
        fields_dir: Path | None, seed: int, device: str, threads: int | None,
        time_budget: float | None, strict: bool, background: str | None) -> None:
    """Fit a radiance field to CLIP; write field.pt, metrics.json and heldout.png to --out
    (or each CLIP's to --fields-dir DIR/<its shard name>/)."""
    from .dataset.layout import BenchLayout
    from .io import read_clip
    from .nerf.fit import fit_clip, write_fit_report
    from .nerf.storage import save_field
    if (out_dir is None) == (fields_dir is None):
        raise click.UsageError("give exactly one of --out and --fields-dir")
    if out_dir is not None and len(clip_paths) > 1:
        raise click.UsageError(f"--out takes one CLIP ({len(clip_paths)} given); use "
                               f"--fields-dir for several")
    threads = _threads(threads)
    opts = {}
    if strict:
        opts["strict"] = True
    if background is not None:
        opts["background"] = (background if background in ("white", "black") else
                              _parse_rgb(background))
    # every clip is read, and its folder name checked, before the first fit starts
    clips = [(clip_path, read_clip(clip_path, **opts)) for clip_path in clip_paths]
    if fields_dir is not None:
        from .names import check_clip_names
        check_clip_names([(p, c.clip_id) for p, c in clips], fields_dir, shards=False)
    for clip_path, clip in clips:
        out = out_dir
        if fields_dir is not None:   # where score --refine-fields DIR looks for the clip
            out = BenchLayout(fields_dir).clip_field_path(clip.clip_id, fields_dir).parent
        with FolderLock(out, "fit"):  # one writer per fit folder, from its check to the end
            if fields_dir is not None and _fitted_already(out, preset, seed):
                click.echo(f"{clip.clip_id}: fitted already in {out}, skipped")
                continue
            result = fit_clip(clip, preset, seed=seed, device=device, threads=threads,
                              time_budget=time_budget, progress=True)
            save_field(result, out)
            write_fit_report(result, clip, out)
            write_config(out, ctx, threads=threads)
        m = result.metrics
        click.echo(f"{clip.clip_id}: psnr_heldout {m['psnr_heldout']:.2f} dB, "
                   f"{m['train_seconds']:.1f} s, {m['num_train_frames']} train / "
                   f"{m['num_heldout_frames']} held-out frames")
        click.echo(f"wrote {out / 'field.pt'}, {out / 'metrics.json'}, {out / 'heldout.png'}")


@main.command()
@click.option("--checkpoint", required=True,
              type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="A train-model checkpoint (last.pt).")
@click.option("--clip", "clip_path", required=True, type=click.Path(exists=True, path_type=Path),
              help="The clip folder (Objectron layout or nerfstudio scene).")
@click.option("--bench", "bench_dir", type=click.Path(exists=True, file_okay=False, path_type=Path),
              default=None, help="Benchmark folder: use its fields/<clip>/field.pt.")
@click.option("--field", "field_path", type=click.Path(exists=True, path_type=Path), default=None,
              help="A saved field (field.pt or its folder); wins over --bench.")
@click.option("--out", "out_dir", default="runs/track", show_default=True,
              type=click.Path(file_okay=False, path_type=Path),
              help="Folder for track.json and the overlay.")
@click.option("--every", type=click.IntRange(min=1), default=1, show_default=True,
              help="Track every K-th frame.")
@click.option("--gif/--video", "as_gif", default=True, show_default=True,
              help="Overlay as track.gif (PIL) or track.mp4 (cv2).")
@click.option("--no-overlay", is_flag=True, help="Write track.json only.")
@click.option("--min-score", type=float, default=0.5, show_default=True,
              help="Draw predictions scoring at least this (the best one otherwise).")
@device_option
@threads_option
@click.pass_context
def track(ctx, checkpoint, clip_path, bench_dir, field_path, out_dir, every, as_gif, no_overlay,
          min_score, device, threads) -> None:
    """Run a trained model along CLIP's trajectory through its NeRF; write per-frame boxes."""
    from .devices import resolve_device
    from .evaluation.track import resolve_field, track_clip, write_overlay, write_track
    from .io import read_clip
    ctx.with_resource(FolderLock(out_dir, "track"))  # one writer per folder, until the end
    ckpt = _load_checkpoint(checkpoint)
    model, state = ckpt.network, ckpt.state
    threads = _threads(threads)
    dev = resolve_device(device)
    clip = read_clip(clip_path)
    field = resolve_field(clip, field_path=field_path, bench_dir=bench_dir,
                          log=lambda m: click.echo(m, err=True))
    doc = track_clip(model, state, field, clip, every=every, device=dev, progress=True)
    path = write_track(out_dir / "track.json", doc)
    click.echo(f"wrote {path} ({len(doc['frames'])} frames)")
    if not no_overlay:
        anim = write_overlay(out_dir / ("track.gif" if as_gif else "track.mp4"), doc, clip, field,
                             min_score=min_score)
        click.echo(f"wrote {anim}")
    write_config(out_dir, ctx, threads=threads)


# --------------------------------------------------------------------------------------------
# scoring, leaderboard, ablation (nerflocbench.evaluation)
# --------------------------------------------------------------------------------------------
def _score_splits() -> list[str]:
    """The split names of ``--split``, from their one home (a module without numpy)."""
    from .dataset.splits import SCORING_SPLITS
    return list(SCORING_SPLITS)


class _ProtocolChoice(click.Choice):
    """``--protocol``'s choices, read from :data:`nerflocbench.evaluation.protocols.PROTOCOL_NAMES`
    when a command's options are first shown or parsed (so that the CLI starts without numpy)."""

    def __init__(self) -> None:
        super().__init__(())

    @property
    def choices(self):
        from .evaluation.protocols import PROTOCOL_NAMES
        return PROTOCOL_NAMES

    @choices.setter
    def choices(self, _ignored) -> None:
        pass


_SCORE_SPLITS = _score_splits()


@main.command()
@click.option("--method", default=None,
              help="With --checkpoint, a check only: the method is read from the checkpoint "
                   "and another one is an error; with --predictions, the leaderboard's label. "
                   "Alone (no --checkpoint, no --predictions), 'prior', 'gt-snapped' (formerly "
                   "'oracle') or 'geometric' scores that reference row: per-class mean "
                   "training box / gt snapped to the sample grid (not a ceiling) / a "
                   "classical occupancy detector with thresholds chosen on val "
                   "(nerflocbench.evaluation.reference).")
@click.option("--checkpoint", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              default=None, help="Trained checkpoint (last.pt) to run over the split.")
@click.option("--predictions", "predictions_file",
              type=click.Path(exists=True, dir_okay=False, path_type=Path), default=None,
              help="Score this predictions.json instead of running a model.")
@click.option("--bench", required=True,
              type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--split", type=click.Choice(_SCORE_SPLITS), default="test-scenes",
              show_default=True)
@click.option("--protocol", type=_ProtocolChoice(), default="ranked", show_default=True)
@click.option("--symmetric", is_flag=True,
              help="Also report the symmetric IoU for cup and bottle (its own block).")
@click.option("--refine", is_flag=True,
              help="Also score after test-time refinement against the NeRF density.")
@click.option("--refine-fields", type=click.Path(exists=True, file_okay=False, path_type=Path),
              default=None,
              help="Refine against the fields in this folder (DIR/<clip>/field.pt, the layout "
                   "of BENCH/fields/, e.g. from 'nerflocbench fit CLIP... --preset refine "
                   "--fields-dir DIR') instead of the bench's own; implies --refine.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Output folder (default: score-SPLIT-PROTOCOL beside the checkpoint or "
                   "the predictions file; for a reference row "
                   "BENCH/../reference/KIND/score-SPLIT-PROTOCOL).")
@click.option("--batch-size", type=click.IntRange(min=1), default=8, show_default=True,
              help="Views per forward pass (speed only).")
@device_option
@click.option("--top-k", type=click.IntRange(min=1), default=None,
              help="Boxes kept per view (default: the checkpoint's; all for --predictions).")
@click.option("--no-figures", is_flag=True, help="Skip the PR-curve and qualitative PNGs.")
@click.option("--qualitative", type=click.IntRange(min=0), default=4, show_default=True,
              help="Views drawn in qualitative/.")
@threads_option
@click.pass_context
def score(ctx, method, checkpoint, predictions_file, bench, split, protocol, symmetric, refine,
          refine_fields, out_dir, batch_size, device, top_k, no_figures, qualitative,
          threads) -> None:
    """Score a checkpoint, a predictions.json or a reference row (--method
    prior|gt-snapped|geometric alone) on a benchmark split; print the table."""
    from .dataset.bench import Bench
    from .evaluation.reference import (REFERENCE_ALIASES, REFERENCE_KINDS, REFERENCE_READS,
                                       score_reference)
    from .evaluation.reports import format_table
    from .evaluation.scoring import (check_output_folder, save_result, score_checkpoint,
                                     score_predictions)
    if checkpoint is None and predictions_file is None:
        method = REFERENCE_ALIASES.get(method, method)
    if method in REFERENCE_KINDS:
        if checkpoint is not None or predictions_file is not None:
            raise click.UsageError(f"--method {method} is a reference row computed from the "
                                   f"benchmark; give neither --checkpoint nor --predictions")
    elif (checkpoint is None) == (predictions_file is None):
        raise click.UsageError("give exactly one of --checkpoint and --predictions")
    if method in REFERENCE_KINDS:
        base = bench.resolve().parent / "reference" / method
    else:
        base = (checkpoint if checkpoint is not None else predictions_file).parent
    out_dir = out_dir or base / f"score-{split}-{protocol}"
    check_output_folder(out_dir, {"--predictions": predictions_file})
    ctx.with_resource(FolderLock(out_dir, "score"))  # one writer per folder, until the end
    if checkpoint is not None:
        # read once, a broken checkpoint one line naming it; scoring gets the loaded one
        ckpt = _load_checkpoint(checkpoint)
        from .training.registry import METHODS
        trained = ckpt.config["method"]
        if method is not None and method not in METHODS:
            raise NerfLocBenchError(f"unknown method {method!r}; registered: "
                                    f"{', '.join(sorted(METHODS))}")
        if method is not None and method != trained:
            raise NerfLocBenchError(f"--method {method}: {checkpoint} is a {trained!r} "
                                    f"checkpoint (the method is read from it; leave out "
                                    f"--method or name {trained!r})")
        method = trained
    # what is read is checked first: the prior also reads the train split; the bench is read
    # and verified once here, then handed down (the manifest is not read again)
    bench = Bench.open(bench, [split] + [s for s in REFERENCE_READS.get(method, ()) if s != split])
    threads = _threads(threads)
    refine = refine or refine_fields is not None
    if method in REFERENCE_KINDS:
        if refine_fields is not None:
            raise click.UsageError("--refine-fields refines a method's predictions; the "
                                   "reference rows are refined against the bench's fields")
        result = score_reference(bench, split, method, protocol, symmetric=symmetric,
                                 top_k=top_k, refine=refine)
    elif checkpoint is not None:
        result = score_checkpoint(ckpt, bench, split, protocol, method=method,
                                  batch_size=batch_size, device=device, top_k=top_k,
                                  symmetric=symmetric, refine=refine,
                                  refine_fields=refine_fields)
    else:
        result = score_predictions(predictions_file, bench, split, protocol,
                                   symmetric=symmetric, top_k=top_k, refine=refine,
                                   refine_fields=refine_fields)
        if method:
            result.metrics["method"] = method
    save_result(result, out_dir, figures=not no_figures, num_qualitative=qualitative)
    write_config(out_dir, ctx, threads=threads, method=method, out_dir=out_dir)
    for w in result.metrics.get("warnings", []):
        click.echo(f"warning: {w}", err=True)
    click.echo(format_table(result.metrics))
    click.echo(f"wrote {out_dir}/metrics.json, predictions.json, per_class.csv"
               + ("" if no_figures else ", pr_curves/, qualitative/"))


@main.group(cls=_Group)
def leaderboard() -> None:
    """Tables over scored runs."""


@leaderboard.command("export")
@click.option("--runs", "runs_dir", required=True,
              type=click.Path(exists=True, file_okay=False, path_type=Path),
              help="Folder searched recursively for metrics.json of scored runs.")
@click.option("--format", "fmt", type=click.Choice(["csv", "md"]), default="md",
              show_default=True)
@click.option("--out", "out_file", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="Write here instead of stdout.")
@click.pass_context
def leaderboard_export(ctx, runs_dir, fmt, out_file) -> None:
    """One row per scored run: CSV (fractions) or a Markdown table (percentages)."""
    from .evaluation.leaderboard import export_leaderboard
    if out_file is not None:  # the folder written into: one writer at a time
        ctx.with_resource(FolderLock(out_file.parent, "leaderboard export"))
    text, skipped = export_leaderboard(runs_dir, fmt, out_file)
    if skipped:
        click.echo(f"skipped {len(skipped)} metrics.json not written by `score`: "
                   f"{', '.join(skipped[:5])}" + (" ..." if len(skipped) > 5 else ""), err=True)
    if out_file is None:
        click.echo(text, nl=False)
    else:
        click.echo(f"wrote {out_file}", err=True)


@main.command()
@click.option("--bench", required=True,
              type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--preset", type=click.Choice(["tiny", "default"]), default="default",
              show_default=True)
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              default=Path("runs/ablate"), show_default=True)
@click.option("--split", type=click.Choice(_SCORE_SPLITS), default="test-scenes",
              show_default=True)
@click.option("--protocol", type=_ProtocolChoice(), default="ranked", show_default=True)
@click.option("--epochs", type=click.IntRange(min=1), default=None,
              help="Override the preset's.")
@click.option("--batch-size", type=click.IntRange(min=1), default=None,
              help="Training batch size (default: the preset's).")
@click.option("--seed", type=int, default=0, show_default=True)
@device_option
@click.option("--figures", is_flag=True, help="Also write PR curves and qualitative PNGs.")
@threads_option
@click.pass_context
def ablate(ctx, bench, preset, out_dir, split, protocol, epochs, batch_size, seed, device,
           figures, threads) -> None:
    """Train and score the modality, fusion, stream and baseline ablations (resumable)."""
    from .apps.ablate import run_ablation
    ctx.with_resource(FolderLock(out_dir, "ablate"))  # one writer per folder, until the end
    threads = _threads(threads)
    res = run_ablation(bench, preset, out_dir, split, protocol, epochs=epochs,
                       batch_size=batch_size, seed=seed, device=device, figures=figures,
                       log=click.echo)
    click.echo(res["table"], nl=False)
    click.echo(f"wrote {res['paths']['md']}, {res['paths']['csv']}")
    write_config(out_dir, ctx, threads=threads)
    if res["failed"]:
        raise click.ClickException(f"{len(res['failed'])} run(s) failed: "
                                   f"{', '.join(res['failed'])}")


@main.command()
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              default=Path("demo_out"), show_default=True, help="Folder for everything the demo writes.")
@click.option("--clips", "num_clips", type=click.IntRange(min=3), default=None,
              help="Synthetic clips to generate, seeds DATA_SEED..DATA_SEED+N-1, split as "
                   "their ids fall (default: the first seeds that give 9 train (hard "
                   "suite: 27), 4 val and 7 test-scenes clips).")
@click.option("--suite", type=click.Choice(["easy", "hard"]), default="easy", show_default=True,
              help="Synthetic scene suite (nerflocbench synth --suite).")
@click.option("--data-seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="First clip seed: another data seed draws other clips (the training seed "
                   "stays 0).")
@click.option("--epochs", type=click.IntRange(min=1), default=None,
              help="Epochs of every method (default: 60; hard suite: 20).")
@device_option
@threads_option
@click.option("--lanes", type=click.IntRange(min=1), default=None,
              help="Processes building clips and training methods side by side (default: the "
                   "usable CPUs / threads). Results depend on --threads, never on --lanes.")
@click.pass_context
def demo(ctx, out_dir: Path, num_clips: int | None, suite: str, data_seed: int,
         epochs: int | None, device: str, threads: int | None, lanes: int | None) -> None:
    """Synth, build, train NeRF-Loc (the toolkit's and the paper's design) and the three
    baselines, score on test-scenes beside the reference rows, leaderboard."""
    from .demo import demo_config, run_demo
    given = {k: v for k, v in (("num_clips", num_clips), ("epochs", epochs)) if v is not None}
    given["data_seed"] = data_seed
    threads = _threads(threads)
    run_demo(out_dir, demo_config(suite, **given), device=device, threads=threads,
             lanes=lanes, log=click.echo)
    write_config(out_dir, ctx, threads=threads)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
