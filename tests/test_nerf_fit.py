"""Fitting: a tiny fit reaches a PSNR a broken fit cannot; determinism; save/load; the CLI."""

import json
import time

import numpy as np
import pytest
import torch

from nerflocbench.nerf import fit_clip, load_field, save_field
from nerflocbench.nerf.fit import heldout_split, render_image
from nerflocbench.nerf.toyscene import make_toy_clip


@pytest.fixture(scope="module")
def toy_clip():
    return make_toy_clip(0, num_frames=24, width=90, height=120)


@pytest.fixture(scope="module")
def tiny_fit(toy_clip):
    t0 = time.perf_counter()
    result = fit_clip(toy_clip, "tiny", seed=0, device="cpu", threads=1, progress=False)
    return result, time.perf_counter() - t0


def test_heldout_split_every_eighth():
    train, held = heldout_split(20)
    assert held == [0, 8, 16] and not set(train) & set(held) and len(train) + len(held) == 20


def test_tiny_fit_reaches_psnr(tiny_fit):
    result, seconds = tiny_fit
    m = result.metrics
    # a constant-colour image scores ~12 dB here, a blurred background-only fit ~17 dB
    assert m["psnr_heldout"] >= 22.0, m
    assert seconds < 60.0, seconds
    assert m["num_heldout_frames"] == 3 and m["num_train_frames"] == 21
    assert m["preset"] == "tiny" and m["train_seconds"] > 0
    # the toy clip has ground-truth depth (0.6-4 m): mean error below 1 m (the far background
    # sphere dominates it; a fit without geometry is off by metres)
    assert m["depth_error"] is not None and m["depth_error"] < 1.0, m


def test_constant_image_scores_far_below_threshold(toy_clip):
    # calibration of the threshold above: the best constant colour per held-out frame
    from nerflocbench.nerf.fit import psnr
    scores = []
    for i in heldout_split(toy_clip.num_frames)[1]:
        img = toy_clip.frame(i).astype(np.float32) / 255
        scores.append(psnr(np.broadcast_to(img.mean((0, 1)), img.shape), img))
    assert max(scores) < 17.0


def test_same_seed_same_weights(toy_clip):
    a = fit_clip(toy_clip, "tiny", seed=3, device="cpu", threads=1, progress=False, iterations=25)
    b = fit_clip(toy_clip, "tiny", seed=3, device="cpu", threads=1, progress=False, iterations=25)
    c = fit_clip(toy_clip, "tiny", seed=4, device="cpu", threads=1, progress=False, iterations=25)
    sa, sb, sc = a.field.state_dict(), b.field.state_dict(), c.field.state_dict()
    assert sa.keys() == sb.keys()
    for key in sa:
        assert torch.equal(sa[key], sb[key]), key
    assert not torch.equal(sa["grid"], sc["grid"])


def test_save_load_roundtrip(tiny_fit, toy_clip, tmp_path):
    result, _ = tiny_fit
    path = save_field(result, tmp_path)
    blob = torch.load(path, weights_only=True)  # no pickled objects
    assert set(blob) == {"type_config", "state_dict"}
    field = load_field(tmp_path)
    k = toy_clip.intrinsics[0] * np.array([[0.5], [0.5], [1]])
    a = render_image(result.field, k, toy_clip.cam_to_world[0], 60, 45)
    b = render_image(field, k, toy_clip.cam_to_world[0], 60, 45)
    assert np.array_equal(a["color"], b["color"])


def test_cli_fit_writes_outputs(tmp_path):
    pytest.importorskip("nerflocbench.io.objectron")
    from click.testing import CliRunner

    from nerflocbench.cli import main
    from nerflocbench.io import write_objectron_clip

    clip = make_toy_clip(1, num_frames=16, width=48, height=64)
    folder = write_objectron_clip(tmp_path / "clip", clip)
    out = tmp_path / "out"
    res = CliRunner().invoke(main, ["fit", str(folder), "--preset", "tiny", "--out", str(out),
                                    "--device", "cpu", "--threads", "1", "--time-budget", "4"])
    assert res.exit_code == 0, res.output
    m = json.loads((out / "metrics.json").read_text())
    for key in ("psnr_heldout", "train_seconds", "preset", "num_train_frames",
                "num_heldout_frames"):
        assert key in m
    assert m["preset"] == "tiny" and m["num_heldout_frames"] == 2 and m["num_train_frames"] == 14
    assert m["train_seconds"] < 8
    import cv2
    img = cv2.imread(str(out / "heldout.png"))
    assert img.shape == (2 * 120, 2 * 90, 3)
    assert load_field(out / "field.pt") is not None
    # a missing clip is a usage error
    res = CliRunner().invoke(main, ["fit", str(tmp_path / "missing"), "--out", str(out)])
    assert res.exit_code == 2  # click: path does not exist
