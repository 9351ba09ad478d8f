"""The ablation driver: the grid, training + scoring through the APIs, resumability, CLI."""

import json

import pytest
import torch
from click.testing import CliRunner

import nerflocbench.training.registry as registry
import nerflocbench.training.trainer as trainer
from nerflocbench.cli import main
from nerflocbench.apps.ablate import BASELINES, MODALITIES, ablation_grid, run_ablation
from fixtures.fake_bench import make_fake_bench

torch.set_num_threads(1)


def test_grid():
    rows, skipped = ablation_grid({"nerfloc"})
    assert skipped == list(BASELINES)
    assert [r.label for r in rows if r.group == "modality"] == list(MODALITIES)
    assert [(r.fusion, r.modality) for r in rows if r.group == "fusion"] == \
        [("attention", "X"), ("mlp", "X")]      # NeRF-Loc's default modality, the paper's
    assert [r.streams for r in rows if r.group == "streams"] == ["fine", "coarse", "both"]
    assert len(rows) == 12 and not [r for r in rows if r.group == "baselines"]
    rows, skipped = ablation_grid({"nerfloc", "cdpn"})
    assert skipped == ["3detr", "detr3d"]
    base = [(r.label, r.method, r.streams, r.modality) for r in rows if r.group == "baselines"]
    assert base == [("cdpn single-view", "cdpn", "fine", "X+C+D"),
                    ("cdpn multi-view", "cdpn", "both", "X+C+D")]


@pytest.fixture
def methods(monkeypatch):
    """The registry as the test wants it: nerfloc and a stand-in 'cdpn' (NeRF-Loc's builder),
    whatever baselines the tree registers meanwhile."""
    registry.load_methods()
    calls = []

    def cdpn(options, info):
        net = registry.METHODS["nerfloc"](options, info)
        if next(net.parameters()).device.type != "meta":   # load_model sizes it on meta first
            calls.append(options["streams"])
        return net

    reg = {"nerfloc": registry.METHODS["nerfloc"], "cdpn": cdpn}
    monkeypatch.setattr(registry, "METHODS", reg)
    # the stand-in reads NeRF-Loc's options (a run stores only those its method reads)
    monkeypatch.setitem(registry.METHOD_OPTIONS, "cdpn", registry.METHOD_OPTIONS["nerfloc"])
    return calls


def test_run_ablation_and_resume(tmp_path, methods, monkeypatch):
    bench = make_fake_bench(tmp_path / "bench", clips=3, views=5,
                            splits=["train", "val", "test-scenes"], seed=7)
    out = tmp_path / "ablate"
    logs = []
    res = run_ablation(bench, "tiny", out, "test-scenes", epochs=1, log=logs.append)
    rows = res["rows"]
    assert res["skipped"] == ["3detr", "detr3d"] and not res["failed"]
    assert len(rows) == 14
    assert any("skipping baselines not registered in METHODS: 3detr, detr3d" in l for l in logs)
    # the stand-in baseline was built for training and for scoring, in both modes
    assert methods == ["fine", "fine", "both", "both"]
    # X / attention / both appears in three groups and is trained once
    same = [r for r in rows if (r["modality"], r["fusion"], r["streams"], r["method"])
            == ("X", "attention", "both", "nerfloc")]
    assert len(same) == 3 and len({r["run"] for r in same}) == 1
    assert sorted(r["status"] for r in same) == ["trained"] * 3
    dirs = {r["run"] for r in rows}
    assert len(dirs) == 12  # 7 modalities + mlp + fine + coarse + 2 baseline modes
    for r in rows:
        assert 0.0 <= r["Average"] <= 1.0 and r["mAP@0.5"] is not None
        m = json.loads((out / r["run"] / "score-test-scenes-ranked" / "metrics.json").read_text())
        assert (m["modality"], m["fusion"], m["streams"], m["method"]) == \
            (r["modality"], r["fusion"], r["streams"], r["method"])
        assert m["average"] == r["Average"]
    table = (out / "ablation.md").read_text()
    assert "| modality | X+D |" in table and "| baselines | cdpn multi-view |" in table
    assert "skipped (not registered in the trainer's METHODS): 3detr, detr3d" in table
    assert (out / "ablation.csv").is_file() and (out / "ablation.json").is_file()

    # second call: every run is reused, nothing is trained or scored
    def no_train(*a, **k):
        raise AssertionError("trained again")

    monkeypatch.setattr(trainer, "train", no_train)
    again = run_ablation(bench, "tiny", out, "test-scenes", epochs=1, log=lambda *_: None)
    assert {r["status"] for r in again["rows"]} == {"reused"}
    assert [r["Average"] for r in again["rows"]] == [r["Average"] for r in rows]

    # a run whose scores were lost is scored again from its finished checkpoint only
    victim = next(r for r in rows if r["label"] == "C")
    (out / victim["run"] / "score-test-scenes-ranked" / "metrics.json").unlink()
    third = run_ablation(bench, "tiny", out, "test-scenes", epochs=1, log=lambda *_: None)
    status = {r["label"]: r["status"] for r in third["rows"]}
    assert status["C"] == "scored" and status["X"] == "reused"

    # another config (more epochs) is another run folder, never a resumed old one
    monkeypatch.undo()
    monkeypatch.setattr(registry, "METHODS", {"nerfloc": registry.METHODS["nerfloc"]})
    res2 = run_ablation(bench, "tiny", tmp_path / "ablate2", "test-scenes", epochs=2,
                        log=lambda *_: None)
    assert res2["skipped"] == list(BASELINES) and len(res2["rows"]) == 12
    assert not {r["run"] for r in res2["rows"]} & dirs

    # the CLI over the first folder with the same settings reuses everything
    monkeypatch.setattr(registry, "METHODS", {"nerfloc": registry.METHODS["nerfloc"],
                                              "cdpn": registry.METHODS["nerfloc"]})
    monkeypatch.setitem(registry.METHOD_OPTIONS, "cdpn", registry.METHOD_OPTIONS["nerfloc"])
    monkeypatch.setattr(trainer, "train", no_train)
    cli = CliRunner().invoke(main, ["ablate", "--bench", str(bench), "--preset", "tiny",
                                    "--out", str(out), "--epochs", "1"])
    assert cli.exit_code == 0, cli.output
    assert "finished earlier, reused" in cli.output and "| streams | coarse |" in cli.output
    assert "skipped (not registered in the trainer's METHODS): 3detr, detr3d" in cli.output


def test_a_failing_run_is_reported_not_fatal(tmp_path, monkeypatch):
    registry.load_methods()

    def broken(options, info):
        raise RuntimeError("cannot build")

    monkeypatch.setattr(registry, "METHODS", {"nerfloc": registry.METHODS["nerfloc"],
                                              "3detr": broken})
    monkeypatch.setattr("nerflocbench.apps.ablate.MODALITIES", ("X",))
    monkeypatch.setattr("nerflocbench.apps.ablate.FUSIONS", ("attention",))
    monkeypatch.setattr("nerflocbench.apps.ablate.STREAMS", ("both",))
    bench = make_fake_bench(tmp_path / "b", clips=2, views=5, splits=["train", "test-scenes"])
    res = run_ablation(bench, "tiny", tmp_path / "a", epochs=1, log=lambda *_: None)
    assert res["failed"] == ["3detr single-view", "3detr multi-view"]
    ok = [r for r in res["rows"] if r["method"] == "nerfloc"]
    assert ok and all(r["status"] == "trained" for r in ok)
    assert "| baselines | 3detr single-view | failed |" in res["table"]
    cli = CliRunner().invoke(main, ["ablate", "--bench", str(bench), "--preset", "tiny",
                                    "--out", str(tmp_path / "a"), "--epochs", "1"])
    assert cli.exit_code == 1 and "2 run(s) failed" in cli.output


def test_scores_of_the_old_manifest_hash_are_reused(tmp_path):
    """A metrics.json of format_version 1 (manifest_hash: the manifest file's sha256) counts
    as scored on this bench; another bench's hash does not."""
    from nerflocbench.dataset.manifest import manifest_hash
    from nerflocbench.hashing import file_sha256
    from nerflocbench.apps.ablate import _finished_scores
    bench = make_fake_bench(tmp_path / "b", clips=2, views=3, splits=["train", "test-scenes"])
    path = tmp_path / "metrics.json"
    doc = {"format_version": 1, "config_hash": "c", "split": "test-scenes",
           "protocol": "ranked", "manifest_hash": file_sha256(bench / "manifest.json")}
    path.write_text(json.dumps(doc))
    now = manifest_hash(bench)
    assert doc["manifest_hash"] != now
    assert _finished_scores(path, "c", "test-scenes", "ranked", now, bench) == doc
    assert _finished_scores(path, "other", "test-scenes", "ranked", now, bench) is None
    path.write_text(json.dumps({**doc, "manifest_hash": "f" * 64}))
    assert _finished_scores(path, "c", "test-scenes", "ranked", now, bench) is None


def test_ablate_opens_the_bench_once_and_reads_a_last_pt_once(tmp_path, monkeypatch, torch_loads):
    """One run (the patched grid's rows share it): its training and score see the one Bench
    (one manifest read); a finished last.pt without scores is read once, for the check and
    the score."""
    from test_bench import _manifest_opens
    registry.load_methods()
    monkeypatch.setattr(registry, "METHODS", {"nerfloc": registry.METHODS["nerfloc"]})
    monkeypatch.setattr("nerflocbench.apps.ablate.MODALITIES", ("X",))
    monkeypatch.setattr("nerflocbench.apps.ablate.FUSIONS", ("attention",))
    monkeypatch.setattr("nerflocbench.apps.ablate.STREAMS", ("both",))
    bench = make_fake_bench(tmp_path / "b", clips=3, views=3,
                            splits=["train", "val", "test-scenes"], seed=2)
    out = tmp_path / "a"
    res, opened = _manifest_opens(lambda: run_ablation(bench, "tiny", out, epochs=1,
                                                       log=lambda *_: None))
    assert {r["status"] for r in res["rows"]} == {"trained"} and len(opened) == 1, opened
    (run,) = [p for p in out.iterdir() if (p / "last.pt").is_file()]
    for metrics in run.glob("score-*/metrics.json"):
        metrics.unlink()
    del torch_loads[:]
    res = run_ablation(bench, "tiny", out, epochs=1, log=lambda *_: None)
    assert {r["status"] for r in res["rows"]} == {"scored"}   # rows of one run share it
    calls = [path for path, _ in torch_loads]
    assert calls == [str(run / "last.pt")], calls

