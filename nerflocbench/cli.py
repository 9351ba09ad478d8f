"""The ``nerflocbench`` command line: click commands only, each a thin layer over the Python API.

Errors a user can cause print one line: usage errors exit 2 (click), runtime failures exit 1.
"""

from __future__ import annotations

import sys
from pathlib import Path

import click

from . import __version__
from .errors import NerfLocBenchError


class _Group(click.Group):
    """A click group that turns the toolkit's errors into one line and exit status 1."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except (click.ClickException, click.exceptions.Exit, click.exceptions.Abort):
            raise
        except NerfLocBenchError as exc:
            raise click.ClickException(str(exc)) from None
        except (OSError, ValueError, KeyError, RuntimeError) as exc:
            # Anything else reaching here is still reported as one line, never a traceback.
            raise click.ClickException(f"{type(exc).__name__}: {exc}") from None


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
def main() -> None:
    """NeRFLocBench: build, train and score 3D object localization inside NeRFs."""


@main.command()
@click.argument("out", type=click.Path(file_okay=False, path_type=Path))
@click.option("--clips", "num_clips", type=click.IntRange(min=1), default=1, show_default=True,
              help="Number of clips to write.")
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed (clip i uses seed+i).")
@click.option("--frames", type=click.IntRange(min=2), default=90, show_default=True,
              help="Frames per clip.")
@click.option("--size", default="360x480", show_default=True,
              help="Portrait frame size WIDTHxHEIGHT.")
def synth(out: Path, num_clips: int, seed: int, frames: int, size: str) -> None:
    """Write synthetic clips in the exact Objectron format to OUT/<clip>/."""
    from .io.synth import generate_clips
    width, height = _parse_size(size)
    paths = generate_clips(out, num_clips=num_clips, seed=seed, num_frames=frames,
                           width=width, height=height, progress=True)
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
@click.option("--device", default="auto", show_default=True, help="auto, cpu or cuda.")
@click.option("--threads", type=click.IntRange(min=1), default=None,
              help="torch threads per worker (default: cores / workers).")
@click.option("--executor", type=click.Choice(["local", "ray"]), default="local", show_default=True,
              help="local processes, or one task per clip on a Ray cluster (RAY_ADDRESS, else local).")
def build(clips, out_dir, preset, workers, keep_going, input_format, clip_ids, index_file, splits,
          min_psnr, seed, device, threads, executor) -> None:
    """Build NeRFLocBench shards from CLIPS (clip folders, nerfstudio scenes, or a public-layout root)."""
    from .dataset.build import build as run_build
    from .dataset.splits import parse_fractions
    try:
        fractions = parse_fractions(splits)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--splits")
    result = run_build(list(clips), out_dir, preset=preset, workers=workers, keep_going=keep_going,
                       input_format=input_format, clip_ids=clip_ids, index_file=index_file,
                       seed=seed, fractions=fractions, min_psnr=min_psnr, device=device,
                       threads=threads, executor=executor)
    click.echo(f"built {result['built']} shard(s); manifest {result['manifest']}")
    if result["failed"]:
        for cid, reason in result["failed"].items():
            click.echo(f"failed: {cid}: {reason}", err=True)
        click.echo(f"{len(result['failed'])} clip(s) failed; see {out_dir / 'build_failures.json'}",
                   err=True)
        sys.exit(3)


@main.command()
@click.argument("path", type=click.Path(exists=True, path_type=Path))
def validate(path: Path) -> None:
    """Check a shard (.h5) or a built benchmark folder (manifest + shards) against the schema."""
    from .dataset.manifest import validate_bench
    from .dataset.shards import validate_shard
    problems = validate_bench(path) if path.is_dir() else validate_shard(path)
    if problems:
        for line in problems:
            click.echo(line, err=True)
        raise click.ClickException(f"{len(problems)} problem(s) in {path}")
    click.echo(f"{path}: valid")


@main.command()
@click.argument("path", type=click.Path(exists=True, path_type=Path))
@click.option("--no-video", is_flag=True, help="Read annotation + geometry only (no video.MOV).")
@click.option("--draw", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Draw the annotated boxes over a few frames into this PNG.")
def inspect(path: Path, no_video: bool, draw: Path | None) -> None:
    """Print a summary of a clip (folder, nerfstudio scene), a shard (.h5) or a benchmark folder."""
    if path.suffix == ".h5" or (path / "manifest.json").is_file():
        from .dataset.inspect import bench_summary, shard_summary
        from .dataset.torch_dataset import load_manifest
        if draw is not None:
            raise click.UsageError("--draw applies to clips only")
        click.echo(shard_summary(path) if path.suffix == ".h5" else bench_summary(load_manifest(path)))
        return
    from .io import read_clip
    from .io.inspect import clip_summary, draw_clip
    clip = read_clip(path, video=not no_video)
    click.echo(clip_summary(clip))
    if draw is not None:
        draw_clip(clip, draw)
        click.echo(f"wrote {draw}")


@main.command("train-model")
@click.option("--method", default="nerfloc", show_default=True,
              help="Registered method (nerflocbench.training.METHODS).")
@click.option("--bench", required=True, type=click.Path(exists=True, file_okay=False, path_type=Path),
              help="Built benchmark folder (manifest.json + shards/).")
@click.option("--modality", default="X+C+D", show_default=True,
              help="Non-empty subset of X (samples), C (colour), D (depth), joined by '+'.")
@click.option("--fusion", type=click.Choice(["attention", "mlp"]), default="attention",
              show_default=True)
@click.option("--streams", type=click.Choice(["both", "fine", "coarse"]), default="both",
              show_default=True)
@click.option("--head", type=click.Choice(["corners", "box"]), default="corners", show_default=True)
@click.option("--preset", type=click.Choice(["tiny", "default"]), default="default",
              show_default=True)
@click.option("--out", "out_dir", default="runs/nerfloc", show_default=True,
              type=click.Path(file_okay=False, path_type=Path))
@click.option("--resume", is_flag=True, help="Continue from OUT/last.pt.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--device", default="auto", show_default=True, help="auto, cpu or cuda.")
@click.option("--epochs", type=click.IntRange(min=1), default=None, help="Override the preset's.")
@click.option("--batch-size", type=click.IntRange(min=1), default=None,
              help="Override the preset's (per process).")
@click.option("--stop-after", type=click.IntRange(min=1), default=None,
              help="Stop after this many epochs in this invocation (continue with --resume).")
def train_model(method, bench, modality, fusion, streams, head, preset, out_dir, resume, seed,
                device, epochs, batch_size, stop_after) -> None:
    """Train a localization network on a benchmark (under torchrun: one process per GPU)."""
    from .dataset.torch_dataset import parse_modality
    from .training.trainer import TrainConfig, train
    try:
        parse_modality(modality)
    except NerfLocBenchError as exc:
        raise click.BadParameter(str(exc), param_hint="--modality")
    result = train(TrainConfig(bench=str(bench), out=str(out_dir), method=method, preset=preset,
                               modality=modality, fusion=fusion, streams=streams, head=head,
                               seed=seed, device=device, epochs=epochs, batch_size=batch_size,
                               resume=resume, stop_after=stop_after), log=click.echo)
    click.echo(f"checkpoint {result['checkpoint']} (epoch {result['epoch']})")



if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
