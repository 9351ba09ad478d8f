"""`nerflocbench build`: shards from synthetic clips, ground truth against the renders,
kill -9 and resume, --keep-going, determinism."""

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
from nerflocbench.dataset.manifest import validate_bench
from nerflocbench.dataset.shards import open_shard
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
    result = build([str(c) for c in clips], out, preset="tiny", threads=2, progress=False)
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
    from nerflocbench.dataset.build import PRESETS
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
        t = shard["views/fine/t"][()]
        assert np.allclose(np.diff(t), np.diff(t)[0], rtol=1e-4)
        assert shard.attrs["near"] <= t[0] and t[-1] < shard.attrs["far"]
        # ground truth = the clip's world boxes in the view's camera frame
        w2c = np.linalg.inv(clip.cam_to_world[fi])
        kp = clip.objects[0].keypoints_world()
        want = kp @ w2c[:3, :3].T + w2c[:3, 3]
        np.testing.assert_allclose(shard["views/gt_corners"][0, 0], want, atol=1e-5)
        assert shard.num_objects == len(clip.objects)  # out-of-view objects are kept


def test_views_option_overrides_the_preset(clips, tmp_path):
    from nerflocbench.dataset.shards import open_shard
    out = tmp_path / "b3"
    res = CliRunner().invoke(main, ["build", str(clips[0]), "--out", str(out), "--preset", "tiny",
                                    "--views", "3", "--nerf-preset", "tiny", "--threads", "2"])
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
           "--preset", "tiny", "--threads", "2"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    deadline = time.time() + 300
    while time.time() < deadline and not list((out / "shards").glob("*.h5")):
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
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
    assert [e["clip_id"] for e in manifest["shards"]] == [clips[0].name]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 1 and "broken_clip" in result.output
    assert "Traceback" not in result.output


def test_ray_executor_matches_local(bench, clips, tmp_path):
    pytest.importorskip("ray", reason="the ray extra is part of the test install; install nerflocbench[ray]")
    out = tmp_path / "ray"
    result = build([str(clips[0])], out, preset="tiny", threads=2, executor="ray", workers=1,
                   progress=False)
    assert result["built"] == 1 and not result["failed"]
    name = json.loads((out / "manifest.json").read_text())["shards"][0]["file"]
    a, b = _arrays(bench / name), _arrays(out / name)
    for key in a:
        if key != "attrs":
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
