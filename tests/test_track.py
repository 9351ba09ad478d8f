"""`nerflocbench track`: per-frame inputs equal the builder's, JSON structure, frame count,
world/camera consistency, GIF written and readable, the CLI, and an end-to-end run (slow)."""

import json

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from nerflocbench.cli import main
from nerflocbench.dataset.build_config import BuildPreset
from nerflocbench.dataset.rendering import build_clip_arrays
from nerflocbench.dataset.views import view_intrinsics, view_ranges
from nerflocbench.evaluation.track import (draw_boxes, frame_inputs, track_clip, write_overlay,
                                           write_track)
from nerflocbench.nerf import fit_clip, save_field
from nerflocbench.training import TrainConfig, load_model, train
from fixtures.fake_bench import make_fake_bench

torch.set_num_threads(1)

H, W, N = 24, 18, 16


@pytest.fixture(scope="module")
def clip_dir(tmp_path_factory):
    from nerflocbench.io.synth import generate_clips
    return generate_clips(tmp_path_factory.mktemp("clips"), num_clips=1, seed=5, num_frames=9,
                          width=72, height=96, progress=False)[0]


@pytest.fixture(scope="module")
def clip(clip_dir):
    from nerflocbench.io import read_clip
    return read_clip(clip_dir)


@pytest.fixture(scope="module")
def field(clip, tmp_path_factory):
    res = fit_clip(clip, "tiny", seed=0, device="cpu", threads=1, progress=False, iterations=15)
    path = save_field(res, tmp_path_factory.mktemp("field"))
    return res.field, path


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    bench = make_fake_bench(tmp_path_factory.mktemp("fake"), clips=2, views=3, height=H, width=W,
                            samples=N, splits=["train", "train"], seed=1)
    out = tmp_path_factory.mktemp("run")
    res = train(TrainConfig(bench=str(bench), out=str(out), preset="tiny", epochs=1,
                            progress=False, device="cpu"), log=lambda *_: None)
    return res["checkpoint"]


def test_frame_inputs_equal_the_builders_views(clip, field):
    preset = BuildPreset("t", H, W, N, 3, "tiny")
    arrays, attrs = build_clip_arrays(clip, field[0], [b.detach().numpy() for b in field[0].bounds],
                                      preset)
    ks = [view_intrinsics(clip.intrinsics[int(fi)], clip.width, clip.height, W, H, 1.5)
          for fi in arrays["views/frame_index"]]
    nf = view_ranges(clip, [b.detach().numpy() for b in field[0].bounds],
                     list(arrays["views/cam_to_world"]), ks, preset)
    for v, fi in enumerate(arrays["views/frame_index"]):
        t = np.linspace(*nf[v], N, endpoint=False)
        np.testing.assert_allclose(t, arrays["views/fine/t"][v], rtol=1e-6)
        item = frame_inputs(field[0], clip, int(fi), preset, t, float(nf[v, 1]))
        np.testing.assert_allclose(item["up"].numpy(), arrays["views/up"][v], atol=1e-6)
        for s in ("fine", "coarse"):
            np.testing.assert_allclose(item[f"{s}_K"].numpy(), arrays[f"views/{s}/K"][v])
            np.testing.assert_array_equal(item[f"{s}_samples"].numpy(),
                                          np.asarray(arrays[f"views/{s}/samples"][v], np.float16))
            np.testing.assert_allclose(item[f"{s}_rgb"].numpy() * 255,
                                       arrays[f"views/{s}/rgb"][v], atol=1e-3)
            np.testing.assert_allclose(item[f"{s}_depth"].numpy(), arrays[f"views/{s}/depth"][v])
        np.testing.assert_allclose(item["gt_corners"].numpy(), arrays["views/gt_corners"][v],
                                   atol=1e-5)
        np.testing.assert_allclose(item["gt_visibility"].numpy(), arrays["views/gt_visibility"][v])


def test_track_document_and_overlay(clip, field, checkpoint, tmp_path):
    model, state = load_model(checkpoint)
    doc = track_clip(model, state, field[0], clip, every=2)
    assert doc["clip"] == clip.clip_id
    assert [f["frame"] for f in doc["frames"]] == [0, 2, 4, 6, 8]
    assert doc["size"] == [H, W] and doc["near"] < doc["far"]
    assert len(doc["objects"]) == len(clip.objects)
    top_k = state["config"]["top_k"]
    for fr in doc["frames"]:
        pose = clip.cam_to_world[fr["frame"]]
        np.testing.assert_allclose(fr["cam_to_world"], pose)
        assert 0 < len(fr["boxes"]) <= top_k
        scores = [b["score"] for b in fr["boxes"]]
        assert scores == sorted(scores, reverse=True)
        for b in fr["boxes"]:
            cam = np.asarray(b["corners"])
            world = np.asarray(b["corners_world"])
            assert cam.shape == world.shape == (8, 3)
            np.testing.assert_allclose(cam @ pose[:3, :3].T + pose[:3, 3], world, atol=1e-9)
            assert b["category"] and 0 <= b["score"] <= 1
    # the same frame gives the same boxes whatever else is tracked with it
    one = track_clip(model, state, field[0], clip, frames=[4])
    np.testing.assert_allclose(one["frames"][0]["boxes"][0]["corners"],
                               doc["frames"][2]["boxes"][0]["corners"], atol=1e-5)
    path = write_track(tmp_path / "t.json", doc)
    assert json.loads(path.read_text())["frames"][1]["frame"] == 2
    gif = write_overlay(tmp_path / "t.gif", doc, clip)
    from PIL import Image
    with Image.open(gif) as im:
        assert im.n_frames == 5 and im.size == (clip.width, clip.height)
        im.seek(0)
        first = np.asarray(im.convert("RGB"))
    # the ground truth (red) is drawn where the object projects
    assert ((first[..., 0] > 180) & (first[..., 1] < 90) & (first[..., 2] < 90)).sum() > 10


def test_draw_boxes_projects_known_corners():
    img = np.zeros((40, 40, 3), np.uint8)
    k = np.array([[20.0, 0, 20], [0, 20, 20], [0, 0, 1]])
    from nerflocbench.geometry import corners_from_box
    c = np.asarray(corners_from_box(np.eye(3), [0, 0, 2.0], [1.0, 1.0, 0.5]))[1:]
    out = draw_boxes(img, c[None], k, (0, 0, 255), thickness=1)
    # front face corners at z = 1.75 project to 20 +- 20 * 0.5 / 1.75 = 14.3 / 25.7
    assert out[14, 20, 2] > 0 and out[26, 20, 2] > 0 and out[20, 20, 2] == 0
    behind = draw_boxes(img, (c - [0, 0, 3.0])[None], k, (0, 0, 255))
    assert behind.sum() == 0


def test_the_tracker_reads_views_through_the_builders_public_functions():
    """track.py imports the view and rendering functions the builder itself uses (the
    builder's modules of one concept), never a private name of the dataset package nor the
    build's orchestration module."""
    import ast
    from pathlib import Path
    import nerflocbench.evaluation.track as track_mod
    tree = ast.parse(Path(track_mod.__file__).read_text())
    names = {(node.module, alias.name) for node in ast.walk(tree)
             if isinstance(node, ast.ImportFrom) and node.level == 2
             and (node.module or "").startswith("dataset") for alias in node.names}
    assert {("dataset.views", "view_intrinsics"), ("dataset.views", "view_ranges"),
            ("dataset.views", "view_ground_truth"), ("dataset.views", "sample_depths"),
            ("dataset.rendering", "render_streams")} <= names, names
    bad = sorted((m, n) for m, n in names if n.startswith("_") or m == "dataset.build")
    assert not bad, bad
    # and the builder renders its views through the same functions
    import nerflocbench.dataset.rendering as rendering
    from nerflocbench.dataset import views
    for name in ("view_intrinsics", "view_ranges", "view_ground_truth", "sample_depths",
                 "view_up", "clip_classes"):
        assert getattr(rendering, name) is getattr(views, name), name


def test_cli_track_with_field(clip_dir, field, checkpoint, tmp_path):
    out = tmp_path / "trk"
    r = CliRunner().invoke(main, ["track", "--checkpoint", str(checkpoint), "--clip",
                                  str(clip_dir), "--field", str(field[1]), "--out", str(out),
                                  "--every", "4"])
    assert r.exit_code == 0, r.output
    doc = json.loads((out / "track.json").read_text())
    assert [f["frame"] for f in doc["frames"]] == [0, 4, 8]
    assert (out / "track.gif").stat().st_size > 0
    r = CliRunner().invoke(main, ["track", "--checkpoint", str(checkpoint), "--clip",
                                  str(clip_dir), "--bench", str(tmp_path), "--out", str(out)])
    assert r.exit_code == 1 and "no fitted field" in r.output


def test_cli_track_with_bench_reads_the_manifest_and_checkpoint_once(clip_dir, clip, field,
                                                                    checkpoint, tmp_path,
                                                                    torch_loads):
    import shutil
    from test_bench import _manifest_opens
    from nerflocbench.dataset.layout import BenchLayout
    bench = make_fake_bench(tmp_path / "b", clips=1, views=3, splits=["train"], seed=4)
    dest = BenchLayout(bench).clip_field_path(clip.clip_id)
    dest.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(field[1] / "field.pt" if field[1].is_dir() else field[1], dest)
    del torch_loads[:]
    r, opened = _manifest_opens(lambda: CliRunner().invoke(main, [
        "track", "--checkpoint", str(checkpoint), "--clip", str(clip_dir), "--bench",
        str(bench), "--out", str(tmp_path / "trk"), "--every", "8", "--no-overlay"]))
    loads = [path for path, _ in torch_loads]
    assert r.exit_code == 0, r.output
    assert len(opened) == 1, opened
    assert loads.count(str(checkpoint)) == 1, loads


@pytest.mark.slow
def test_end_to_end_build_train_track(tmp_path):
    """Build a tiny bench from 2 synthetic clips, train 1 epoch, track a clip with --bench."""
    from nerflocbench.dataset.build import build
    from nerflocbench.io.synth import generate_clips
    clips = generate_clips(tmp_path / "clips", num_clips=2, seed=21, num_frames=16, width=72,
                           height=96, progress=False)
    bench = tmp_path / "bench"
    build([str(c) for c in clips], bench, preset="tiny", threads=1, progress=False,
          fractions=(1.0, 0.0, 0.0))
    res = train(TrainConfig(bench=str(bench), out=str(tmp_path / "run"), preset="tiny",
                            epochs=1, progress=False, device="cpu"), log=lambda *_: None)
    out = tmp_path / "trk"
    r = CliRunner().invoke(main, ["track", "--checkpoint", res["checkpoint"], "--clip",
                                  str(clips[0]), "--bench", str(bench), "--out", str(out),
                                  "--every", "3", "--video"])
    assert r.exit_code == 0, r.output
    doc = json.loads((out / "track.json").read_text())
    assert len(doc["frames"]) == 6 and doc["size"] == [48, 36]
    import cv2
    cap = cv2.VideoCapture(str(out / "track.mp4"))
    n = 0
    while cap.read()[0]:
        n += 1
    assert n == 6
