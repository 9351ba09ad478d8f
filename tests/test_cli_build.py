"""`nerflocbench build` from each input it takes: the public layout (--clip-id, --index), a
nerfstudio scene, with --min-psnr; one tiny clip each, NeRF fits capped at a fraction of a
second (a few seconds per build on one thread)."""

import json
import shutil

import cv2
import pytest
from click.testing import CliRunner

from nerflocbench.cli import main
from nerflocbench.dataset.layout import BenchLayout
from nerflocbench.dataset.manifest import read_manifest
from nerflocbench.dataset.reader import open_shard
from nerflocbench.geometry.cameras import OPENGL_TO_OPENCV

#: A build of one clip as small and quick as the tiny preset allows.
FAST = ["--preset", "tiny", "--views", "1", "--time-budget", "0.2", "--threads", "1",
        "--device", "cpu"]


def _build(*args, ok=True):
    r = CliRunner().invoke(main, ["build", *[str(a) for a in args]])
    if ok:
        assert r.exit_code == 0 and r.exception is None, r.output
    return r


@pytest.fixture(scope="module")
def capture():
    from nerflocbench.io.synth import build_synthetic_capture
    return build_synthetic_capture(21, num_frames=6, width=48, height=64, supersample=1,
                                   categories=["laptop", "book"])


@pytest.fixture(scope="module")
def public_root(capture, tmp_path_factory):
    """The capture in the bucket layout as clip ``cup/batch-3/7``: videos/cup/batch-3/7/ and
    annotations/cup/batch-3/7.pbdata."""
    from nerflocbench.io import write_objectron_clip
    root = tmp_path_factory.mktemp("objectron")
    clip_dir = root / "videos" / "cup" / "batch-3" / "7"
    write_objectron_clip(clip_dir, capture.clip, frames=capture.frames,
                         points_per_frame=capture.points_per_frame,
                         point_ids_per_frame=capture.point_ids_per_frame)
    (root / "annotations" / "cup" / "batch-3").mkdir(parents=True)
    shutil.move(str(clip_dir / "annotation.pbdata"),
                str(root / "annotations" / "cup" / "batch-3" / "7.pbdata"))
    return root


def _manifest(out):
    return read_manifest(out)


def test_build_from_clip_ids_and_an_index_file(public_root, tmp_path):
    out = tmp_path / "bench"
    _build(public_root, "--clip-id", "cup/batch-3/7", "--out", out, *FAST)
    layout = BenchLayout(out)
    (entry,) = _manifest(out)["shards"]
    assert entry["clip_id"] == "cup/batch-3/7"
    assert entry["file"] == layout.shard_entry_file("cup/batch-3/7") == \
        "shards/cup__batch-3__7.h5"
    assert layout.clip_field_path("cup/batch-3/7").is_file()
    with open_shard(layout.shard_path("cup/batch-3/7")) as shard:
        assert shard.attrs["clip_id"] == "cup/batch-3/7"
        # the public layout: every object's class is the id's, whatever Object.category says
        assert shard.categories() == ["cup", "cup"]
    assert json.loads((out / "config.json").read_text())["options"]["clip_ids"] == \
        ["cup/batch-3/7"]
    # the same clip named by an index file (comments and blank lines ignored): the shard of
    # the same configuration is reused, the manifest still lists it
    index = tmp_path / "ids.txt"
    index.write_text("# one clip\n\ncup/batch-3/7   # the only one\n")
    before = layout.shard_path("cup/batch-3/7").stat().st_mtime_ns
    _build(public_root, "--index", index, "--out", out, *FAST)
    assert [e["clip_id"] for e in _manifest(out)["shards"]] == ["cup/batch-3/7"]
    assert layout.shard_path("cup/batch-3/7").stat().st_mtime_ns == before
    # an id the root does not hold: one line, exit 1
    r = _build(public_root, "--clip-id", "cup/batch-3/8", "--out", tmp_path / "b2", *FAST,
               ok=False)
    assert r.exit_code == 1 and type(r.exception) is SystemExit
    lines = [line for line in r.output.splitlines() if line.strip()]
    assert len(lines) == 1 and "cup/batch-3/8" in lines[0], r.output


def _nerfstudio_scene(capture, folder):
    """The capture as a nerfstudio scene: PNG frames, transforms.json (OpenGL poses, one
    PINHOLE camera), objects.json (world boxes)."""
    clip = capture.clip
    (folder / "images").mkdir(parents=True)
    k = clip.intrinsics[0]
    frames = []
    for i, img in enumerate(capture.frames):
        cv2.imwrite(str(folder / "images" / f"{i:03d}.png"), img[..., ::-1])
        frames.append({"file_path": f"images/{i:03d}.png",
                       "transform_matrix": (clip.cam_to_world[i] @ OPENGL_TO_OPENCV).tolist()})
    (folder / "transforms.json").write_text(json.dumps({
        "camera_model": "PINHOLE", "fl_x": k[0, 0], "fl_y": k[1, 1], "cx": k[0, 2],
        "cy": k[1, 2], "w": clip.width, "h": clip.height, "frames": frames}))
    (folder / "objects.json").write_text(json.dumps({"objects": [
        {"id": o.object_id, "category": o.category, "rotation": o.rotation.tolist(),
         "translation": o.translation.tolist(), "scale": o.scale.tolist()}
        for o in clip.objects]}))
    return folder


def test_build_from_a_nerfstudio_scene_with_min_psnr(capture, tmp_path):
    scene = _nerfstudio_scene(capture, tmp_path / "scene")
    out = tmp_path / "bench"
    _build(scene, "--out", out, "--input-format", "nerfstudio", "--min-psnr", "99", *FAST)
    manifest = _manifest(out)
    (entry,) = manifest["shards"]
    assert entry["clip_id"] == "scene"
    # a fit below --min-psnr is built, and marked as a poor fit
    assert entry["nerf_psnr_heldout"] < 99 and entry["poor_fit"] is True
    assert manifest["poor_fits"] == ["scene"]
    assert manifest["config"]["min_psnr"] == 99
    with open_shard(BenchLayout(out).entry_path(entry)) as shard:
        assert sorted(shard.categories()) == ["book", "laptop"]
        assert shard.attrs["clip_id"] == "scene"
    r = CliRunner().invoke(main, ["inspect", str(out)])
    assert r.exit_code == 0 and "poor NeRF fits: scene" in r.output, r.output
    doc = json.loads((out / "config.json").read_text())
    assert doc["command"] == "build" and doc["options"]["min_psnr"] == 99
    assert doc["options"]["input_format"] == "nerfstudio" and doc["options"]["threads"] == 1
