"""clip_summary, draw_clip and the ``nerflocbench inspect`` command."""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
from click.testing import CliRunner

from nerflocbench.cli import main
from nerflocbench.io import read_clip, write_objectron_clip
from nerflocbench.io.inspect import clip_summary, draw_clip

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_objectron import SAMPLE, make_clip  # noqa: E402


def test_summary_of_the_sample():
    text = clip_summary(read_clip(SAMPLE, video=False))
    assert "frames: 12, 1440x1920 px" in text
    assert "cup, size 0.090 x 0.110 x 0.070 m" in text
    assert "fx=1491.00 fy=1492.00 cx=713.90 cy=959.30" in text
    assert "30.00 fps" in text and "span 0.367 s" in text
    assert "annotated in 12/12 frames" in text
    assert "28 feature points, 1 planes" in text
    assert "trajectory: " in text and "video: no" in text


def test_cli_inspect_and_draw(tmp_path):
    runner = CliRunner()
    res = runner.invoke(main, ["inspect", str(SAMPLE), "--no-video"])
    assert res.exit_code == 0, res.output
    assert "frames: 12" in res.output and "cup" in res.output
    png = tmp_path / "boxes.png"
    res = runner.invoke(main, ["inspect", str(SAMPLE), "--no-video", "--draw", str(png)])
    assert res.exit_code == 0, res.output
    img = cv2.imread(str(png))
    assert img is not None and img.shape[0] > 100 and img.shape[1] > 4 * 100
    # box edges were drawn on the grey canvas: saturated red, green and blue pixels exist
    rgb = img[..., ::-1].astype(int)
    for ch in range(3):
        others = [c for c in range(3) if c != ch]
        assert np.any((rgb[..., ch] > 180) & (rgb[..., others].max(-1) < 120)), ch
    # without --no-video the missing video is a one-line error, exit status 1
    res = runner.invoke(main, ["inspect", str(SAMPLE)])
    assert res.exit_code == 1 and "missing video" in res.output


def test_draw_with_video_and_projected_boxes(tmp_path):
    clip, frames = make_clip(n=4, width=96, height=128)
    folder = write_objectron_clip(tmp_path / "c", clip)
    back = read_clip(folder)
    out = draw_clip(back, tmp_path / "a.png", num_frames=2)
    a = cv2.imread(str(out))
    assert a.shape == (128, 2 * 96, 3)
    # drop frame 0's annotation: its box is then projected from the world box, still drawn
    back.annotations[0] = {}
    b = cv2.imread(str(draw_clip(back, tmp_path / "b.png", num_frames=2)))
    objects = back.objects
    back.objects = []  # no box at all: only the frame and its label
    c = cv2.imread(str(draw_clip(back, tmp_path / "c.png", num_frames=2)))
    back.objects = objects
    tile_a, tile_b, tile_c = (x[:, :96].astype(int) for x in (a, b, c))
    assert np.abs(tile_b - tile_c).max() > 100  # the projected box is drawn
    assert np.abs(tile_a - tile_b).max() > 0  # in another (pale, thin) style
    assert np.abs(a[:, 96:].astype(int) - b[:, 96:].astype(int)).max() == 0  # frame 3 unchanged
