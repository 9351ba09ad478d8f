"""Atomic writes (nerflocbench.atomic): a temporary unique per process and call, renamed onto
the output; a failed write leaves neither a temporary nor a partial output. The writers of
shards, manifests, predictions, metrics and tracks all go through it."""

import json
import os
import threading

import h5py
import pytest

from nerflocbench.atomic import atomic_path, temporary_path, write_json_atomic
from nerflocbench.dataset import shard_checks, writer
from test_shards import ATTRS, fake_arrays


def _names(folder):
    return sorted(p.name for p in folder.iterdir())


def test_temporary_names_differ_between_calls_and_stay_beside_the_output(tmp_path):
    out = tmp_path / "metrics.json"
    a, b = temporary_path(out), temporary_path(out)
    assert a != b
    for tmp in (a, b):
        assert tmp.parent == tmp_path
        assert tmp.name.startswith(f"metrics.json.{os.getpid()}.") and tmp.name.endswith(".tmp")


def test_the_written_temporary_replaces_the_output(tmp_path):
    out = tmp_path / "a.txt"
    out.write_text("old")
    with atomic_path(out) as tmp:
        tmp.write_text("new")
        assert out.read_text() == "old"      # readers see the old file until the rename
    assert out.read_text() == "new" and _names(tmp_path) == ["a.txt"]


@pytest.mark.parametrize("existing", [False, True])
def test_a_failed_write_leaves_no_temporary_and_no_partial_output(tmp_path, existing):
    out = tmp_path / "a.txt"
    if existing:
        out.write_text("old")
    with pytest.raises(RuntimeError, match="disk full"):
        with atomic_path(out) as tmp:
            tmp.write_text("half of it")
            raise RuntimeError("disk full")
    assert _names(tmp_path) == (["a.txt"] if existing else [])
    if existing:
        assert out.read_text() == "old"


def test_an_unserialisable_document_writes_nothing(tmp_path):
    with pytest.raises(ValueError):
        write_json_atomic(tmp_path / "m.json", {"ap": float("nan")}, allow_nan=False)
    with pytest.raises(TypeError):
        write_json_atomic(tmp_path / "m.json", {"x": object()})
    assert _names(tmp_path) == []


def test_concurrent_writers_of_one_output_never_share_a_temporary(tmp_path):
    out = tmp_path / "predictions.json"
    docs = [{"writer": i, "views": list(range(2000))} for i in range(4)]
    errors = []

    def write(doc):
        try:
            for _ in range(20):
                write_json_atomic(out, doc)
        except Exception as exc:  # noqa: BLE001 - reported by the assertion below
            errors.append(exc)

    threads = [threading.Thread(target=write, args=(d,)) for d in docs]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert json.loads(out.read_text()) in docs           # one writer's whole document
    assert _names(tmp_path) == ["predictions.json"]


def test_a_shard_write_that_fails_midway_leaves_nothing(tmp_path, monkeypatch):
    real = h5py.Group.create_dataset
    calls = []

    def failing(self, name, *args, **kwargs):
        calls.append(name)
        if len(calls) == 3:
            raise OSError("disk full")
        return real(self, name, *args, **kwargs)

    monkeypatch.setattr(h5py.Group, "create_dataset", failing)
    with pytest.raises(OSError, match="disk full"):
        writer.write_shard(tmp_path / "a.h5", fake_arrays(), ATTRS)
    assert len(calls) == 3 and _names(tmp_path) == []
    monkeypatch.setattr(h5py.Group, "create_dataset", real)
    path = writer.write_shard(tmp_path / "a.h5", fake_arrays(), ATTRS)
    assert _names(tmp_path) == ["a.h5"] and shard_checks.validate_shard(path) == []


def test_metrics_predictions_and_track_writers_go_through_a_unique_temporary(tmp_path,
                                                                            monkeypatch):
    from nerflocbench.evaluation.predictions import write_predictions
    from nerflocbench.evaluation.scoring import _write_json
    from nerflocbench.evaluation.track import write_track
    with pytest.raises(ValueError):                    # NaN metrics are refused
        _write_json(tmp_path / "metrics.json", {"mAP": float("nan")})
    assert _names(tmp_path) == []
    replaced, real = [], os.replace

    def spy(src, dst):
        replaced.append((os.path.basename(src), os.path.basename(dst)))
        return real(src, dst)

    monkeypatch.setattr(os, "replace", spy)
    _write_json(tmp_path / "metrics.json", {"mAP": 0.5})
    write_predictions(tmp_path / "predictions.json", [{"shard": "c", "view": 0, "boxes": []}])
    write_track(tmp_path / "track.json", {"frames": []})
    names = ["metrics.json", "predictions.json", "track.json"]
    assert [d for _, d in replaced] == names
    for (src, dst) in replaced:
        assert src.startswith(f"{dst}.{os.getpid()}.") and src.endswith(".tmp"), src
    assert _names(tmp_path) == names


def test_temporaries_of_killed_writers_are_removed_by_name(tmp_path):
    from nerflocbench.atomic import remove_temporaries
    names = ["a.h5", "a.h5.123.deadbeef.tmp", "b.h5.9.0123abcd.tmp", "notes.txt.4.5.tmp",
             "plain.tmp"]
    for n in names:
        (tmp_path / n).write_text("x")
    gone = remove_temporaries(tmp_path, "*.h5")
    assert [p.name for p in gone] == ["a.h5.123.deadbeef.tmp", "b.h5.9.0123abcd.tmp"]
    assert _names(tmp_path) == ["a.h5", "notes.txt.4.5.tmp", "plain.tmp"]
    assert remove_temporaries(tmp_path / "missing") == []


def test_a_build_clears_what_a_killed_build_left(tmp_path):
    from nerflocbench.dataset.build import build
    from nerflocbench.errors import NerfLocBenchError
    out = tmp_path / "bench"
    (out / "shards").mkdir(parents=True)
    left = [out / "shards" / "c.h5.4242.0123abcd.tmp", out / "manifest.json.4242.89abcdef.tmp"]
    for p in left:
        p.write_text("partial")
    (out / "shards" / "keep.h5.txt").write_text("not a temporary")
    with pytest.raises(NerfLocBenchError, match="no clips"):
        build([], out, preset="tiny", progress=False)   # holds the folder's lock, then stops
    assert not any(p.exists() for p in left)
    assert _names(out / "shards") == ["keep.h5.txt"]


def test_a_named_temporary_keeps_the_outputs_name_and_leaves_nothing_behind(tmp_path):
    out = tmp_path / "field.pt"
    with atomic_path(out, keep_name=True) as tmp:
        assert tmp.name == "field.pt" and tmp.parent.parent == tmp_path
        tmp.write_bytes(b"new")
    assert out.read_bytes() == b"new" and _names(tmp_path) == ["field.pt"]
    with pytest.raises(RuntimeError):
        with atomic_path(out, keep_name=True) as tmp:
            tmp.write_bytes(b"half")
            raise RuntimeError("killed")
    assert out.read_bytes() == b"new" and _names(tmp_path) == ["field.pt"]


def test_remove_temporaries_clears_a_named_temporarys_folder(tmp_path):
    from nerflocbench.atomic import remove_temporaries
    left = temporary_path(tmp_path / "last.pt")
    left.mkdir()
    (left / "last.pt").write_bytes(b"half")
    (tmp_path / "last.pt").write_bytes(b"done")
    assert remove_temporaries(tmp_path, "last.pt") == [left]
    assert _names(tmp_path) == ["last.pt"]


def test_saved_fields_and_checkpoints_do_not_depend_on_a_temporary_name(tmp_path):
    """torch.save names its zip records after the file's stem: saved through a temporary of
    another name, two saves of the same state would differ."""
    import hashlib

    import torch

    from nerflocbench.nerf.field import GridField
    from nerflocbench.nerf.storage import save_field
    from nerflocbench.training.checkpoint import save_checkpoint
    torch.manual_seed(0)
    field = GridField([0.0, 0.0, 0.0], [1.0, 1.0, 1.0], res=4)
    digests = set()
    for i in range(2):
        digests.add(hashlib.sha256(save_field(field, tmp_path / f"f{i}").read_bytes()).digest())
    assert len(digests) == 1
    state = {"w": torch.arange(4.0)}
    for i in range(2):
        (tmp_path / f"c{i}").mkdir()
        save_checkpoint(tmp_path / f"c{i}" / "last.pt", state)
    a, b = ((tmp_path / f"c{i}" / "last.pt").read_bytes() for i in range(2))
    assert a == b
    import zipfile
    assert all(n.startswith("last/") for n in zipfile.ZipFile(tmp_path / "c0" / "last.pt").namelist())
