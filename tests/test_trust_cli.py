"""Trust, part 2 (issue 29): every command that writes a folder holds its lock; clip ids whose
file names cannot be written are refused before any work; every failure is one line naming
the file and what is wrong in it (warnings too, with no library chatter; the command line's
hints name its options); a checkpoint asking for a huge network is refused before anything
is allocated."""

from __future__ import annotations

import copy
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import click
import cv2
import h5py
import numpy as np
import pytest
import torch
from click.testing import CliRunner

from nerflocbench.cli import main
from nerflocbench.errors import NerfLocBenchError
from nerflocbench.locking import LOCK_NAME, FolderLock

torch.set_num_threads(1)

SPLITS = ["train", "train", "val", "test-scenes"]
INFO = {"num_samples": 16, "height": 24, "width": 18, "num_classes": 9}


#: The size of this file's fabricated bench (the ``bench`` fixture of conftest.py).
BENCH = dict(clips=4, views=3, splits=SPLITS, seed=5)


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    """A small synthetic Objectron clip folder (8 frames of 60 x 80)."""
    from nerflocbench.io.synth import generate_clips
    root = tmp_path_factory.mktemp("trust_clip")
    return Path(generate_clips(root, num_clips=1, seed=0, num_frames=8, width=60, height=80,
                               progress=False)[0])


def _run(args):
    """Invoke the CLI in this process; an error must have been handled by it (CliRunner's
    exception is then click's SystemExit)."""
    res = CliRunner().invoke(main, [str(a) for a in args])
    if res.exit_code != 0:
        assert type(res.exception) is SystemExit, repr(res.exception)
    return res


def _one_line(res) -> str:
    """The single line of a failed command: exit 1, exactly one non-empty line."""
    assert res.exit_code == 1, res.output
    lines = [line for line in res.output.splitlines() if line.strip()]
    assert len(lines) == 1, res.output
    assert lines[0].startswith("Error: "), lines[0]
    return lines[0]


def _checkpoint(path: Path, method: str = "nerfloc", **model) -> Path:
    """A checkpoint in the trainer's format (the tiny preset's untrained network), its
    stored model options then changed to ``model``."""
    from nerflocbench.training.checkpoint import CHECKPOINT_FORMAT
    from nerflocbench.training.config import TrainConfig, build_model
    cfg = TrainConfig(bench="b", method=method, preset="tiny").resolve()
    state = {"format": CHECKPOINT_FORMAT, "config": cfg, "info": dict(INFO),
             "model": build_model(cfg, INFO).state_dict()}
    state = copy.deepcopy(state)
    info = {k: model.pop(k) for k in list(model) if k in INFO}
    state["config"]["model"].update(model)
    state["info"].update(info)
    torch.save(state, path)
    return path


# --------------------------------------------------------------------------------------------
# 1. one writer per output folder
# --------------------------------------------------------------------------------------------
def _writer_args(kind: str, folder: Path, bench: Path, clip: Path, tmp_path: Path) -> list:
    """The command line of ``kind`` writing into ``folder`` (the folder its lock is on)."""
    if kind == "score":
        return ["score", "--method", "prior", "--bench", bench, "--no-figures", "--out", folder]
    if kind == "fit --out":
        return ["fit", clip, "--preset", "tiny", "--out", folder]
    if kind == "fit --fields-dir":   # the lock is the clip's own fit folder
        return ["fit", clip, "--preset", "tiny", "--fields-dir", folder.parent]
    if kind == "track":
        ckpt = tmp_path / "ckpt.pt"
        ckpt.write_bytes(b"not read: the lock comes first")
        return ["track", "--checkpoint", ckpt, "--clip", clip, "--no-overlay", "--out", folder]
    if kind == "leaderboard export":
        return ["leaderboard", "export", "--runs", bench, "--out", folder / "board.md"]
    if kind == "ablate":
        return ["ablate", "--bench", bench, "--preset", "tiny", "--out", folder]
    raise AssertionError(kind)


WRITERS = ["score", "fit --out", "fit --fields-dir", "track", "leaderboard export", "ablate"]


@pytest.mark.parametrize("kind", WRITERS)
def test_a_command_refuses_a_folder_another_writer_holds(kind, bench, clip, tmp_path,
                                                         monkeypatch):
    def no_fit(*a, **k):
        raise AssertionError("fitting started in a folder another writer holds")
    monkeypatch.setattr("nerflocbench.nerf.fit.fit_clip", no_fit)
    folder = tmp_path / "out"
    if kind == "fit --fields-dir":
        folder = tmp_path / "fields" / clip.name     # DIR/<the clip's shard stem>/
    with FolderLock(folder, "another writer"):
        res = _run(_writer_args(kind, folder, bench, clip, tmp_path))
        line = _one_line(res)
        assert line.startswith(f"Error: {folder} is in use by another writer (pid "
                               f"{os.getpid()})"), line
        assert sorted(p.name for p in folder.iterdir()) == [LOCK_NAME]   # nothing written
    assert not folder.exists()          # the holder made it; gone with its lock


def _dead_holder(folder: Path) -> None:
    """A lock of ``folder`` whose holder died without releasing it (as under kill -9)."""
    code = ("import os, sys; from nerflocbench.locking import FolderLock; "
            "FolderLock(sys.argv[1], 'score').acquire(); os._exit(0)")
    subprocess.run([sys.executable, "-c", code, str(folder)], check=True)
    assert (folder / LOCK_NAME).is_file()


@pytest.mark.parametrize("kind", ["score", "leaderboard export"])
def test_a_lock_left_by_a_dead_writer_is_taken_over(kind, bench, clip, tmp_path):
    folder = tmp_path / "out"
    runs = tmp_path / "runs"
    _run(["score", "--method", "prior", "--bench", bench, "--no-figures", "--out",
          runs / "prior"])
    _dead_holder(folder)
    args = _writer_args(kind, folder, bench, clip, tmp_path)
    if kind == "leaderboard export":
        args[3] = runs
    res = _run(args)
    assert res.exit_code == 0, res.output
    assert not (folder / LOCK_NAME).exists()
    assert (folder / ("board.md" if kind == "leaderboard export" else "metrics.json")).is_file()


def test_two_scores_into_one_folder_never_mix(bench, tmp_path):
    """The first writer still holds the folder: the second is refused and the folder keeps
    the first one's config.json and metrics.json (a process of its own here)."""
    out = tmp_path / "s"
    code = ("import sys, time; from nerflocbench.locking import FolderLock; "
            "lock = FolderLock(sys.argv[1], 'score').acquire(); print('held', flush=True); "
            "sys.stdin.read(); lock.release()")
    holder = subprocess.Popen([sys.executable, "-c", code, str(out)], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        line = _one_line(_run(["score", "--method", "prior", "--bench", bench, "--no-figures",
                               "--out", out]))
        assert f"{out} is in use by score (pid {holder.pid})" in line
        assert not (out / "metrics.json").exists() and not (out / "config.json").exists()
    finally:
        holder.communicate("")
    assert not out.exists()


# --------------------------------------------------------------------------------------------
# 2. clip ids whose file names cannot be written: refused before any fitting
# --------------------------------------------------------------------------------------------
#: The longest temporary name of a shard, past the clip's name: ".h5" then atomic.py's
#: ".<pid>.<8 hex>.tmp" with the largest pid Linux allows (4194304, 7 digits).
SHARD_SUFFIX = len(".h5") + len(".4194304.0123abcd.tmp")


def _no_fitting(monkeypatch):
    def fail(*a, **k):
        raise AssertionError("fitting started for a clip whose names cannot be written")
    monkeypatch.setattr("nerflocbench.nerf.fit_clip", fail)
    monkeypatch.setattr("nerflocbench.nerf.fit.fit_clip", fail)


def test_build_refuses_a_clip_id_too_long_for_its_shard_before_fitting(clip, tmp_path,
                                                                       monkeypatch):
    from nerflocbench.names import name_max
    _no_fitting(monkeypatch)
    limit = name_max(tmp_path)
    long = tmp_path / ("c" * (limit - SHARD_SUFFIX + 5))   # 236 characters on 255-byte names
    shutil.copytree(clip, long)
    out = tmp_path / "bench"
    line = _one_line(_run(["build", long, "--out", out, "--preset", "tiny", "--views", "1"]))
    assert line.startswith(f"Error: {long}: clip id 'ccc"), line
    assert f"({len(long.name)} characters) is too long for a file name" in line
    assert f"would be {limit + 5} bytes, over the {limit} bytes" in line
    assert not list((out / "shards").glob("*")) and not (out / "fields").exists()


def test_the_longest_clip_id_that_fits_is_accepted_and_one_more_refused(tmp_path):
    from nerflocbench.names import clip_shard_name
    from nerflocbench.names import check_clip_names, name_max
    most = name_max(tmp_path) - SHARD_SUFFIX
    ok = "a" * most
    check_clip_names([("src", ok)], tmp_path)                 # fits: no error
    assert clip_shard_name(ok) == ok + ".h5"                  # and its name is unchanged
    with pytest.raises(NerfLocBenchError, match=r"src: clip id 'a+\.\.\.' \("):
        check_clip_names([("src", ok + "a")], tmp_path)
    # fit --fields-dir writes no shard: only the folder name counts there
    check_clip_names([("src", ok + "a")], tmp_path, shards=False)


def test_fit_fields_dir_refuses_a_folder_name_too_long_before_fitting(clip, tmp_path,
                                                                      monkeypatch):
    """A folder name with a space gets a hash suffix in its shard stem (11 characters):
    a 250-character name then needs a 261-byte fit folder."""
    _no_fitting(monkeypatch)
    other = tmp_path / "ok"
    shutil.copytree(clip, other)
    long = tmp_path / ("d e" + "d" * 247)
    shutil.copytree(clip, long)
    fields = tmp_path / "fields"
    line = _one_line(_run(["fit", other, long, "--preset", "tiny", "--fields-dir", fields]))
    assert line.startswith(f"Error: {long}: clip id 'd ed"), line
    assert "its NeRF's folder name (fields/<name>/) would be 261 bytes" in line
    assert not fields.exists()      # refused before the first clip was fitted


# --------------------------------------------------------------------------------------------
# 3. one line naming the file and what is wrong in it
# --------------------------------------------------------------------------------------------
def _predictions(bench: Path, tmp_path: Path) -> dict:
    out = tmp_path / "prior"
    _run(["score", "--method", "prior", "--bench", bench, "--no-figures", "--out", out])
    doc = json.loads((out / "predictions.json").read_text())
    for v in doc["views"]:
        for b in v["boxes"]:
            b.pop("fitted_corners", None)
    return doc


@pytest.mark.parametrize("damage,words", [
    ("huge corners", ": views[0] (shard "),
    ("nested", ": JSON nested too deeply to be read (RecursionError)"),
    ("not utf-8", ": not UTF-8 text (byte 0xff at offset 11)"),
])
def test_a_broken_predictions_file_is_one_line_naming_it(damage, words, bench, tmp_path):
    path = tmp_path / "p.json"
    if damage == "huge corners":
        doc = _predictions(bench, tmp_path)
        doc["views"][0]["boxes"][0]["corners"][3] = [1e308, 0.0, 0.0]
        path.write_text(json.dumps(doc))
    elif damage == "nested":
        path.write_text("[" * 100_000 + "]" * 100_000)
    else:
        path.write_bytes(b'{"views": "\xff"}')
    line = _one_line(_run(["score", "--predictions", path, "--bench", bench, "--no-figures",
                           "--out", tmp_path / "s"]))
    assert line.startswith(f"Error: {path}{words}"), line
    if damage == "huge corners":
        assert "boxes[0].corners hold 1e+308 m, beyond the limit of 1e+06 m" in line


def test_a_deeply_nested_manifest_is_one_line_naming_it(bench, tmp_path):
    b = Path(shutil.copytree(bench, tmp_path / "b"))
    (b / "manifest.json").write_text("{\"a\": " * 50_000 + "1" + "}" * 50_000)
    for args in (["score", "--method", "prior", "--bench", b, "--no-figures", "--out",
                  tmp_path / "s"], ["inspect", b], ["validate", b]):
        res = _run(args)
        if args[0] == "validate":   # the problem, then the count
            assert res.exit_code == 1
            line, count = [x for x in res.output.splitlines() if x.strip()]
            assert count == f"Error: 1 problem(s) in {b}"
        else:
            line = _one_line(res).removeprefix("Error: ")
        assert line.startswith(f"{b / 'manifest.json'}: not valid JSON (maximum recursion "
                               f"depth"), line


@pytest.mark.parametrize("change", ["shards null", "entries not objects", "schema a string"])
def test_inspect_of_a_malformed_manifest_is_one_line_naming_it(change, bench, tmp_path):
    b = Path(shutil.copytree(bench, tmp_path / "b"))
    man = json.loads((b / "manifest.json").read_text())
    if change == "shards null":
        man["shards"] = None
    elif change == "entries not objects":
        man["shards"] = [1, "x"]
    else:
        man["shards"][0]["views"] = "3"
    (b / "manifest.json").write_text(json.dumps(man))
    line = _one_line(_run(["inspect", b]))
    assert line.startswith(f"Error: {b / 'manifest.json'}: "), line
    assert "TypeError" not in line or "cannot be summarised" in line, line


def test_train_model_on_nan_samples_names_the_shard(bench, tmp_path):
    from nerflocbench.hashing import file_sha256
    b = Path(shutil.copytree(bench, tmp_path / "b"))
    man = json.loads((b / "manifest.json").read_text())
    entry = next(e for e in man["shards"] if e["split"] == "train")
    with h5py.File(b / entry["file"], "r+") as f:
        f["views/fine/samples"][0, 0, 0, 0, 0] = np.nan
    entry["bytes"] = (b / entry["file"]).stat().st_size          # re-signed: only the
    entry["sha256"] = file_sha256(b / entry["file"])             # values are wrong
    (b / "manifest.json").write_text(json.dumps(man, indent=2))
    res = _run(["train-model", "--bench", b, "--preset", "tiny", "--epochs", "1", "--out",
                tmp_path / "run", "--device", "cpu"])
    line = res.output.strip().splitlines()[-1]
    assert res.exit_code == 1 and line.startswith(f"Error: {b / entry['file']}: view 0: "
                                                  f"fine_samples hold NaN or infinity"), line
    assert "LinAlgError" not in res.output


def test_a_broken_field_file_is_one_line_naming_it(clip, tmp_path):
    ckpt = _checkpoint(tmp_path / "ckpt.pt")
    field = tmp_path / "field.pt"
    field.write_bytes(np.random.default_rng(0).bytes(3000))
    line = _one_line(_run(["track", "--checkpoint", ckpt, "--clip", clip, "--field", field,
                           "--no-overlay", "--out", tmp_path / "t"]))
    assert line.startswith(f"Error: {field}: not a saved field ("), line


def _scene(folder: Path, frames: int = 3, missing: tuple[int, ...] = ()) -> Path:
    """A nerfstudio scene of ``frames`` 32 x 24 images (those in ``missing`` left out)."""
    (folder / "images").mkdir(parents=True)
    meta = {"fl_x": 30.0, "fl_y": 30.0, "cx": 16.0, "cy": 12.0, "w": 32, "h": 24, "frames": []}
    for i in range(frames):
        name = f"images/f{i}.png"
        if i not in missing:
            cv2.imwrite(str(folder / name), np.full((24, 32, 3), 40 * i, np.uint8))
        pose = np.eye(4)
        pose[:3, 3] = [0.1 * i, 0.0, 0.0]
        meta["frames"].append({"file_path": name, "transform_matrix": pose.tolist()})
    (folder / "transforms.json").write_text(json.dumps(meta))
    return folder


def test_a_library_warning_is_one_clean_line(tmp_path):
    """(A process of its own: pytest records warnings instead of showing them.)"""
    scene = _scene(tmp_path / "s", frames=3, missing=(1,))
    proc = subprocess.run([sys.executable, "-m", "nerflocbench.cli", "inspect", str(scene)],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.splitlines() == [
        f"warning: clip s: 1 of 3 frames have no image file (first: frames[1] "
        f"{scene / 'images' / 'f1.png'} does not exist): skipped"], proc.stderr


def test_a_broken_video_is_one_line_without_ffmpeg_chatter(clip, tmp_path):
    """FFmpeg writes its log straight onto the process's stderr: a process of its own."""
    broken = Path(shutil.copytree(clip, tmp_path / "c"))
    video = broken / "video.MOV"
    video.write_bytes(video.read_bytes()[:len(video.read_bytes()) // 2])  # moov at the end
    proc = subprocess.run([sys.executable, "-m", "nerflocbench.cli", "inspect", str(broken)],
                          capture_output=True, text=True,
                          env={k: v for k, v in os.environ.items()
                               if k != "OPENCV_FFMPEG_LOGLEVEL"})
    assert proc.returncode == 1
    assert proc.stderr.strip().splitlines() == [
        f"Error: clip c: cannot open video {video}: no 'moov' atom (the file is truncated?)"
    ], proc.stderr


def test_hints_on_the_command_line_name_its_options(clip, tmp_path):
    from nerflocbench.io import ClipFormatError, read_clip
    bare = Path(shutil.copytree(clip, tmp_path / "c"))
    (bare / "video.MOV").unlink()
    with pytest.raises(ClipFormatError, match=r"\(pass video=False to read"):
        read_clip(bare)                                   # the API names its argument
    line = _one_line(_run(["inspect", bare]))
    assert line == (f"Error: clip c: missing video {bare / 'video.MOV'} (inspect --no-video "
                    f"reads the annotation and geometry alone)")
    line = _one_line(_run(["fit", bare, "--preset", "tiny", "--out", tmp_path / "f"]))
    assert line == f"Error: clip c: missing video {bare / 'video.MOV'}"
    assert _run(["inspect", bare, "--no-video"]).exit_code == 0


@pytest.fixture
def broken_command(tmp_path):
    """``nerflocbench _read_it PATH``, a command of the group (as every real one is) that
    fails in a way nobody foresaw while reading PATH; removed afterwards."""
    @main.command("_read_it")
    @click.argument("path", type=click.Path(exists=True))
    def _read_it(path):
        raise TypeError("'NoneType' object is not subscriptable")
    try:
        yield
    finally:
        main.commands.pop("_read_it")


def test_an_unforeseen_failure_names_the_input_and_the_step(broken_command, tmp_path):
    target = tmp_path / "input.json"
    target.write_text("{}")
    line = _one_line(_run(["_read_it", target]))
    assert line == (f"Error: {target}: _read_it failed (TypeError: 'NoneType' object is not "
                    f"subscriptable) (nerflocbench --debug ... shows the traceback)")


def test_the_innermost_input_is_named():
    from nerflocbench.reporting import processing, unexpected_line
    with pytest.raises(KeyError) as e:
        with processing("bench", "scoring"), processing("bench/manifest.json", "reading"):
            raise KeyError("shards")
    assert unexpected_line(e.value) == "bench/manifest.json: reading failed (KeyError: 'shards')"


def test_a_data_loader_workers_error_is_its_own_one_line():
    from nerflocbench.cli import cli_message
    wrapped = ("Caught NerfLocBenchError in DataLoader worker process 0.\nOriginal Traceback "
               "(most recent call last):\n  File \"x.py\", line 1, in f\n    raise E\n"
               "nerflocbench.errors.NerfLocBenchError: b/shards/a.h5: view 2: rgb hold NaN\n")
    assert cli_message(wrapped) == "b/shards/a.h5: view 2: rgb hold NaN"


# --------------------------------------------------------------------------------------------
# 4. a checkpoint asking for a huge network: refused before any allocation
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("change,words", [
    ({"d_model": 10**6}, " (config.model): d_model = 1000000 is outside its limits 1..8192"),
    ({"height": 10**6}, " (info): height = 1000000 is outside its limits 1..16384"),
    ({"num_heads": "8"}, " (config.model): num_heads = '8' is not an integer"),
    # each within its limits, the product not: depth slices of 16000 x 16000 rays
    ({"height": 16000, "width": 16000, "tokens": "slice", "decoder": "queries",
      "slice_pool": 1}, ": its configuration asks for a network of "),
])
def test_a_checkpoint_asking_for_a_huge_network_is_refused(change, words, bench, tmp_path):
    ckpt = _checkpoint(tmp_path / "huge.pt", **change)
    for args in (["score", "--checkpoint", ckpt, "--bench", bench, "--no-figures", "--out",
                  tmp_path / "s"],
                 ["track", "--checkpoint", ckpt, "--clip", tmp_path, "--no-overlay",
                  "--out", tmp_path / "t"]):
        line = _one_line(_run(args))
        assert line.startswith(f"Error: {ckpt}{words}"), line


@pytest.mark.parametrize("method", ["nerfloc", "3detr", "detr3d", "cdpn"])
def test_the_constructors_refuse_a_huge_dimension_before_allocating(method):
    from nerflocbench.training.config import TrainConfig, method_options
    from nerflocbench.training.registry import METHODS
    options = method_options(method, TrainConfig(bench="b", method=method,
                                                 preset="tiny").resolve()["model"])
    with pytest.raises(NerfLocBenchError, match=rf"^{method} model options: d_model = "
                                                rf"1000000 is outside its limits 1\.\.8192"):
        METHODS[method]({**options, "d_model": 10**6}, INFO)


def test_the_limits_admit_every_preset_and_the_papers_sizes():
    from nerflocbench.limits import check_dimensions, check_network_size
    from nerflocbench.training.config import PRESETS, TrainConfig, build_model
    from nerflocbench.training.registry import METHODS
    paper = {"num_samples": 64, "height": 240, "width": 180, "num_classes": 9}
    for method in sorted(METHODS):
        for preset in PRESETS:
            cfg = TrainConfig(bench="b", method=method, preset=preset).resolve()
            check_dimensions({**cfg["model"], **paper}, f"{method} {preset}")
            check_network_size(lambda: build_model(cfg, paper), f"{method} {preset}")


def test_network_size_is_counted_on_the_meta_device():
    from nerflocbench.limits import MAX_ELEMENTS, check_network_size
    with pytest.raises(NerfLocBenchError, match=r"^x\.pt: its configuration asks for a network "
                                                r"of 2,000,020,000 parameter"):
        check_network_size(lambda: torch.nn.Linear(100_000, 20_000), "x.pt")  # 8 GB if real
    assert MAX_ELEMENTS < 2_000_020_000

    def reads_a_value():   # a constructor that reads a tensor's value cannot run on meta
        return torch.nn.Linear(int(torch.tensor(3.0).item()), 2)
    check_network_size(reads_a_value, "x.pt")          # not counted, not an error

    def fails():
        raise RuntimeError("something else")
    with pytest.raises(RuntimeError, match="something else"):
        check_network_size(fails, "x.pt")
