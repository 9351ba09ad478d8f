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
@click.argument("path", type=click.Path(exists=True, path_type=Path))
@click.option("--no-video", is_flag=True, help="Read annotation + geometry only (no video.MOV).")
@click.option("--draw", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Draw the annotated boxes over a few frames into this PNG.")
def inspect(path: Path, no_video: bool, draw: Path | None) -> None:
    """Print a summary of a clip (folder, nerfstudio scene)."""
    from .io import read_clip
    from .io.inspect import clip_summary, draw_clip
    clip = read_clip(path, video=not no_video)
    click.echo(clip_summary(clip))
    if draw is not None:
        draw_clip(clip, draw)
        click.echo(f"wrote {draw}")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
