"""User errors are one clear line: usage errors exit 2, runtime failures exit 1, no traceback."""

from click.testing import CliRunner

from nerflocbench.cli import main


def _run(args):
    result = CliRunner().invoke(main, args)
    assert "Traceback" not in result.output
    return result


def test_build_missing_clip_is_one_line(tmp_path):
    r = _run(["build", str(tmp_path / "nope"), "--out", str(tmp_path / "o"), "--preset", "tiny"])
    assert r.exit_code == 1
    lines = [line for line in r.output.splitlines() if line.strip()]
    assert lines == [f"Error: clip nope: {tmp_path / 'nope'} does not exist"]


def test_train_without_manifest_is_one_line(tmp_path):
    r = _run(["train-model", "--bench", str(tmp_path), "--preset", "tiny"])
    assert r.exit_code == 1
    assert r.output.strip() == f"Error: {tmp_path}: no manifest.json; build the benchmark first"


def test_usage_errors_exit_2(tmp_path):
    assert _run(["synth", str(tmp_path / "s"), "--size", "10"]).exit_code == 2
    assert _run(["build", "x", "--out", str(tmp_path), "--preset", "huge"]).exit_code == 2
    assert _run(["score", "--bench", str(tmp_path)]).exit_code == 2
