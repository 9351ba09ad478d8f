"""The one-command demo, end to end (slow: NeRF fits and four trainings)."""

import csv
import json

import pytest

from nerflocbench.demo import DemoConfig, run_demo


@pytest.mark.slow
def test_demo_writes_every_output(tmp_path):
    out = tmp_path / "demo"
    logs = []
    cfg = DemoConfig(num_clips=4, num_frames=24, epochs=2)   # seed 3 is in test-scenes
    # two lanes (processes) of one thread: the path the demo takes on a 2-core machine
    result = run_demo(out, cfg, threads=1, lanes=2, log=logs.append, progress=False)
    rows = list(csv.DictReader(open(out / "leaderboard.csv")))
    assert sorted(r["method"] for r in rows) == sorted(cfg.methods + cfg.references)
    prior = next(r for r in rows if r["method"] == "prior")
    for r in rows:       # every learned row shows its margin over the prior
        if r["method"] in cfg.methods:
            assert float(r["margin_mAP@0.1"]) == pytest.approx(
                float(r["mAP@0.1"]) - float(prior["mAP@0.1"]), abs=1e-9)
    for method in cfg.methods:
        run = out / "runs" / method
        for name in ("last.pt", "predictions.json", "metrics.json", "per_class.csv"):
            assert (run / name).is_file(), (method, name)
        metrics = json.loads((run / "metrics.json").read_text())
        assert metrics["split"] == "test-scenes" and metrics["num_views"] > 0
    assert (out / "bench" / "manifest.json").is_file()
    assert any("done." in line for line in logs)
    # a rerun (in one process) skips what is finished
    again = run_demo(out, cfg, threads=1, lanes=1, log=lambda s: None, progress=False)
    assert again["seconds"] < result["seconds"]


def test_demo_refuses_a_folder_of_another_configuration(tmp_path):
    from nerflocbench.demo import _check_config
    from nerflocbench.errors import NerfLocBenchError
    out = tmp_path / "d"
    _check_config(out, DemoConfig())
    assert json.loads((out / "demo_config.json").read_text())["categories"] == \
        ["cereal_box", "cup", "laptop"]
    _check_config(out, DemoConfig())                       # same configuration: resumes
    with pytest.raises(NerfLocBenchError, match="num_frames: 30 -> 12"):
        _check_config(out, DemoConfig(num_frames=12))
    other = tmp_path / "o"
    other.mkdir()
    (other / "mine.txt").write_text("x")
    with pytest.raises(NerfLocBenchError, match="not empty"):
        _check_config(other, DemoConfig())
    # the embedded default: every test-scenes clip's classes are trained on
    from nerflocbench.dataset.splits import split_of_clip
    cfg = DemoConfig()
    splits = [split_of_clip(f"synth_{cfg.seed + i:05d}") for i in range(cfg.num_clips)]
    assert splits.count("train") >= 8 and splits.count("val") >= 2
    assert splits.count("test-scenes") >= 2
    import numpy as np

    from nerflocbench.io.synth.scene import build_scene
    cats = {}
    for i, sp in enumerate(splits):   # the scene draw of build_synthetic_capture, no rendering
        rng = np.random.default_rng(np.random.SeedSequence(cfg.seed + i).spawn(3)[0])
        scene = build_scene(rng, num_objects=cfg.objects, category_pool=cfg.categories)
        assert sorted(o.category for o in scene.objects) == sorted(cfg.categories)  # balanced
        cats.setdefault(sp, set()).update(o.category for o in scene.objects)
    assert cats["test-scenes"] <= cats["train"] and cats["train"] == set(cfg.categories)


def test_demo_clips_are_the_same_from_two_processes_and_resume(tmp_path):
    import hashlib
    from nerflocbench.demo import _synth_resumable

    def digests(root):
        return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
                for p in sorted(root.rglob("*")) if p.is_file()}
    cfg = DemoConfig(num_clips=3, num_frames=6, width=60, height=80)
    one = _synth_resumable(tmp_path / "one", cfg, progress=False, lanes=1)
    two = _synth_resumable(tmp_path / "two", cfg, progress=False, lanes=2)
    assert [p.name for p in one] == [p.name for p in two] == \
        ["synth_00000", "synth_00001", "synth_00002"]
    want = digests(tmp_path / "one")
    assert len(want) >= 9 and digests(tmp_path / "two") == want
    (tmp_path / "two" / "synth_00001" / "video.MOV").unlink()   # an unfinished clip
    stamp = (tmp_path / "two" / "synth_00000" / "video.MOV").stat().st_mtime_ns
    _synth_resumable(tmp_path / "two", cfg, progress=False, lanes=2)
    assert digests(tmp_path / "two") == want
    assert (tmp_path / "two" / "synth_00000" / "video.MOV").stat().st_mtime_ns == stamp
