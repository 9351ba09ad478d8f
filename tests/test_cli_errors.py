"""User errors are one clear line: usage errors exit 2, runtime failures exit 1, no traceback
(every error is handled by the CLI: CliRunner's caught exception is click's SystemExit)."""

import os
import pickle
import random
import signal
import subprocess
import sys
import textwrap

import click
import pytest
import torch
from click.testing import CliRunner

from nerflocbench.cli import main
from fixtures.fake_bench import make_fake_bench


def _run(args):
    """Invoke the CLI; an error must have been handled by it.

    CliRunner catches every exception and never prints a traceback, so "no Traceback in the
    output" holds even for an exception that escaped the CLI (exit code 1 too): what tells
    them apart is the exception CliRunner caught. A handled error ends in click's
    ``SystemExit`` with the command's exit code; a success in none.
    """
    result = CliRunner().invoke(main, args)
    if result.exit_code == 0:
        assert result.exception is None, repr(result.exception)
    else:
        assert type(result.exception) is SystemExit, repr(result.exception)
        assert result.exception.code == result.exit_code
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


# --------------------------------------------------------------------------------------------
# checkpoints that are not ours: one line naming the file, exit 1; --debug: the traceback
# --------------------------------------------------------------------------------------------
class Foreign:
    """An object of a class torch.load(weights_only=True) does not allow."""


class Malicious:
    """Unpickling this would create the file named by ``path`` (it must never run)."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def _bad_checkpoints(tmp_path):
    """name -> (path, text expected inside the parentheses of the message, or None)."""
    files = {}
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    files["empty"] = (empty, "empty file")
    noise = tmp_path / "noise.pt"
    noise.write_bytes(random.Random(0).randbytes(4096))
    files["random bytes"] = (noise, None)
    foreign = tmp_path / "foreign.pt"
    with open(foreign, "wb") as fh:
        pickle.dump(Foreign(), fh, protocol=2)
    files["foreign pickle"] = (foreign, "UnpicklingError")
    evil = tmp_path / "evil.pt"
    torch.save({"format": "nerflocbench-checkpoint", "x": Malicious(tmp_path / "pwned")}, evil)
    files["malicious torch.save"] = (evil, "UnpicklingError")
    truncated = tmp_path / "truncated.pt"
    with open(truncated, "wb") as fh:
        pickle.dump({"format": "x", "model": list(range(100))}, fh, protocol=2)
    truncated.write_bytes(truncated.read_bytes()[:40])
    files["truncated pickle"] = (truncated, "truncated file")
    a_list = tmp_path / "list.pt"
    torch.save([1, 2, 3], a_list)
    files["tensor list"] = (a_list, "AttributeError")
    return files


BAD = ["empty", "random bytes", "foreign pickle", "malicious torch.save", "truncated pickle",
       "tensor list"]


def _one_line(r):
    lines = [line for line in r.output.splitlines() if line.strip()]
    assert len(lines) == 1, r.output
    return lines[0]


@pytest.mark.parametrize("kind", BAD)
@pytest.mark.parametrize("command", ["score", "track"])
def test_bad_checkpoint_is_one_line_naming_the_file(tmp_path, kind, command):
    path, reason = _bad_checkpoints(tmp_path)[kind]
    args = (["score", "--checkpoint", str(path), "--bench", str(tmp_path), "--no-figures"]
            if command == "score" else
            ["track", "--checkpoint", str(path), "--clip", str(tmp_path), "--no-overlay",
             "--out", str(tmp_path / "track")])
    r = _run(args)
    assert r.exit_code == 1, r.output
    line = _one_line(r)
    assert line.startswith(f"Error: {path}: not a nerflocbench checkpoint ("), line
    assert line.endswith(")"), line
    if reason:
        assert reason in line, line
    assert "Aborted" not in r.output
    assert not (tmp_path / "pwned").exists()  # weights_only refused to run the pickle


def test_bad_last_pt_on_resume_is_one_line(tmp_path):
    path, _ = _bad_checkpoints(tmp_path)["random bytes"]
    bench = tmp_path / "bench"
    bench.mkdir()
    out = tmp_path / "run"
    out.mkdir()
    (out / "last.pt").write_bytes(path.read_bytes())
    make_fake_bench(bench, clips=2, views=2, splits=["train", "val"], seed=0)
    r = _run(["train-model", "--bench", str(bench), "--preset", "tiny", "--out", str(out),
              "--resume"])
    assert r.exit_code == 1, r.output
    assert _one_line(r).startswith(f"Error: {out / 'last.pt'}: not a nerflocbench checkpoint (")


def test_debug_shows_the_traceback(tmp_path):
    path, _ = _bad_checkpoints(tmp_path)["empty"]
    r = CliRunner().invoke(main, ["--debug", "score", "--checkpoint", str(path),
                                  "--bench", str(tmp_path)])
    assert r.exit_code == 1
    assert "Traceback (most recent call last)" in r.output
    assert "EOFError" in r.output  # the original error, chained under the one-line one
    assert f"{path}: not a nerflocbench checkpoint (empty file)" in r.output


# --------------------------------------------------------------------------------------------
# any other exception a command raises: one line (type and first line), exit 1
# --------------------------------------------------------------------------------------------
@pytest.fixture
def raising_command():
    """Registers ``nerflocbench _raise KIND`` for the test (removed afterwards)."""
    kinds = {
        "OverflowError": lambda: OverflowError("int too large to convert"),
        "TypeError": lambda: TypeError("unsupported operand\nsecond line"),
        "IndexError": lambda: IndexError("index 5 is out of bounds"),
        "AttributeError": lambda: AttributeError("'NoneType' object has no attribute 'x'"),
        "UnpicklingError": lambda: pickle.UnpicklingError("invalid load key, 'x'."),
        "EOFError": lambda: EOFError(),
        "ZeroDivisionError": lambda: ZeroDivisionError("division by zero"),
    }

    @click.command("_raise")
    @click.argument("kind")
    def _raise(kind):
        raise kinds[kind]()

    main.add_command(_raise)
    try:
        yield kinds
    finally:
        main.commands.pop("_raise")


@pytest.mark.parametrize("kind", ["OverflowError", "TypeError", "IndexError", "AttributeError",
                                  "UnpicklingError", "EOFError", "ZeroDivisionError"])
def test_any_exception_is_one_line(raising_command, kind):
    r = _run(["_raise", kind])
    assert r.exit_code == 1, r.output
    line = _one_line(r)
    assert line.startswith(f"Error: {kind}"), line
    assert "--debug" in line and "Aborted" not in line
    r = CliRunner().invoke(main, ["--debug", "_raise", kind])
    assert r.exit_code == 1
    assert "Traceback (most recent call last)" in r.output and kind in r.output


def test_keyboard_interrupt_is_one_line_exit_130(raising_command):
    raising_command["interrupt"] = KeyboardInterrupt
    r = _run(["_raise", "interrupt"])
    assert r.exit_code == 130
    assert r.output.strip() == "interrupted"


def test_sigint_prints_interrupted_and_exits_130(tmp_path):
    """A real Ctrl-C (SIGINT) while a command runs: one line, exit status 130."""
    script = textwrap.dedent("""
        import signal, sys, time
        import click
        signal.signal(signal.SIGINT, signal.default_int_handler)  # even if started ignored
        from nerflocbench.cli import main

        @main.command()
        def nap():
            print("ready", flush=True)
            time.sleep(120)

        main(["nap"])
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=tmp_path,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    try:
        assert proc.stdout.readline().strip() == "ready"
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, (out, err)
    assert err.strip() == "interrupted", err
    assert "Traceback" not in err
