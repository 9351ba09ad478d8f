"""The one-command demo, end to end (slow: NeRF fits and four trainings)."""

import csv
import json

import pytest

from nerflocbench.demo import DemoConfig, run_demo


@pytest.mark.slow
def test_demo_writes_every_output(tmp_path):
    out = tmp_path / "demo"
    logs = []
    cfg = DemoConfig(split_clips=(1, 1, 1), num_frames=24, epochs=2)   # seeds 0, 2, 5
    # two lanes (processes) of one thread: the path the demo takes on a 2-core machine
    run_demo(out, cfg, threads=1, lanes=2, log=logs.append, progress=False)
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
    # a rerun (in one process) skips what is finished: no checkpoint is written again
    stamps = {p: p.stat().st_mtime_ns for p in (out / "runs").rglob("last.pt")}
    run_demo(out, cfg, threads=1, lanes=1, log=lambda s: None, progress=False)
    assert {p: p.stat().st_mtime_ns for p in (out / "runs").rglob("last.pt")} == stamps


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
    from nerflocbench.demo import demo_clip_seeds
    cfg = DemoConfig()
    seeds = demo_clip_seeds(cfg)
    splits = [split_of_clip(f"synth_{s:05d}", cfg.fractions) for s in seeds]
    counts = tuple(splits.count(s) for s in ("train", "val", "test-scenes"))
    assert counts == cfg.split_clips and cfg.split_clips[1] >= 4 and cfg.split_clips[2] >= 6
    assert seeds == list(range(20))      # the default demo's clips: seeds 0..19
    import numpy as np

    from nerflocbench.io.synth.scene import build_scene
    cats = {}
    for seed, sp in zip(seeds, splits):   # the scene draw of build_synthetic_capture, no rendering
        rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(3)[0])
        scene = build_scene(rng, num_objects=cfg.objects, category_pool=cfg.categories)
        assert sorted(o.category for o in scene.objects) == sorted(cfg.categories)  # balanced
        cats.setdefault(sp, set()).update(o.category for o in scene.objects)
    assert cats["test-scenes"] <= cats["train"] and cats["train"] == set(cfg.categories)


@pytest.mark.parametrize("data_seed", [7, 100, 1234])
def test_every_data_seed_fills_the_split_quotas(data_seed):
    from nerflocbench.dataset.splits import split_of_clip
    from nerflocbench.demo import demo_clip_seeds, demo_config
    cfg = demo_config("easy", data_seed=data_seed)
    seeds = demo_clip_seeds(cfg)
    assert seeds[0] == data_seed and seeds == sorted(set(seeds))
    splits = [split_of_clip(f"synth_{s:05d}", cfg.fractions) for s in seeds]
    assert tuple(splits.count(s) for s in ("train", "val", "test-scenes")) == cfg.split_clips
    fixed = demo_config("easy", data_seed=data_seed, num_clips=5)
    assert demo_clip_seeds(fixed) == list(range(data_seed, data_seed + 5))


def test_suites_are_one_preset_table():
    """The suites (nerflocbench/presets.py's PresetTable of DemoConfig, named by suite):
    easy is DemoConfig's defaults; hard draws every class with the demo's as targets;
    overrides are checked by name and type, each a one-line error."""
    from nerflocbench.demo import DEMO_CATEGORIES, SUITES, demo_config
    from nerflocbench.errors import NerfLocBenchError
    assert SUITES.names() == ("easy", "hard")
    assert demo_config() == demo_config("easy") == DemoConfig()
    assert demo_config("hard") == DemoConfig(suite="hard", categories=None, objects=None,
                                             targets=DEMO_CATEGORIES, min_targets=2,
                                             split_clips=(27, 4, 7), epochs=20)
    assert demo_config("hard", epochs=3).epochs == 3 and SUITES["hard"].epochs == 20
    with pytest.raises(NerfLocBenchError, match="^unknown suite 'medium'; choose one of "
                                                "easy, hard$"):
        demo_config("medium")
    with pytest.raises(NerfLocBenchError, match="^suite 'easy': unknown field.*'epoch'"):
        demo_config("easy", epoch=3)
    with pytest.raises(NerfLocBenchError, match="^suite 'hard': epochs must be int | None"):
        demo_config("hard", epochs="3")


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


def test_a_demo_reuses_the_clips_and_shards_of_another(tmp_path):
    """reuse_demo_inputs links in the clips of the demo's seeds that another demo folder holds,
    with their shards and fields (the same files: hard links), and refuses a folder whose clips
    are drawn otherwise."""
    from nerflocbench.dataset.layout import BenchLayout
    from nerflocbench.demo import _check_config, _synth_resumable, reuse_demo_inputs
    from nerflocbench.errors import NerfLocBenchError
    small = DemoConfig(num_clips=2, num_frames=6, width=60, height=80)
    src = tmp_path / "src"
    _check_config(src, small)
    _synth_resumable(src / "clips", small, progress=False)
    layout = BenchLayout(src / "bench")
    shard = layout.shard_path("synth_00000")          # a stand-in: only its bytes are linked
    shard.parent.mkdir(parents=True)
    shard.write_bytes(b"shard")
    layout.field_dir(shard).mkdir(parents=True)
    (layout.field_dir(shard) / "field.pt").write_bytes(b"field")
    (src / "clips" / "synth_00001" / "video.MOV").unlink()      # an unfinished source clip

    larger = DemoConfig(num_clips=3, num_frames=6, width=60, height=80, epochs=5)
    dst = tmp_path / "dst"
    _check_config(dst, larger)
    assert reuse_demo_inputs(src, dst, larger) == 1
    mine = dst / "clips" / "synth_00000" / "video.MOV"
    assert mine.stat().st_ino == (src / "clips" / "synth_00000" / "video.MOV").stat().st_ino
    out = BenchLayout(dst / "bench")
    assert out.shard_path("synth_00000").read_bytes() == b"shard"
    assert (out.field_dir(out.shard_path("synth_00000")) / "field.pt").read_bytes() == b"field"
    assert not (dst / "clips" / "synth_00001").exists()        # made anew by the demo
    assert reuse_demo_inputs(src, dst, larger) == 0           # nothing taken twice
    with pytest.raises(NerfLocBenchError, match=r"not this demo's \(num_frames: 6 -> 8\)"):
        reuse_demo_inputs(src, tmp_path / "x", DemoConfig(num_clips=3, num_frames=8,
                                                          width=60, height=80))
    with pytest.raises(NerfLocBenchError, match="no demo"):
        reuse_demo_inputs(tmp_path / "nothing", dst, larger)
