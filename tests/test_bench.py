"""A benchmark is opened once (issue 27): :class:`nerflocbench.dataset.bench.Bench`.

One ``score`` run reads ``manifest.json`` once (counted with an audit hook on ``open``) and the
ground truth of each split it scores or fits on once; the :class:`Bench` gives the one-line
errors of the verification for a bad folder, verifies once per need, and hands its manifest
to the readers below (the torch dataset, the hashes) without reading the file again.
"""

import json
import os
import sys
from collections import Counter
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner

from nerflocbench.cli import main
from nerflocbench.dataset import bench as bench_mod
from nerflocbench.dataset.bench import Bench
from nerflocbench.dataset.manifest import manifest_hash
from nerflocbench.dataset.schema import ShardError
from nerflocbench.dataset.torch_dataset import NeRFLocDataset
from nerflocbench.dataset.verify import verify_bench
from nerflocbench.hashing import file_sha256
from fixtures.fake_bench import make_fake_bench

torch.set_num_threads(1)

SPLITS = ["train", "train", "val", "test-scenes"]

#: Paths of ``manifest.json`` files opened while a test counts (:func:`_manifest_opens`).
_OPENED: list[str] | None = None


def _audit(event, args):
    if event == "open" and _OPENED is not None and args and isinstance(args[0], (str, bytes,
                                                                                 os.PathLike)):
        path = os.fsdecode(args[0])
        if os.path.basename(path) == "manifest.json":
            _OPENED.append(path)


sys.addaudithook(_audit)   # an audit hook cannot be removed: it counts only inside the helper


def _manifest_opens(fn):
    """(fn(), the manifest.json paths opened while it ran)."""
    global _OPENED
    _OPENED = []
    try:
        out = fn()
        return out, list(_OPENED)
    finally:
        _OPENED = None


@pytest.fixture(scope="module")
def fake(tmp_path_factory):
    return make_fake_bench(tmp_path_factory.mktemp("bench"), clips=4, views=5, splits=SPLITS,
                           seed=3)


@pytest.fixture(scope="module")
def checkpoint(fake, tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    res = CliRunner().invoke(main, ["train-model", "--bench", str(fake), "--preset", "tiny",
                                    "--epochs", "1", "--device", "cpu", "--out", str(out)])
    assert res.exit_code == 0, res.output
    return out / "last.pt"


# ------------------------------------------------------------------ one score, one read
def test_the_audit_hook_sees_a_manifest_read(fake):
    _, opened = _manifest_opens(lambda: json.loads((Path(fake) / "manifest.json").read_text()))
    assert opened == [str(Path(fake) / "manifest.json")]


def test_score_checkpoint_opens_the_manifest_once(fake, checkpoint, tmp_path):
    args = ["score", "--checkpoint", str(checkpoint), "--bench", str(fake), "--split",
            "test-scenes", "--out", str(tmp_path / "s"), "--device", "cpu", "--no-figures"]
    res, opened = _manifest_opens(lambda: CliRunner().invoke(main, args))
    assert res.exit_code == 0, res.output
    assert len(opened) == 1, opened


@pytest.mark.parametrize("method", ["prior", "gt-snapped"])
def test_score_of_a_reference_row_opens_the_manifest_once(fake, tmp_path, method):
    args = ["score", "--method", method, "--bench", str(fake), "--split", "test-scenes",
            "--out", str(tmp_path / "s"), "--no-figures"]
    res, opened = _manifest_opens(lambda: CliRunner().invoke(main, args))
    assert res.exit_code == 0, res.output
    assert len(opened) == 1, opened


def test_score_predictions_opens_the_manifest_once(fake, tmp_path):
    pred = tmp_path / "p" / "predictions.json"
    pred.parent.mkdir()
    views = [{"shard": "fake/batch-3/3", "view": 0, "boxes": []}]
    pred.write_text(json.dumps({"views": views}))
    args = ["score", "--predictions", str(pred), "--bench", str(fake), "--split",
            "test-scenes", "--out", str(tmp_path / "s"), "--no-figures"]
    res, opened = _manifest_opens(lambda: CliRunner().invoke(main, args))
    assert res.exit_code == 0, res.output
    assert len(opened) == 1, opened


def _train_model(fake, out, *more):
    return CliRunner().invoke(main, ["train-model", "--bench", str(fake), "--preset", "tiny",
                                     "--device", "cpu", "--out", str(out), *more])


def test_train_model_opens_the_manifest_once(fake, tmp_path):
    # verified, hashed, and read by the train and val datasets: one Bench, opened by the CLI
    res, opened = _manifest_opens(lambda: _train_model(fake, tmp_path / "r", "--epochs", "1"))
    assert res.exit_code == 0, res.output
    assert len(opened) == 1, opened


def test_a_resumed_train_model_opens_the_manifest_once(fake, checkpoint, tmp_path):
    import shutil
    shutil.copytree(checkpoint.parent, tmp_path / "r")
    res, opened = _manifest_opens(lambda: _train_model(fake, tmp_path / "r", "--epochs", "2",
                                                       "--resume"))
    assert res.exit_code == 0, res.output
    assert "resuming" in res.output
    assert len(opened) == 1, opened


def _count_ground_truth_reads(monkeypatch) -> Counter:
    """Count the ground-truth reads from shards (not the remembered ones), per split."""
    import nerflocbench.evaluation.ground_truth as gt_mod
    reads: Counter = Counter()
    real = gt_mod._read_ground_truth

    def counted(bench, split, exclude_poor_fits):
        reads[split] += 1
        return real(bench, split, exclude_poor_fits)

    monkeypatch.setattr(gt_mod, "_read_ground_truth", counted)
    return reads


@pytest.mark.parametrize("method, splits", [
    ("prior", {"test-scenes": 1, "train": 1}),          # scored on one, fitted on the other
    ("gt-snapped", {"test-scenes": 1}),
    ("geometric", {"test-scenes": 1, "train": 1, "val": 1}),   # sizes, thresholds, score
])
def test_a_score_reads_the_ground_truth_of_a_split_once(fake, tmp_path, monkeypatch, method,
                                                        splits):
    reads = _count_ground_truth_reads(monkeypatch)
    args = ["score", "--method", method, "--bench", str(fake), "--split", "test-scenes",
            "--out", str(tmp_path / "s"), "--no-figures"]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    assert dict(reads) == splits


def test_a_checkpoint_score_reads_the_ground_truth_once(fake, checkpoint, tmp_path,
                                                        monkeypatch):
    reads = _count_ground_truth_reads(monkeypatch)
    args = ["score", "--checkpoint", str(checkpoint), "--bench", str(fake), "--out",
            str(tmp_path / "s"), "--device", "cpu", "--no-figures"]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    assert dict(reads) == {"test-scenes": 1}


# ------------------------------------------------------------------ the Bench itself
def _verify_error(path) -> str:
    with pytest.raises(ShardError) as exc:
        verify_bench(path)
    return str(exc.value)


@pytest.mark.parametrize("content, expect", [
    (None, "no manifest.json; build the benchmark first"),
    ("{not json", "not valid JSON"),
    ("[1, 2]", "not a benchmark manifest (not a JSON object)"),
    ('{"format": "nerflocbench-manifest"}', "not a benchmark manifest (missing key"),
])
def test_a_bad_folder_gives_the_verifications_one_line(tmp_path, content, expect):
    if content is not None:
        (tmp_path / "manifest.json").write_text(content)
    for opening in (Bench.open, lambda p: Bench.of(p, ["test-scenes"])):
        with pytest.raises(ShardError) as exc:
            opening(tmp_path)
        line = str(exc.value)
        assert expect in line and "\n" not in line and str(tmp_path) in line
        assert line == _verify_error(tmp_path)


def test_the_command_line_says_the_same_line(tmp_path):
    res = CliRunner().invoke(main, ["score", "--method", "prior", "--bench", str(tmp_path),
                                    "--out", str(tmp_path / "s")])
    assert res.exit_code != 0
    assert res.output.strip().splitlines() == [
        f"Error: {tmp_path}: no manifest.json; build the benchmark first"]


def test_read_without_verifying_refuses_only_a_missing_or_broken_manifest(tmp_path):
    (tmp_path / "manifest.json").write_text('{"shards": []}')
    bench = Bench.read(tmp_path)                      # not a full manifest, but readable
    assert bench.entries == [] and bench.splits == {}
    with pytest.raises(ShardError, match="missing key"):
        bench.verify()


def test_verification_runs_once_per_need(fake, monkeypatch):
    calls = []
    real = bench_mod.verify_bench

    def counted(root, splits=None, **kw):
        calls.append((None if splits is None else tuple(splits), kw["checksums"]))
        return real(root, splits, **kw)

    monkeypatch.setattr(bench_mod, "verify_bench", counted)
    bench = Bench.open(fake, ["test-scenes", "train"], checksums=False)
    assert calls == [(("test-scenes", "train"), False)]
    assert Bench.of(bench, ["train"]) is bench                   # covered: not again
    bench.verify(["test-scenes"], checksums=False)
    assert len(calls) == 1
    bench.verify(["val"], checksums=False)                       # another split
    bench.verify(["train"], checksums=True)                      # more checks
    assert calls[1:] == [(("val",), False), (("train",), True)]
    bench.verify(None, checksums=True)                           # every shard
    bench.verify(["val", "train"], checksums=True)
    assert len(calls) == 4 and calls[3] == (None, True)


def test_what_a_bench_holds(fake):
    bench, opened = _manifest_opens(lambda: Bench.open(fake))
    assert len(opened) == 1
    doc = json.loads((Path(fake) / "manifest.json").read_text())
    assert bench.manifest == doc and bench.entries == doc["shards"]
    assert bench.splits == doc["splits"] and bench.config_hash == doc["config_hash"]
    assert bench.manifest_hash == manifest_hash(fake)
    assert bench.manifest_file_hash == file_sha256(Path(fake) / "manifest.json")
    entry = doc["shards"][0]
    assert bench.shard_path(entry["clip_id"]) == Path(fake) / entry["file"]
    assert bench.field_path(entry["clip_id"]) == (
        Path(fake) / "fields" / Path(entry["file"]).stem / "field.pt")
    assert bench.field_path(entry["clip_id"], "elsewhere") == (
        Path("elsewhere") / Path(entry["file"]).stem / "field.pt")
    assert os.fspath(bench) == str(fake) and Path(bench) == Path(fake) and str(bench) == str(fake)
    made = []
    assert bench.memo("k", lambda: made.append(1) or "v") == "v"
    assert bench.memo("k", lambda: made.append(1) or "w") == "v" and made == [1]


def test_readers_take_the_bench_without_reading_again(fake):
    from nerflocbench.dataset.manifest import is_manifest_hash, read_manifest
    bench = Bench.open(fake)
    (ds, same, hashed, old), opened = _manifest_opens(lambda: (
        NeRFLocDataset(bench, "train", streams=("fine",), modality="C"),
        read_manifest(bench), manifest_hash(bench),
        is_manifest_hash(bench.manifest_file_hash, bench)))
    assert opened == []
    assert ds.manifest is bench.manifest and same is bench.manifest
    assert ds.items == NeRFLocDataset(fake, "train", streams=("fine",), modality="C").items
    assert hashed == bench.manifest_hash and old
    assert not is_manifest_hash("0" * 64, bench)
    ds.close()


def test_config_like_reads_through_the_one_reader(fake):
    from nerflocbench.dataset.build_config import config_like
    bench = Bench.open(fake)
    like, opened = _manifest_opens(lambda: config_like(bench))
    assert opened == []                                   # the Bench's manifest, as read
    assert like.hash() == bench.config_hash == config_like(fake).hash()
