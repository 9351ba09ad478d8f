"""Trust (issue 14): `validate` checks values, `score` / `train-model` check what they read
(manifest schema version, shard checksums, finite ground truth), `score --out` never
overwrites its input, `train-model --resume` refuses another configuration."""

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from click.testing import CliRunner

from nerflocbench.cli import main
from nerflocbench.hashing import file_sha256
from nerflocbench.errors import NerfLocBenchError

torch.set_num_threads(1)

SPLITS = ["train", "train", "val", "test-scenes"]


#: The size of this file's fabricated bench (the ``bench`` fixture of conftest.py).
BENCH = dict(clips=4, views=5, splits=SPLITS, seed=4)


def _copy(bench, tmp_path) -> Path:
    return Path(shutil.copytree(bench, tmp_path / "b"))


def _manifest(b: Path) -> dict:
    return json.loads((b / "manifest.json").read_text())


def _entry(b: Path, split: str) -> dict:
    return next(e for e in _manifest(b)["shards"] if e["split"] == split)


def _resign(b: Path) -> None:
    """Rewrite the manifest's sizes and checksums from the shards as they are now (so that
    only the values, not the checksums, are wrong)."""
    man = _manifest(b)
    for e in man["shards"]:
        e["bytes"] = (b / e["file"]).stat().st_size
        e["sha256"] = file_sha256(b / e["file"])
    (b / "manifest.json").write_text(json.dumps(man, indent=2))


def _run(args):
    res = CliRunner().invoke(main, [str(a) for a in args])
    assert "Traceback" not in res.output, res.output
    return res


def _one_line_error(res) -> str:
    assert res.exit_code == 1, res.output
    lines = [line for line in res.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("Error: "), res.output
    return lines[0]


def _snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): (p.read_bytes(), p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _score_oracle(b: Path, out: Path, split: str = "test-scenes"):
    return _run(["score", "--method", "oracle", "--bench", b, "--split", split,
                 "--no-figures", "--out", out])


# --------------------------------------------------------------------------------------------
# 1. validate checks values
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name, index, value", [
    ("views/gt_corners", (0, 0, 3, 1), np.nan),
    ("views/gt_visibility", (1, 0), np.inf),
    ("objects/scale", (0, 2), -np.inf),
])
def test_validate_refuses_nonfinite_ground_truth(bench, tmp_path, name, index, value):
    from nerflocbench.dataset.shard_checks import validate_shard
    b = _copy(bench, tmp_path)
    shard = b / _entry(b, "test-scenes")["file"]
    with h5py.File(shard, "r+") as f:
        arr = f[name][()]
        arr[index] = value
        f[name][...] = arr
    _resign(b)
    problems = validate_shard(shard)
    assert any(name in p and "non-finite" in p for p in problems), problems
    res = _run(["validate", b])
    assert res.exit_code == 1
    assert f"{shard.name}: {name} has non-finite values" in res.output, res.output


def test_validate_refuses_a_manifest_view_count_that_disagrees(bench, tmp_path):
    b = _copy(bench, tmp_path)
    assert _run(["validate", b]).exit_code == 0
    man = _manifest(b)
    entry = man["shards"][1]
    entry["views"] += 1
    (b / "manifest.json").write_text(json.dumps(man, indent=2))
    res = _run(["validate", b])
    assert res.exit_code == 1
    assert (f"{entry['file']}: manifest.json lists {entry['views']} views, the shard has "
            f"{entry['views'] - 1}") in res.output, res.output


# --------------------------------------------------------------------------------------------
# 2. score and train-model check what they read
# --------------------------------------------------------------------------------------------
def test_score_refuses_a_shard_changed_after_the_build(bench, tmp_path):
    b = _copy(bench, tmp_path)
    assert _score_oracle(b, tmp_path / "ok").exit_code == 0
    entry = _entry(b, "test-scenes")
    with h5py.File(b / entry["file"], "r+") as f:  # same size, other bytes
        s = f["views/fine/samples"][0]
        s[0, 0, 0, 3] += 1.0
        f["views/fine/samples"][0] = s
    assert (b / entry["file"]).stat().st_size == entry["bytes"]
    line = _one_line_error(_score_oracle(b, tmp_path / "o"))
    assert str(b / entry["file"]) in line and "checksum" in line
    assert not (tmp_path / "o").exists()


def test_score_refuses_a_shard_of_another_size(bench, tmp_path):
    b = _copy(bench, tmp_path)
    entry = _entry(b, "test-scenes")
    with open(b / entry["file"], "ab") as fh:
        fh.write(b"\0" * 16)
    line = _one_line_error(_score_oracle(b, tmp_path / "o"))
    assert str(b / entry["file"]) in line and "size" in line


@pytest.mark.parametrize("version, words", [(1, "rebuild"), (99, "upgrade")])
def test_score_refuses_another_manifest_schema_version(bench, tmp_path, version, words):
    b = _copy(bench, tmp_path)
    man = _manifest(b)
    man["schema_version"] = version
    (b / "manifest.json").write_text(json.dumps(man, indent=2))
    line = _one_line_error(_score_oracle(b, tmp_path / "o"))
    assert str(b / "manifest.json") in line and f"schema version {version}" in line
    assert words in line


def test_score_refuses_nonfinite_ground_truth(bench, tmp_path):
    from nerflocbench.evaluation.ground_truth import load_ground_truth
    b = _copy(bench, tmp_path)
    entry = _entry(b, "test-scenes")
    with h5py.File(b / entry["file"], "r+") as f:
        gt = f["views/gt_corners"][()]
        gt[2, 0, 5, 2] = np.nan
        f["views/gt_corners"][...] = gt
    _resign(b)  # checksums agree: the values themselves are refused
    line = _one_line_error(_score_oracle(b, tmp_path / "o"))
    assert str(b / entry["file"]) in line and "views/gt_corners has non-finite values" in line
    with pytest.raises(NerfLocBenchError, match="views/gt_corners has non-finite values"):
        load_ground_truth(b, "test-scenes")


def test_train_model_refuses_a_changed_shard(bench, tmp_path):
    b = _copy(bench, tmp_path)
    entry = _entry(b, "train")
    with h5py.File(b / entry["file"], "r+") as f:
        gt = f["views/gt_corners"][()]
        gt[0, 0, 0, 0] += 0.5
        f["views/gt_corners"][...] = gt
    out = tmp_path / "run"
    line = _one_line_error(_run(["train-model", "--bench", b, "--preset", "tiny", "--epochs", 1,
                                 "--device", "cpu", "--out", out]))
    assert str(b / entry["file"]) in line and "checksum" in line
    assert not out.exists()


def test_verification_is_cached_and_notices_changes(bench, tmp_path, monkeypatch):
    from nerflocbench import hashing as hashing_mod
    from nerflocbench.dataset import verify as verify_mod
    b = _copy(bench, tmp_path)
    cache = tmp_path / "cache"
    monkeypatch.setenv(verify_mod.CACHE_ENV, str(cache))
    monkeypatch.setattr(verify_mod, "_RACY_SECONDS", 0.0)
    calls = []
    real = hashing_mod.file_sha256

    def counting(path):
        calls.append(Path(path).name)
        return real(path)

    monkeypatch.setattr(hashing_mod, "file_sha256", counting)
    verify_mod.verify_bench(b)
    assert len(calls) == 4                          # every shard hashed once
    verify_mod.verify_bench(b, ["test-scenes"])
    verify_mod.verify_bench(b)
    assert len(calls) == 4                          # then remembered in this process
    verify_mod._VERIFIED.clear()
    verify_mod.verify_bench(b)
    assert len(calls) == 4                          # and across processes (the user's cache)
    assert (cache / verify_mod.CACHE_NAME).is_file()
    assert sorted(p.name for p in b.iterdir()) == ["manifest.json", "shards"]  # not the bench
    # only the shards of the asked splits are read
    test_file = b / _entry(b, "test-scenes")["file"]
    with h5py.File(b / _entry(b, "train")["file"], "r+") as f:
        f["views/up"][0] = f["views/up"][0] * -1.0
    verify_mod.verify_bench(b, ["test-scenes"])
    with pytest.raises(verify_mod.ShardError, match="checksum"):
        verify_mod.verify_bench(b, ["train"])
    assert test_file.name not in calls[4:]


# --------------------------------------------------------------------------------------------
# 3. score --out never overwrites its input
# --------------------------------------------------------------------------------------------
def test_score_out_never_overwrites_the_predictions_file(bench, tmp_path):
    from nerflocbench.evaluation.reference import reference_predictions
    folder = tmp_path / "mine"
    folder.mkdir()
    pred = folder / "predictions.json"
    views = reference_predictions(bench, "test-scenes", "oracle")
    pred.write_text(json.dumps({"meta": {"method": "mine"}, "views": views}, indent=3))
    before = pred.read_bytes()
    for out in (folder, tmp_path / "mine" / ".." / "mine"):
        line = _one_line_error(_run(["score", "--predictions", pred, "--bench", bench,
                                     "--no-figures", "--out", out]))
        assert "--predictions" in line and "--out" in line
        assert pred.read_bytes() == before
        assert sorted(p.name for p in folder.iterdir()) == ["predictions.json"]
    link = tmp_path / "link"
    link.symlink_to(folder, target_is_directory=True)
    _one_line_error(_run(["score", "--predictions", pred, "--bench", bench, "--no-figures",
                          "--out", link]))
    assert pred.read_bytes() == before
    # elsewhere is fine
    res = _run(["score", "--predictions", pred, "--bench", bench, "--no-figures",
                "--out", tmp_path / "scored"])
    assert res.exit_code == 0, res.output
    assert pred.read_bytes() == before and (tmp_path / "scored" / "metrics.json").is_file()


# --------------------------------------------------------------------------------------------
# 4. train-model --resume refuses another configuration
# --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def stopped_run(bench, tmp_path_factory):
    out = tmp_path_factory.mktemp("resume") / "run"
    args = ["train-model", "--bench", bench, "--preset", "tiny", "--epochs", 2, "--batch-size",
            4, "--device", "cpu", "--out", out, "--stop-after", 1]
    res = _run(args)
    assert res.exit_code == 0, res.output
    return out, args


@pytest.mark.parametrize("change, keys", [
    (["--preset", "default"], ["preset"]),
    (["--modality", "X+D"], ["model.modality"]),
    (["--method", "trust-test"], ["method"]),
    (["--fusion", "mlp", "--seed", "3"], ["model.fusion", "seed"]),
    (["--batch-size", "2"], ["train.batch_size"]),
])
def test_resume_refuses_another_configuration(stopped_run, change, keys, monkeypatch):
    from nerflocbench.training import registry
    monkeypatch.setitem(registry.METHODS, "trust-test", registry.METHODS["nerfloc"])
    out, args = stopped_run
    before = _snapshot(out)
    args = list(args)
    for i in range(0, len(change), 2):  # replace the option where it is given, else add it
        if change[i] in args:
            args[args.index(change[i]) + 1] = change[i + 1]
        else:
            args += change[i:i + 2]
    line = _one_line_error(_run(args + ["--resume"]))
    assert "--resume" in line
    for key in keys:
        assert key in line
    assert _snapshot(out) == before  # config.json, last.pt, metrics.jsonl untouched


def test_resume_with_the_same_configuration_continues(bench, tmp_path):
    from nerflocbench.training.trainer import TrainConfig, train
    cfg = dict(bench=str(bench), out=str(tmp_path / "r"), preset="tiny", epochs=2,
               progress=False)
    train(TrainConfig(**cfg, stop_after=1), log=lambda *_: None)
    with pytest.raises(NerfLocBenchError, match="model.streams"):
        train(TrainConfig(**cfg, resume=True, streams="fine"), log=lambda *_: None)
    # more epochs is not another configuration: it continues the run
    res = train(TrainConfig(**{**cfg, "epochs": 3}, resume=True), log=lambda *_: None)
    assert res["epoch"] == 3
    saved = json.loads((tmp_path / "r" / "config.json").read_text())
    assert saved["config"]["train"]["epochs"] == 3
