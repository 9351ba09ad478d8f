"""Fitting: a tiny fit reaches a PSNR a broken fit cannot; determinism; save/load; the CLI."""

import json
import time

import numpy as np
import pytest
import torch

from nerflocbench.nerf import fit_clip, load_field, save_field
from nerflocbench.nerf.fit import heldout_split
from nerflocbench.nerf.render import render_image
from nerflocbench.nerf.presets import get_preset
from fixtures.toyscene import make_toy_clip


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
    # (how long it took is benchmarks/nerf_fit.py's business, never a test's)
    assert m["num_heldout_frames"] == 3 and m["num_train_frames"] == 21
    assert m["preset"] == "tiny" and m["train_seconds"] > 0
    # the toy clip has ground-truth depth (0.6-4 m): mean error below 1 m (the far background
    # sphere dominates it; a fit without geometry is off by metres)
    assert m["depth_error"] is not None and m["depth_error"] < 1.0, m


def test_constant_image_scores_far_below_threshold(toy_clip):
    # calibration of the threshold above: the best constant colour per held-out frame
    from nerflocbench.nerf.heldout import psnr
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
    # the budget was passed on: a fit that stopped before the preset's iterations had spent it
    # (how long a fit takes is benchmarks/nerf_fit.py's business, never a test's)
    assert 0 < m["iterations"] <= get_preset("tiny").iterations
    assert m["iterations"] == get_preset("tiny").iterations or m["train_seconds"] >= 4, m
    import cv2
    img = cv2.imread(str(out / "heldout.png"))
    assert img.shape == (2 * 120, 2 * 90, 3)
    assert load_field(out / "field.pt") is not None
    # a missing clip is a usage error
    res = CliRunner().invoke(main, ["fit", str(tmp_path / "missing"), "--out", str(out)])
    assert res.exit_code == 2  # click: path does not exist


def test_cli_fit_fields_dir_takes_several_clips_in_the_bench_layout(tmp_path):
    """``fit CLIP... --fields-dir DIR`` writes each clip's fit where ``score --refine-fields
    DIR`` looks for it (DIR/<the clip's shard name>/), skips clips fitted there already with
    the same preset, and refuses to overwrite another preset's fit."""
    from click.testing import CliRunner

    from nerflocbench.cli import main
    from nerflocbench.dataset.layout import BenchLayout
    from nerflocbench.io import write_objectron_clip

    folders = [write_objectron_clip(tmp_path / f"clip{i}", make_toy_clip(i, num_frames=12,
                                                                         width=48, height=64))
               for i in (1, 2)]
    fields = tmp_path / "sharper"
    args = ["fit", *map(str, folders), "--preset", "tiny", "--fields-dir", str(fields),
            "--device", "cpu", "--threads", "1", "--time-budget", "2"]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    from nerflocbench.io import read_clip
    paths = []
    for folder in folders:
        clip_id = read_clip(folder).clip_id
        path = BenchLayout(tmp_path / "any_bench").clip_field_path(clip_id, fields)
        assert path.is_file() and load_field(path) is not None
        assert json.loads((path.parent / "metrics.json").read_text())["preset"] == "tiny"
        paths.append(path)
    assert len(set(paths)) == 2
    stamps = [p.stat().st_mtime_ns for p in paths]
    again = CliRunner().invoke(main, args)                       # resumed: nothing refitted
    assert again.exit_code == 0, again.output
    assert again.output.count("skipped") == 2
    assert [p.stat().st_mtime_ns for p in paths] == stamps
    other = CliRunner().invoke(main, [a if a != "tiny" else "default" for a in args])
    assert other.exit_code == 1 and "holds a fit of preset 'tiny'" in other.output
    assert [p.stat().st_mtime_ns for p in paths] == stamps
    for bad in (["fit", *map(str, folders), "--out", str(tmp_path / "o")],          # one CLIP
                ["fit", str(folders[0])],                                            # neither
                ["fit", str(folders[0]), "--out", "o", "--fields-dir", str(fields)]):  # both
        res = CliRunner().invoke(main, bad)
        assert res.exit_code == 2, res.output


def test_heldout_pixels_fixed_and_distinct():
    from nerflocbench.nerf.heldout import heldout_pixels
    a, b = heldout_pixels(8, 120, 90, 2048), heldout_pixels(8, 120, 90, 2048)
    assert np.array_equal(a, b) and len(np.unique(a)) == 2048 and (np.diff(a) > 0).all()
    assert a.min() >= 0 and a.max() < 120 * 90
    assert not np.array_equal(a, heldout_pixels(16, 120, 90, 2048))
    assert heldout_pixels(8, 120, 90, None) is None and heldout_pixels(8, 10, 9, 90) is None


def test_heldout_psnr_of_the_subset_and_the_fast_renderer(tiny_fit, toy_clip):
    """The fit's PSNR (fast renderer, a fixed pixel subset of 8192) against every pixel
    rendered by the field's own render_rays (the evaluation before issue 15): within 0.1 dB;
    smaller subsets within 0.1 dB x sqrt(2048 / pixels) (a mean over n pixels has a sampling
    error falling as 1 / sqrt(n))."""
    from nerflocbench.nerf.fit import evaluate, load_views
    from nerflocbench.nerf.heldout import psnr
    from nerflocbench.nerf.render import view_rays
    result, _ = tiny_fit
    field, h, w = result.field, 120, 90
    images, ks = load_views(toy_clip, w, h)
    held = result.heldout_indices
    full, derr = evaluate(field, toy_clip, images, ks, held, h, w)
    ref = []
    with torch.no_grad():
        for i in held:
            o, d, _ = view_rays(ks[i], toy_clip.cam_to_world[i], h, w)
            col = field.render_rays(torch.from_numpy(o), torch.from_numpy(d))["color"]
            ref.append(psnr(col.clamp(0, 1).numpy().reshape(h, w, 3), images[i]))
    assert abs(full - float(np.mean(ref))) < 1e-3
    assert result.metrics["heldout_pixels"] == 8192
    assert abs(result.metrics["psnr_heldout"] - full) <= 0.1
    for pixels in (1024, 2048):  # a tenth and a fifth of the frame
        sub, sub_derr = evaluate(field, toy_clip, images, ks, held, h, w, pixels=pixels)
        assert abs(sub - full) <= 0.1 * (2048 / pixels) ** 0.5, (pixels, sub, full)
        assert abs(sub_derr - derr) < 0.1 * derr
    # recorded, as a number (its cost: benchmarks/build.py)
    assert isinstance(result.metrics["eval_seconds"], float)
