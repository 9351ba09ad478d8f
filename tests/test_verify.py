"""The one verification of a benchmark (issue 29, "Trust, part 2"): `validate`, `score` and
`train-model` refuse the same benches, for the same reason, in one line naming the file.

Every case is a fabricated bench tampered with and then re-signed (the manifest's sizes and
checksums rewritten from the tampered shards), so that only the verification of values,
of the manifest's consistency or of the cache stands in the way."""

import json
import os
import shutil
import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from click.testing import CliRunner

from nerflocbench.cli import main
from nerflocbench.dataset import verify as verify_mod
from nerflocbench.dataset.schema import ShardError
from nerflocbench.dataset.verify import validate_bench
from nerflocbench.dataset.writer import write_shard
from nerflocbench.hashing import file_sha256

torch.set_num_threads(1)

SPLITS = ["train", "train", "val", "test-scenes"]


#: The size of this file's fabricated bench (the ``bench`` fixture of conftest.py).
BENCH = dict(clips=4, views=5, splits=SPLITS, seed=4)


@pytest.fixture
def b(bench, tmp_path):
    return Path(shutil.copytree(bench, tmp_path / "b"))


def _manifest(b: Path) -> dict:
    return json.loads((b / "manifest.json").read_text())


def _write_manifest(b: Path, man: dict) -> None:
    (b / "manifest.json").write_text(json.dumps(man, indent=2))


def _entry(b: Path, split: str) -> dict:
    return next(e for e in _manifest(b)["shards"] if e["split"] == split)


def _resign(b: Path) -> None:
    """The manifest's sizes and checksums rewritten from the shards as they are now."""
    man = _manifest(b)
    for e in man["shards"]:
        path = b / e["file"] if not os.path.isabs(e["file"]) else Path(e["file"])
        if path.is_file():
            e["bytes"] = path.stat().st_size
            e["sha256"] = file_sha256(path)
    _write_manifest(b, man)


def _edit(path: Path, name: str, fn) -> None:
    with h5py.File(path, "r+") as f:
        f[name][...] = fn(f[name][()])


def _rewrite(path: Path, fn) -> None:
    """Write the shard again through write_shard with ``fn(arrays, attrs)`` applied."""
    arrays, attrs = {}, {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda n, o: arrays.__setitem__(n, o[()])
                     if isinstance(o, h5py.Dataset) else None)
        for k, v in f.attrs.items():
            attrs[k] = [x.decode() if isinstance(x, bytes) else str(x) for x in v] \
                if isinstance(v, np.ndarray) and v.dtype.kind in "OSU" else v
    arrays["objects/category"] = [c.decode() if isinstance(c, bytes) else c
                                  for c in arrays["objects/category"]]
    for k in ("schema_version", "toolkit_version"):
        attrs.pop(k)
    fn(arrays, attrs)
    write_shard(path, arrays, attrs)


def _run(args):
    res = CliRunner().invoke(main, [str(a) for a in args])
    assert "Traceback" not in res.output, res.output
    return res


def _one_line_error(res) -> str:
    assert res.exit_code == 1, res.output
    lines = [line for line in res.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("Error: "), res.output
    return lines[0]


def _score(b: Path, tmp_path: Path):
    out = tmp_path / "scored"
    res = _run(["score", "--method", "oracle", "--bench", b, "--split", "test-scenes",
                "--no-figures", "--out", out])
    return res, out


def _train(b: Path, tmp_path: Path):
    out = tmp_path / "run"
    res = _run(["train-model", "--bench", b, "--preset", "tiny", "--epochs", 1, "--device",
                "cpu", "--out", out])
    return res, out


def _refused_by_all(b: Path, tmp_path: Path, *words, score=True, train=True) -> None:
    """`validate` lists the problem, `score` / `train-model` refuse in one line with it
    (nothing written), and the API's first problem is the line they print."""
    problems = validate_bench(b)
    assert problems and all(w in problems[0] for w in words), problems
    with pytest.raises(ShardError) as exc:
        verify_mod.verify_bench(b)
    assert str(exc.value) == problems[0]
    res = _run(["validate", b])
    assert res.exit_code == 1 and problems[0] in res.output, res.output
    for wanted, command in ((score, _score), (train, _train)):
        if not wanted:
            continue
        res, out = command(b, tmp_path)
        line = _one_line_error(res)
        assert all(w in line for w in words), line
        assert not out.exists()


def test_an_honest_bench_passes_without_a_word(bench, tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert validate_bench(bench) == []
        assert verify_mod.verify_bench(bench) == _manifest(bench)
    res = _run(["validate", bench])
    assert res.exit_code == 0 and res.output.strip() == f"{bench}: valid", res.output
    res, out = _score(bench, tmp_path)
    assert res.exit_code == 0, res.output
    assert "warning" not in res.output.lower()


# --------------------------------------------------------------------------------------------
# 1. score and train-model check the values validate checks
# --------------------------------------------------------------------------------------------
def _predictions(b: Path, tmp_path: Path) -> Path:
    """A predictions file of the test split's ground-truth boxes (read before any tampering)."""
    from nerflocbench.evaluation.reference import reference_predictions
    path = tmp_path / "mine" / "predictions.json"
    path.parent.mkdir()
    views = reference_predictions(b, "test-scenes", "oracle")
    path.write_text(json.dumps({"meta": {"method": "mine"}, "views": views}))
    return path


def test_nan_intrinsics_are_refused_not_dropped(b, tmp_path):
    """NaN in views/fine/K used to leave that clip's boxes out of the scoring silently."""
    pred = _predictions(b, tmp_path)
    test_file, train_file = b / _entry(b, "test-scenes")["file"], b / _entry(b, "train")["file"]
    for path in (test_file, train_file):
        _edit(path, "views/fine/K", lambda k: _nan_at(k, (0, 0, 0)))
    _resign(b)
    for args in (["--method", "oracle"], ["--predictions", pred]):
        res = _run(["score", *args, "--bench", b, "--no-figures", "--out", tmp_path / "o"])
        line = _one_line_error(res)
        assert str(test_file) in line and "views/fine/K has non-finite values" in line
        assert not (tmp_path / "o").exists()
    res, out = _train(b, tmp_path)
    line = _one_line_error(res)
    assert str(train_file) in line and "views/fine/K has non-finite values" in line
    assert not out.exists()
    assert any("views/fine/K has non-finite values" in p for p in validate_bench(b))


def _nan_at(arr, index):
    arr = arr.copy()
    arr[index] = np.nan
    return arr


@pytest.mark.parametrize("split, command", [("test-scenes", _score), ("train", _train)])
def test_category_ids_beyond_the_class_list_are_refused(b, tmp_path, split, command):
    """category_id + 100 used to add phantom classes ('104', ...) to the mean."""
    pred = _predictions(b, tmp_path)
    path = b / _entry(b, split)["file"]
    _edit(path, "objects/category_id", lambda ids: ids + 100)
    _resign(b)
    res, out = command(b, tmp_path)
    line = _one_line_error(res)
    assert str(path) in line and "objects/category_id 10" in line and "out of range" in line
    assert not out.exists()
    if split == "test-scenes":
        res = _run(["score", "--predictions", pred, "--bench", b, "--no-figures", "--out", out])
        assert _one_line_error(res) == line and not out.exists()


# --------------------------------------------------------------------------------------------
# 2. a manifest that disagrees with itself
# --------------------------------------------------------------------------------------------
def test_an_entry_split_other_than_the_split_lists_is_refused(b, tmp_path):
    man = _manifest(b)
    entry = next(e for e in man["shards"] if e["split"] == "test-scenes")
    entry["split"] = "train"          # the split lists still say test-scenes
    _write_manifest(b, man)
    _refused_by_all(b, tmp_path, str(b / "manifest.json"), repr(entry["clip_id"]),
                    "its entry says split 'train', the split lists say 'test-scenes'")


def test_a_clip_listed_twice_is_refused(b, tmp_path):
    man = _manifest(b)
    twice = next(e for e in man["shards"] if e["split"] == "test-scenes")
    man["shards"].append(dict(twice))
    _write_manifest(b, man)
    _refused_by_all(b, tmp_path, str(b / "manifest.json"), repr(twice["clip_id"]),
                    "more than one shard entry")


def test_a_clip_in_two_split_lists_is_refused(b, tmp_path):
    man = _manifest(b)
    cid = _entry(b, "test-scenes")["clip_id"]
    man["splits"]["train"].append(cid)
    _write_manifest(b, man)
    _refused_by_all(b, tmp_path, str(b / "manifest.json"), repr(cid),
                    "listed 2 times in the split lists")


def test_a_test_clip_marked_as_a_poor_fit_is_refused(b, tmp_path):
    """A poor fit is left out of scoring: a manifest cannot drop a clip by saying so."""
    man = _manifest(b)
    entry = next(e for e in man["shards"] if e["split"] == "test-scenes")
    entry["poor_fit"] = True
    man["poor_fits"] = [entry["clip_id"]]
    _write_manifest(b, man)
    _refused_by_all(b, tmp_path, str(b / entry["file"]), "poor_fit True", train=False)


@pytest.mark.parametrize("how", ["absolute", "dotdot", "symlink"])
def test_a_shard_file_outside_the_bench_is_refused(b, tmp_path, how):
    man = _manifest(b)
    entry = next(e for e in man["shards"] if e["split"] == "test-scenes")
    outside = tmp_path / "elsewhere" / "shards"
    outside.mkdir(parents=True)
    copy = Path(shutil.copy(b / entry["file"], outside / "x.h5"))
    if how == "absolute":
        entry["file"] = str(b.resolve() / entry["file"])       # the very shard, by an absolute path
        words = "an absolute path"
    elif how == "dotdot":
        entry["file"] = "../elsewhere/shards/x.h5"
        words = "climbing out with '..'"
    else:
        (b / entry["file"]).unlink()
        (b / entry["file"]).symlink_to(copy)
        words = "a symbolic link out of the benchmark"
    _write_manifest(b, man)
    _resign(b)                       # size and checksum those of the file named
    _refused_by_all(b, tmp_path, str(b / "manifest.json"), "not a relative path inside the "
                    "benchmark", words)


# --------------------------------------------------------------------------------------------
# 3. the cache of verified checksums is the user's, never the bench's
# --------------------------------------------------------------------------------------------
def _flip_a_sample(path: Path) -> None:
    """Change a sample value in place: the same size, other bytes, no value check's concern."""
    _edit(path, "views/fine/samples", lambda s: s + np.float16(0.25))


def test_a_cache_inside_the_bench_is_never_trusted(b, tmp_path, monkeypatch):
    monkeypatch.setenv(verify_mod.CACHE_ENV, str(tmp_path / "cache"))
    monkeypatch.setattr(verify_mod, "_RACY_SECONDS", 0.0)
    entry = _entry(b, "test-scenes")
    path = b / entry["file"]
    verify_mod.verify_bench(b)
    assert sorted(p.name for p in b.iterdir()) == ["manifest.json", "shards"]
    _flip_a_sample(path)
    assert path.stat().st_size == entry["bytes"]
    st = path.stat()                 # the record earlier versions kept in the bench, forged
    (b / verify_mod.LEGACY_CACHE_NAME).write_text(json.dumps({
        "format": "nerflocbench-verify-cache",
        "files": {entry["file"]: {"stat": [st.st_size, st.st_mtime_ns, st.st_ctime_ns,
                                           st.st_ino], "sha256": entry["sha256"]}}}))
    verify_mod._VERIFIED.clear()
    verify_mod._CHECKED.clear()
    res, out = _score(b, tmp_path)
    line = _one_line_error(res)
    assert str(path) in line and "checksum differs" in line


def test_the_users_cache_notices_a_change_with_the_old_modification_time(b, tmp_path,
                                                                       monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setenv(verify_mod.CACHE_ENV, str(cache))
    monkeypatch.setattr(verify_mod, "_RACY_SECONDS", 0.0)
    path = b / _entry(b, "test-scenes")["file"]
    verify_mod.verify_bench(b)
    doc = json.loads((cache / verify_mod.CACHE_NAME).read_text())
    assert str(path.resolve()) in doc["files"]         # keyed by the resolved path
    st = path.stat()
    _flip_a_sample(path)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))  # the modification time put back
    assert path.stat().st_mtime_ns == st.st_mtime_ns and path.stat().st_size == st.st_size
    verify_mod._VERIFIED.clear()
    with pytest.raises(ShardError, match="checksum differs"):
        verify_mod.verify_bench(b, ["test-scenes"])


def test_the_cache_folder_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.delenv(verify_mod.CACHE_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert verify_mod.cache_dir() == tmp_path / "xdg" / "nerflocbench"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert verify_mod.cache_dir() == tmp_path / "home" / ".cache" / "nerflocbench"
    monkeypatch.setenv(verify_mod.CACHE_ENV, str(tmp_path / "mine"))
    assert verify_mod.cache_dir() == tmp_path / "mine"


# --------------------------------------------------------------------------------------------
# 4. absurd finite values
# --------------------------------------------------------------------------------------------
def _set_fx(k):
    k = k.copy()
    k[:, 0, 0] = 1e-30
    return k


def _crop_to_one_pixel(arrays, attrs):
    for key in list(arrays):
        if key.endswith(("/samples", "/rgb", "/depth", "/opacity")):
            arrays[key] = arrays[key][:, :1, :1]


@pytest.mark.parametrize("tamper, words", [
    (lambda p: _edit(p, "views/fine/K", _set_fx), ["views/fine/K", "field of view"]),
    (lambda p: _rewrite(p, _crop_to_one_pixel), ["views are 1x1 pixels"]),
    (lambda p: _edit(p, "views/gt_corners", lambda g: g * np.float32(4e29)),
     ["views/gt_corners: a keypoint", "m from the camera"]),
    (lambda p: _edit(p, "objects/scale", lambda s: s * np.float32(1e6)),
     ["objects/scale: a box side of"]),
    (lambda p: _edit(p, "views/cam_to_world", lambda c: c * np.array([1, 1, -1, 1])[:, None]),
     ["views/cam_to_world: a rotation is a reflection"]),
])
@pytest.mark.parametrize("split", ["test-scenes", "train"])
def test_absurd_finite_values_are_refused(b, tmp_path, tamper, words, split):
    path = b / _entry(b, split)["file"]
    tamper(path)
    _resign(b)
    problems = validate_bench(b)
    assert problems and str(path) in problems[0] and all(w in problems[0] for w in words), \
        problems
    res, out = (_score if split == "test-scenes" else _train)(b, tmp_path)
    line = _one_line_error(res)
    assert line == f"Error: {problems[0]}"
    assert not out.exists()


# --------------------------------------------------------------------------------------------
# what the verification reads
# --------------------------------------------------------------------------------------------
def test_the_value_checks_never_read_the_sample_arrays_or_renders(bench, monkeypatch):
    read = []
    real = h5py.Dataset.__getitem__

    def spy(self, key):
        read.append(self.name)
        return real(self, key)

    monkeypatch.setattr(h5py.Dataset, "__getitem__", spy)
    verify_mod._CHECKED.clear()
    assert verify_mod.bench_problems(bench, checksums=False) == []
    assert read and "/views/fine/K" in read and "/views/gt_corners" in read
    big = [n for n in read if n.endswith(("/samples", "/rgb", "/depth", "/opacity"))]
    assert big == []


def test_the_library_readers_verify_values_and_manifest(b):
    from nerflocbench.evaluation.ground_truth import load_ground_truth
    path = b / _entry(b, "test-scenes")["file"]
    _edit(path, "views/fine/K", _set_fx)      # not re-signed: the values are what is refused
    with pytest.raises(ShardError, match="field of view"):
        load_ground_truth(b, "test-scenes")


def test_the_dataset_never_opens_a_shard_outside_the_bench(b, tmp_path, monkeypatch):
    from nerflocbench.dataset import torch_dataset
    man = _manifest(b)
    entry = next(e for e in man["shards"] if e["split"] == "train")
    shutil.copy(b / entry["file"], tmp_path / "x.h5")
    entry["file"] = "../x.h5"
    _write_manifest(b, man)
    opened = []
    monkeypatch.setattr(torch_dataset, "open_shard", lambda p: opened.append(p))
    with pytest.raises(ShardError, match=r"'\.\./x\.h5'.*not a relative path inside the "
                                         r"benchmark: a path climbing out with '\.\.'"):
        torch_dataset.NeRFLocDataset(b, "train")
    assert opened == []
