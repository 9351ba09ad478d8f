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
    result = run_demo(out, cfg, threads=2, log=logs.append, progress=False)
    rows = list(csv.DictReader(open(out / "leaderboard.csv")))
    assert sorted(r["method"] for r in rows) == sorted(cfg.methods)
    for method in cfg.methods:
        run = out / "runs" / method
        for name in ("last.pt", "predictions.json", "metrics.json", "per_class.csv"):
            assert (run / name).is_file(), (method, name)
        metrics = json.loads((run / "metrics.json").read_text())
        assert metrics["split"] == "test-scenes" and metrics["num_views"] > 0
    assert (out / "bench" / "manifest.json").is_file()
    assert any("done." in line for line in logs)
    # a rerun skips what is finished
    again = run_demo(out, cfg, threads=2, log=lambda s: None, progress=False)
    assert again["seconds"] < result["seconds"]
