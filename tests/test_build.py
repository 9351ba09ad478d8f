"""`nerflocbench build`: shards from synthetic clips, ground truth against the renders,
kill -9 and resume, --keep-going, determinism.

Every build here runs with one torch thread: on a machine whose cores other processes share,
torch's spin-waiting threads make a two-thread build many times slower than a one-thread one,
and no outcome here may depend on how busy the machine is (no deadlines either)."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from nerflocbench.cli import main
from nerflocbench.dataset.build import build
from nerflocbench.errors import NerfLocBenchError
from nerflocbench.dataset.reader import open_shard
from nerflocbench.dataset.verify import validate_bench
from nerflocbench.geometry.cameras import project

NUM_CLIPS = 2


@pytest.fixture(scope="module")
def clips(tmp_path_factory):
    from nerflocbench.io.synth import generate_clips
    root = tmp_path_factory.mktemp("clips")
    return generate_clips(root, num_clips=NUM_CLIPS, seed=11, num_frames=24, width=120,
                          height=160, progress=False)


@pytest.fixture(scope="module")
def bench(clips, tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    result = build([str(c) for c in clips], out, preset="tiny", threads=1, progress=False)
    assert result["built"] == NUM_CLIPS and not result["failed"]
    return out


def _arrays(path):
    out = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda n, o: out.__setitem__(n, o[()]) if isinstance(o, h5py.Dataset) else None)
        out["attrs"] = {k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in f.attrs.items()}
    return out


def test_manifest_and_shards_validate(bench):
    assert validate_bench(bench) == []
    manifest = json.loads((bench / "manifest.json").read_text())
    assert len(manifest["shards"]) == NUM_CLIPS
    assert sorted(sum(manifest["splits"].values(), [])) == sorted(e["clip_id"] for e in manifest["shards"])
    for e in manifest["shards"]:
        assert (bench / e["file"]).stat().st_size == e["bytes"] and len(e["sha256"]) == 64
        field_dir = bench / "fields" / Path(e["file"]).stem
        assert (field_dir / "field.pt").is_file() and (field_dir / "metrics.json").is_file()
    result = CliRunner().invoke(main, ["validate", str(bench)])
    assert result.exit_code == 0, result.output
    result = CliRunner().invoke(main, ["inspect", str(bench / manifest["shards"][0]["file"])])
    assert result.exit_code == 0 and "views:" in result.output and "PSNR" in result.output


def test_shard_contents_follow_the_preset(bench, clips):
    from nerflocbench.dataset.build_config import PRESETS
    from nerflocbench.io import read_clip
    p = PRESETS["tiny"]
    entry = json.loads((bench / "manifest.json").read_text())["shards"][0]
    clip = read_clip(next(c for c in clips if c.name == entry["clip_id"]), video=False)
    with open_shard(bench / entry["file"]) as shard:
        v = shard.num_views
        assert shard["views/fine/samples"].shape == (v, p.height, p.width, p.num_samples, 4)
        kf, kc = shard["views/fine/K"][0], shard["views/coarse/K"][0]
        np.testing.assert_allclose(kc[0, 0] * 1.5, kf[0, 0])
        np.testing.assert_allclose(kc[:2, 2], kf[:2, 2])
        # the fine camera is the frame's camera rescaled exactly
        fi = int(shard["views/frame_index"][0])
        np.testing.assert_allclose(kf[0, 0], clip.intrinsics[fi][0, 0] * p.width / clip.width)
        np.testing.assert_allclose(shard["views/cam_to_world"][0], clip.cam_to_world[fi])
        t = shard["views/fine/t"][()]                       # (V, N): each view's own range
        assert t.shape == (v, p.num_samples)
        np.testing.assert_array_equal(t, shard["views/coarse/t"][()])
        assert np.allclose(np.diff(t, axis=1), np.diff(t, axis=1)[:, :1], rtol=1e-3)
        assert shard.attrs["near"] <= t.min() and t.max() < shard.attrs["far"]
        spacing = np.diff(t, axis=1).mean()
        assert abs(shard.attrs["sample_spacing"] - spacing) < 1e-3 * spacing + 1e-6
        # the up direction is the capture's (ARKit +y) in each view's camera frame
        up = np.stack([c[:3, :3].T @ [0.0, 1.0, 0.0] for c in shard["views/cam_to_world"][()]])
        np.testing.assert_allclose(shard["views/up"][()], up, atol=1e-6)
        # ground truth = the clip's world boxes in the view's camera frame
        w2c = np.linalg.inv(clip.cam_to_world[fi])
        kp = clip.objects[0].keypoints_world()
        want = kp @ w2c[:3, :3].T + w2c[:3, 3]
        np.testing.assert_allclose(shard["views/gt_corners"][0, 0], want, atol=1e-5)
        assert shard.num_objects == len(clip.objects)  # out-of-view objects are kept


def test_views_option_overrides_the_preset(clips, tmp_path):
    from nerflocbench.dataset.reader import open_shard
    out = tmp_path / "b3"
    res = CliRunner().invoke(main, ["build", str(clips[0]), "--out", str(out), "--preset", "tiny",
                                    "--views", "3", "--nerf-preset", "tiny", "--threads", "1"])
    assert res.exit_code == 0, res.output
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["config"]["preset"]["num_views"] == 3
    assert manifest["config"]["preset"]["nerf_preset"] == "tiny"
    assert manifest["shards"][0]["views"] == 3
    with open_shard(out / manifest["shards"][0]["file"]) as sh:
        assert sh.num_views == 3
    assert validate_bench(out) == []
    res = CliRunner().invoke(main, ["build", str(clips[0]), "--out", str(out), "--nerf-preset",
                                    "vanilla"])
    assert res.exit_code == 2 and "vanilla" in res.output
    with pytest.raises(NerfLocBenchError, match="unknown NeRF preset"):
        build([str(clips[0])], tmp_path / "b4", preset="tiny", nerf_preset="huge", progress=False)


def test_gt_boxes_sit_on_the_rendered_surface(bench):
    """Rendered depth at the projected box centre is close to the box's depth.

    Another object may stand in front of a box in some views, and the ray through a chair's or
    a bike's centre may pass between its parts, so most (not all) checks must agree; a wrong
    camera or corner convention makes almost none agree.
    """
    agree = checked = 0
    for f in sorted((bench / "shards").glob("*.h5")):
        with open_shard(f) as shard:
            scale = shard["objects/scale"][()]
            for v in range(shard.num_views):
                k = shard["views/fine/K"][v]
                depth = shard["views/fine/depth"][v]
                opac = shard["views/fine/opacity"][v]
                h, w = depth.shape
                for o, kp in enumerate(shard["views/gt_corners"][v]):
                    if shard["views/gt_visibility"][v, o] < 1 or kp[0, 2] <= 0:
                        continue
                    u, vv = project(kp[0], k)
                    i, j = int(vv), int(u)
                    if not (0 <= i < h and 0 <= j < w) or opac[i, j] < 0.5:
                        continue
                    d = depth[i, j] / opac[i, j]
                    checked += 1
                    agree += abs(d - kp[0, 2]) < 0.6 * scale[o].max() + 0.1
    assert checked >= 5
    assert agree >= 0.7 * checked, (agree, checked)


def test_kill_and_resume_then_identical(bench, clips, tmp_path):
    out = tmp_path / "resumed"
    cmd = [sys.executable, "-m", "nerflocbench.cli", "build", *map(str, clips), "--out", str(out),
           "--preset", "tiny", "--threads", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    # until the first shard is in place, however long that takes (or the build ended: then
    # every shard is); the suite's per-test timeout bounds a hang
    while proc.poll() is None and not list((out / "shards").glob("*.h5")):
        time.sleep(0.2)
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:  # it had ended
        pass
    proc.wait()
    done = list((out / "shards").glob("*.h5"))
    assert len(done) >= 1
    for f in done:  # whatever was renamed into place is complete
        with open_shard(f) as shard:
            assert shard.num_views > 0
    result = CliRunner().invoke(main, cmd[3:])
    assert result.exit_code == 0, result.output
    assert validate_bench(out) == []
    # same inputs and seed: identical shards (datasets and attributes) to the first build
    for f in sorted((bench / "shards").glob("*.h5")):
        a, b = _arrays(f), _arrays(out / "shards" / f.name)
        assert a.keys() == b.keys()
        for key in a:
            if key != "attrs":
                np.testing.assert_array_equal(a[key], b[key], err_msg=key)
        assert a["attrs"] == b["attrs"]


def test_keep_going_records_a_broken_clip(bench, clips, tmp_path):
    out = tmp_path / "kg"
    shutil.copytree(bench, out)
    broken = tmp_path / "broken_clip"
    shutil.copytree(clips[0], broken)
    (broken / "geometry.pbdata").write_bytes(os.urandom(300))
    args = ["build", str(clips[0]), str(broken), "--out", str(out), "--preset", "tiny"]
    result = CliRunner().invoke(main, args + ["--keep-going"])
    assert result.exit_code == 3, result.output
    failures = json.loads((out / "build_failures.json").read_text())
    assert list(failures) == ["broken_clip"] and "\n" not in failures["broken_clip"]
    manifest = json.loads((out / "manifest.json").read_text())
    # the manifest merges: the bench's other clips stay listed beside the rebuilt one
    listed = [e["clip_id"] for e in manifest["shards"]]
    assert sorted(listed) == sorted(c.name for c in clips) and "broken_clip" not in listed
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 1 and "broken_clip" in result.output
    assert "Traceback" not in result.output


def test_ray_executor_matches_local(bench, clips, tmp_path):
    """One clip of the module's bench built again as one Ray task (one worker, one CPU, one
    thread, the tiny preset): the same shard, byte for byte in every dataset, as the local
    build's."""
    import ray  # noqa: F401  (the ray extra is part of the test install)
    out = tmp_path / "ray"
    result = build([str(clips[0])], out, preset="tiny", threads=1, executor="ray", workers=1,
                   progress=False)
    assert result["built"] == 1 and not result["failed"]
    name = json.loads((out / "manifest.json").read_text())["shards"][0]["file"]
    a, b = _arrays(bench / name), _arrays(out / name)
    for key in a:
        if key != "attrs":
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def _clip_and_field(bench, clips):
    from nerflocbench.io import read_clip
    from nerflocbench.nerf import load_field
    entry = json.loads((bench / "manifest.json").read_text())["shards"][0]
    clip = read_clip(next(c for c in clips if c.name == entry["clip_id"]), video=False)
    field = load_field(bench / "fields" / Path(entry["file"]).stem)
    lo, hi = (np.asarray(b.detach().cpu(), np.float64) for b in field.bounds)
    return clip, field, (lo, hi)


def test_moving_an_annotation_changes_no_input(bench, clips):
    """Sample ranges and every input dataset come from the capture, never the boxes."""
    from dataclasses import replace as dc_replace
    from nerflocbench.dataset.build_config import PRESETS
    from nerflocbench.dataset.rendering import build_clip_arrays
    clip, field, bounds = _clip_and_field(bench, clips)
    preset = dc_replace(PRESETS["tiny"], num_views=4, novel_views=2)
    before, attrs_before = build_clip_arrays(clip, field, bounds, preset, seed=0)
    obj = clip.objects[0]
    clip.objects[0] = dc_replace(obj, translation=obj.translation + np.array([0.3, 0.0, -0.25]),
                                 scale=obj.scale * 1.5)
    after, attrs_after = build_clip_arrays(clip, field, bounds, preset, seed=0)
    changed = [k for k in before if not k.startswith(("views/gt_", "objects/"))
               and not np.array_equal(np.asarray(before[k]), np.asarray(after[k]))]
    assert changed == []
    assert not np.allclose(before["views/gt_corners"], after["views/gt_corners"])
    assert attrs_before["sample_spacing"] == attrs_after["sample_spacing"]


def test_sample_ranges_resolve_the_objects(bench, clips):
    """Per-view focus ranges are finer than the one-range-per-clip rule of schema v1 and
    still hold the objects the views see."""
    from dataclasses import replace as dc_replace
    from nerflocbench.dataset.build_config import PRESETS
    from nerflocbench.dataset.rendering import build_clip_arrays
    clip, field, bounds = _clip_and_field(bench, clips)
    focus, fa = build_clip_arrays(clip, field, bounds, PRESETS["tiny"])
    _, sa = build_clip_arrays(clip, field, bounds, dc_replace(PRESETS["tiny"],
                                                              sample_range="scene"))
    assert fa["sample_spacing"] < 0.6 * sa["sample_spacing"], (fa, sa)
    t, gt = focus["views/fine/t"], focus["views/gt_corners"]
    vis = focus["views/gt_visibility"] > 0.5
    z = gt[..., 0, 2]
    inside = (z >= t[:, :1]) & (z <= t[:, -1:])
    assert inside[vis].all(), (z[vis], t[:, [0, -1]])


def test_novel_poses_stay_inside_the_capture():
    from nerflocbench.dataset.views import novel_poses
    from nerflocbench.io.synth import make_synthetic_clip
    clip = make_synthetic_clip(5, num_frames=20, width=60, height=80)
    c2w = np.asarray(clip.cam_to_world)
    a, sa = novel_poses(c2w, 8, np.random.default_rng(3), 0.02, 2.0)
    b, sb = novel_poses(c2w, 8, np.random.default_rng(3), 0.02, 2.0)
    assert sa == sb and all(np.array_equal(x, y) for x, y in zip(a, b))
    centres = c2w[:, :3, 3]
    for pose, src in zip(a, sa):
        r = pose[:3, :3]
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-9)
        assert np.linalg.det(r) > 0
        # near the capture's path and looking the way its cameras looked
        assert np.linalg.norm(centres - pose[:3, 3], axis=1).min() < 0.25
        assert pose[:3, 2] @ c2w[src, :3, 2] > np.cos(np.deg2rad(30))


def test_old_schema_shards_are_refused(bench, tmp_path):
    from nerflocbench.dataset.schema import ShardError
    entry = json.loads((bench / "manifest.json").read_text())["shards"][0]
    old = tmp_path / "old.h5"
    shutil.copy(bench / entry["file"], old)
    with h5py.File(old, "r+") as f:
        f.attrs["schema_version"] = 1
    with pytest.raises(ShardError, match="schema version 1.*rebuild"):
        open_shard(old)


def test_build_like_takes_the_bench_configuration(bench, clips, tmp_path):
    """--like: new clips built with exactly the bench's configuration (same config hash);
    a model trained on a bench refuses shards of another configuration."""
    from nerflocbench.dataset.build_config import config_like
    from nerflocbench.io.synth import generate_clips
    new = generate_clips(tmp_path / "new", num_clips=1, seed=40, num_frames=12, width=60,
                         height=80, progress=False)
    out = tmp_path / "like"
    res = CliRunner().invoke(main, ["build", str(new[0]), "--out", str(out), "--like", str(bench),
                                    "--threads", "1"])
    assert res.exit_code == 0, res.output
    a = json.loads((bench / "manifest.json").read_text())
    b = json.loads((out / "manifest.json").read_text())
    assert a["config_hash"] == b["config_hash"] and a["config"] == b["config"]
    assert config_like(bench).hash() == a["config_hash"]
    res = CliRunner().invoke(main, ["build", str(new[0]), "--out", str(tmp_path / "x"),
                                    "--like", str(bench), "--views", "3"])
    assert res.exit_code != 0 and "--like" in res.output
    res = CliRunner().invoke(main, ["build", str(new[0]), "--out", str(tmp_path / "x"),
                                    "--like", str(bench), "--preset", "tiny"])
    assert res.exit_code == 2 and "--preset" in res.output
    # scoring across configurations
    from nerflocbench.training.checkpoint import check_bench_config
    check_bench_config({"bench_config_hash": a["config_hash"]}, out, "run/last.pt")
    with pytest.raises(NerfLocBenchError, match="build --like"):
        check_bench_config({"bench_config_hash": "0" * 64}, out, "run/last.pt")
