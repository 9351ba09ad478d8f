"""Outputs that cannot be mixed (issue 14): a finished shard is reused only under the same
configuration, a partial rebuild merges the manifest, shard names are unique per clip id, one
writer per output folder (a dead holder's lock is taken over), temporary files unique per
process, and an output folder inside the inputs is never read as a clip."""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from nerflocbench.cli import main
from nerflocbench.dataset.build import build
from nerflocbench.dataset.reader import open_shard
from nerflocbench.dataset.verify import validate_bench

#: Two clip folders whose names differ only in a non-ASCII letter.
NAMES = ("cam ü 1", "cam é 1")
VIEWS = 2  # the bench's views per clip (the tiny preset's are 6)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """(input root, the two clip folders): tiny synthetic clips renamed to NAMES."""
    from nerflocbench.io.synth import generate_clips
    root = tmp_path_factory.mktemp("inputs")
    made = generate_clips(tmp_path_factory.mktemp("gen"), num_clips=2, seed=5, num_frames=8,
                          width=48, height=64, progress=False)
    folders = []
    for src, name in zip(made, NAMES):
        shutil.move(str(src), str(root / name))
        folders.append(root / name)
    return root, folders


@pytest.fixture(scope="module")
def bench(inputs):
    """Both clips built with the tiny preset and 2 views into ``<input root>/bench``."""
    root, folders = inputs
    out = root / "bench"
    result = build([str(f) for f in folders], out, preset="tiny", views=VIEWS, threads=1,
                   progress=False)
    assert result["built"] == 2 and not result["failed"]
    return out


def _build_args(clips, out, *extra):
    return ["build", *map(str, clips), "--out", str(out), "--preset", "tiny", "--threads", "1",
            *extra]


def _manifest(bench):
    return json.loads((bench / "manifest.json").read_text())


def _one_line(output):
    lines = [line for line in output.strip().splitlines() if line.strip()]
    assert len(lines) == 1, output
    return lines[0]


def _assert_refused_by(res, folder, proc):
    """A second writer was refused in one line naming the folder and the holder's pid (the
    holder still running)."""
    assert proc.poll() is None
    assert res.exit_code == 1, res.output
    line = _one_line(res.output)
    assert str(folder) in line and f"pid {proc.pid}" in line


# --------------------------------------------------------------------------- shard names
def test_shard_names_are_unique_per_clip_id():
    from nerflocbench.names import clip_shard_name
    # readable ids keep their readable names (benches built before stay valid)
    assert clip_shard_name("chair/batch-24/33") == "chair__batch-24__33.h5"
    assert clip_shard_name("synth_00011") == "synth_00011.h5"
    for a, b in (NAMES, ("cam 1", "cam_1"), ("a/b", "a__b"), ("x?", "x*")):
        na, nb = clip_shard_name(a), clip_shard_name(b)
        assert na != nb, (a, b, na)
        assert na.endswith(".h5") and na.isascii() and "/" not in na
    # the same name in another interpreter (another hash seed): never from hash()
    import subprocess
    import sys
    code = ("import sys; from nerflocbench.names import clip_shard_name; "
            "print(clip_shard_name(sys.argv[1]))")
    other = subprocess.run([sys.executable, "-c", code, NAMES[0]], capture_output=True,
                           text=True, check=True, env={**os.environ, "PYTHONHASHSEED": "123"})
    assert other.stdout.strip() == clip_shard_name(NAMES[0])


def test_non_ascii_clip_folders_get_their_own_shards(bench):
    manifest = _manifest(bench)
    entries = {e["clip_id"]: e for e in manifest["shards"]}
    assert sorted(entries) == sorted(NAMES)
    files = [e["file"] for e in entries.values()]
    assert len(set(files)) == 2
    for cid, e in entries.items():
        with open_shard(bench / e["file"]) as shard:
            assert shard.attrs["clip_id"] == cid and shard.num_views == VIEWS
        assert (bench / "fields" / Path(e["file"]).stem / "field.pt").is_file()
    assert validate_bench(bench) == []


# --------------------------------------------------------------------------- configuration
def test_rerun_with_another_configuration_is_refused(bench, inputs):
    _, folders = inputs
    before = (bench / "manifest.json").read_bytes()
    for extra in ([], ["--views", "3"], ["--preset", "default", "--views", str(VIEWS)]):
        res = CliRunner().invoke(main, _build_args(folders, bench, *extra))
        assert res.exit_code == 1, res.output
        line = _one_line(res.output)
        assert str(bench) in line and "configuration" in line and "Traceback" not in line
        assert (bench / "manifest.json").read_bytes() == before   # nothing claimed
    # the same configuration reuses both shards
    res = CliRunner().invoke(main, _build_args(folders, bench, "--views", str(VIEWS)))
    assert res.exit_code == 0, res.output
    assert _manifest(bench)["config"]["preset"]["num_views"] == VIEWS
    assert validate_bench(bench) == []


def test_a_shard_of_another_configuration_is_never_reused(bench, inputs, tmp_path):
    """Without a manifest (e.g. a build killed before its first manifest), the shards' own
    config hash decides: a rerun asking 3 views never lists the 2-view shards."""
    _, folders = inputs
    out = tmp_path / "b"
    shutil.copytree(bench, out)
    (out / "manifest.json").unlink()
    res = CliRunner().invoke(main, _build_args(folders, out, "--views", "3"))
    assert res.exit_code == 1, res.output
    line = _one_line(res.output)
    assert "configuration" in line and ".h5" in line
    assert not (out / "manifest.json").exists()


# --------------------------------------------------------------------------- merging
def test_building_a_subset_merges_the_manifest(bench, inputs, tmp_path):
    _, folders = inputs
    out = tmp_path / "b"
    shutil.copytree(bench, out)
    before = _manifest(out)
    res = CliRunner().invoke(main, _build_args(folders[1:], out, "--views", str(VIEWS)))
    assert res.exit_code == 0, res.output
    after = _manifest(out)
    assert sorted(e["clip_id"] for e in after["shards"]) == sorted(NAMES)
    assert after["splits"] == before["splits"] and after["config_hash"] == before["config_hash"]
    assert validate_bench(out) == []
    # a failed extra clip is recorded beside the others, which all stay listed
    broken = tmp_path / "broken_clip"
    shutil.copytree(folders[0], broken)
    (broken / "geometry.pbdata").write_bytes(os.urandom(300))
    res = CliRunner().invoke(main, _build_args([broken], out, "--views", str(VIEWS),
                                               "--keep-going"))
    assert res.exit_code == 3, res.output
    after = _manifest(out)
    assert sorted(e["clip_id"] for e in after["shards"]) == sorted(NAMES)
    assert list(after["failures"]) == ["broken_clip"]
    assert validate_bench(out) == []


# --------------------------------------------------------------------------- output in inputs
def test_output_folder_inside_the_inputs_is_skipped(bench, inputs):
    root, _ = inputs
    picked = sorted(root.glob("*"))           # what `build inputs/* --out inputs/bench` gets
    assert bench in picked
    res = CliRunner().invoke(main, _build_args(picked, bench, "--views", str(VIEWS)))
    assert res.exit_code == 0, res.output
    warnings = [line for line in res.output.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1 and str(bench) in warnings[0], res.output
    assert sorted(e["clip_id"] for e in _manifest(bench)["shards"]) == sorted(NAMES)
    assert validate_bench(bench) == []


# --------------------------------------------------------------------------- locking
def _start(cmd):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True, env=env)


def _wait_for(path, proc, seconds=240):
    deadline = time.time() + seconds
    while time.time() < deadline and not path.exists():
        assert proc.poll() is None, f"the first writer exited ({proc.returncode}) early"
        time.sleep(0.2)
    assert path.exists(), f"{path} never appeared"


def _stop(proc):
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


def test_a_second_build_into_a_folder_in_use_is_refused(inputs, tmp_path):
    _, folders = inputs
    out = tmp_path / "busy"
    proc = _start([sys.executable, "-m", "nerflocbench.cli",
                   *_build_args(folders[:1], out, "--views", "1")])
    try:
        _wait_for(out / "shards", proc)    # made once the first build holds the folder
        res = CliRunner().invoke(main, _build_args(folders[:1], out, "--views", "1"))
        _assert_refused_by(res, out, proc)
    finally:
        _stop(proc)


def test_a_lock_left_by_a_dead_process_is_taken_over(bench, inputs, tmp_path):
    from nerflocbench.locking import LOCK_NAME
    _, folders = inputs
    out = tmp_path / "b"
    shutil.copytree(bench, out)
    # a holder that dies without releasing (as under kill -9)
    code = ("import os, sys; from nerflocbench.locking import FolderLock; "
            "FolderLock(sys.argv[1], 'build').acquire(); print(os.getpid()); os._exit(0)")
    dead = subprocess.run([sys.executable, "-c", code, str(out)], capture_output=True,
                          text=True, check=True)
    assert (out / LOCK_NAME).is_file() and str(dead.stdout.strip()) in (out / LOCK_NAME).read_text()
    res = CliRunner().invoke(main, _build_args(folders, out, "--views", str(VIEWS)))
    assert res.exit_code == 0, res.output
    assert not (out / LOCK_NAME).exists()
    assert validate_bench(out) == []


def test_one_lock_per_folder_in_one_process(tmp_path):
    from nerflocbench.errors import NerfLocBenchError
    from nerflocbench.locking import LOCK_NAME, FolderLock
    folder = tmp_path / "new" / "run"
    with FolderLock(folder, "train-model"):
        assert (folder / LOCK_NAME).is_file()
        with pytest.raises(NerfLocBenchError, match=f"{re.escape(str(folder))}.*pid {os.getpid()}"):
            FolderLock(folder, "build").acquire()
    # released: the lock file and the folders it made are gone
    assert not (tmp_path / "new").exists()
    with FolderLock(folder, "build"):
        pass


def test_a_second_train_into_a_run_folder_in_use_is_refused(tmp_path):
    from fixtures.fake_bench import make_fake_bench
    fake = make_fake_bench(tmp_path / "fake", clips=2, views=3, splits=["train", "val"], seed=1)
    run = tmp_path / "run"
    args = ["train-model", "--bench", str(fake), "--out", str(run), "--preset", "tiny",
            "--device", "cpu"]
    proc = _start([sys.executable, "-m", "nerflocbench.cli", *args, "--epochs", "10000"])
    try:
        _wait_for(run / "config.json", proc)
        res = CliRunner().invoke(main, [*args, "--epochs", "1"])
        _assert_refused_by(res, run, proc)
    finally:
        _stop(proc)
    # killed -9: its lock is taken over by the next run of the folder
    res = CliRunner().invoke(main, [*args, "--epochs", "1", "--resume"])
    assert res.exit_code == 0, res.output


def test_temporary_files_are_unique_per_process(tmp_path, monkeypatch):
    from nerflocbench.dataset.build_config import PRESETS, BuildConfig
    from nerflocbench.dataset.manifest import write_manifest
    from nerflocbench.training.checkpoint import save_checkpoint
    replaced = []
    real = os.replace

    def spy(src, dst):
        replaced.append((Path(src).name, Path(dst).name, Path(src).parent.name))
        return real(src, dst)

    monkeypatch.setattr(os, "replace", spy)
    write_manifest(tmp_path, [], BuildConfig(PRESETS["tiny"]), {})
    save_checkpoint(tmp_path / "last.pt", {"epoch": 1})
    pid = os.getpid()
    assert any(src.startswith(f"manifest.json.{pid}.") and src.endswith(".tmp")
               and dst == "manifest.json" for src, dst, _ in replaced), replaced
    # a checkpoint is saved under its own name inside a temporary folder (torch.save names
    # its records after the file's stem): the folder is the unique part
    assert any(folder.startswith(f"last.pt.{pid}.") and folder.endswith(".tmp")
               and src == dst == "last.pt" for src, dst, folder in replaced), replaced
    assert sorted(p.name for p in tmp_path.iterdir()) == ["last.pt", "manifest.json"]
