"""The command line speaks one dialect: one --device and one --threads, train-model's run
folder per method, score's method read from the checkpoint, config.json in every output
folder, inspect of shards and benchmarks, and one-line errors."""

import json
import re

import click
import pytest
from click.testing import CliRunner

from nerflocbench.cli import DEVICES, main

#: The commands that run torch: each takes --device and --threads.
TORCH_COMMANDS = {"build", "fit", "train-model", "track", "score", "ablate", "demo"}


def _run(args, ok=True):
    """Invoke the CLI; a failure must be handled by it (CliRunner's exception is SystemExit)."""
    result = CliRunner().invoke(main, [str(a) for a in args])
    if ok:
        assert result.exit_code == 0 and result.exception is None, result.output
    else:
        assert type(result.exception) is SystemExit, repr(result.exception)
    return result


def _one_error_line(result):
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("Error: "), result.output
    return lines[0]


def _commands(group, prefix=""):
    for name, cmd in group.commands.items():
        if isinstance(cmd, click.Group):
            yield from _commands(cmd, f"{prefix}{name} ")
        else:
            yield f"{prefix}{name}", cmd


#: The size of this file's fabricated bench (the ``bench`` fixture of conftest.py).
BENCH = dict(clips=3, views=2, splits=["train", "val", "test-scenes"], seed=3)


# --------------------------------------------------------------------------------------------
# one dialect
# --------------------------------------------------------------------------------------------
def test_one_device_and_one_threads_option_everywhere():
    seen = set()
    for name, cmd in _commands(main):
        params = {p.name: p for p in cmd.params}
        if "device" not in params:
            assert "threads" not in params, name
            continue
        seen.add(name)
        dev, thr = params["device"], params["threads"]
        assert isinstance(dev.type, click.Choice) and tuple(dev.type.choices) == DEVICES, name
        assert dev.default == "auto" and dev.opts == ["--device"], name
        assert isinstance(thr.type, click.IntRange) and thr.type.min == 1, name
        assert thr.default is None and thr.opts == ["--threads"], name
        assert thr.help == params["threads"].help
    assert seen == TORCH_COMMANDS
    helps = {p.help for _, c in _commands(main) for p in c.params if p.name == "threads"}
    assert len(helps) == 1


def test_an_unknown_device_is_a_usage_error(bench):
    r = _run(["score", "--method", "oracle", "--bench", bench, "--device", "gpu"], ok=False)
    assert r.exit_code == 2 and "'gpu' is not one of 'auto', 'cpu', 'cuda'" in r.output


@pytest.mark.parametrize("method", ["nerfloc", "cdpn"])
def test_train_model_runs_into_runs_of_the_method_by_default(bench, tmp_path, monkeypatch,
                                                             method):
    from nerflocbench.training import trainer
    seen = {}

    def fake_train(cfg, log=print, **kw):
        seen["out"], seen["method"] = cfg.out, cfg.method
        return {"checkpoint": f"{cfg.out}/last.pt", "epoch": 0}

    monkeypatch.setattr(trainer, "train", fake_train)
    monkeypatch.chdir(tmp_path)
    _run(["train-model", "--method", method, "--bench", bench, "--preset", "tiny"])
    assert seen == {"out": f"runs/{method}", "method": method}
    _run(["train-model", "--method", method, "--bench", bench, "--out", tmp_path / "mine"])
    assert seen["out"] == str(tmp_path / "mine")


def test_train_model_crop_refine_sets_the_second_stage_of_the_methods_that_have_it(
        bench, tmp_path, monkeypatch):
    from nerflocbench.training import trainer
    seen = {}

    def fake_train(cfg, log=print, **kw):
        seen["model"] = cfg.resolve()["model"]
        return {"checkpoint": f"{cfg.out}/last.pt", "epoch": 0}

    monkeypatch.setattr(trainer, "train", fake_train)
    for method in ("nerfloc", "3detr", "cdpn", "detr3d"):
        _run(["train-model", "--method", method, "--bench", bench, "--preset", "tiny",
              "--crop-refine", "0", "--out", tmp_path / method])
        assert seen["model"]["crop_refine"] == 0, method
    _run(["train-model", "--bench", bench, "--preset", "tiny", "--out", tmp_path / "p"])
    from nerflocbench.training import registry
    from nerflocbench.training.config import PRESETS
    assert seen["model"]["crop_refine"] == PRESETS["tiny"].model["crop_refine"] > 0
    # a method without the stage refuses it in one line instead of ignoring it
    registry.register_method("no-crop-stage", registry.METHODS["nerfloc"], options={"d_model"})
    try:
        r = _run(["train-model", "--method", "no-crop-stage", "--bench", bench, "--preset",
                  "tiny", "--crop-refine", "8", "--out", tmp_path / "c"], ok=False)
    finally:
        registry.METHODS.pop("no-crop-stage")
        registry.METHOD_OPTIONS.pop("no-crop-stage")
    assert "crop_refine" in _one_error_line(r) and r.exit_code == 1


@pytest.fixture
def fake_checkpoint(tmp_path, monkeypatch):
    """A checkpoint file the CLI loads as a trained 'cdpn' model."""
    import nerflocbench.cli as cli
    from nerflocbench.training.checkpoint import Checkpoint
    path = tmp_path / "ckpt.pt"
    path.write_bytes(b"x")
    monkeypatch.setattr(cli, "_load_checkpoint",
                        lambda p: Checkpoint(p, {"config": {"method": "cdpn"}}))
    return path


def test_score_takes_the_method_from_the_checkpoint(bench, fake_checkpoint, monkeypatch):
    from nerflocbench.evaluation import scoring
    seen = {}

    def fake_score(checkpoint, bench_dir, split, protocol, *, method=None, **kw):
        seen["method"] = method
        raise click.exceptions.Exit(0)      # stop before anything is written

    monkeypatch.setattr(scoring, "score_checkpoint", fake_score)
    base = ["score", "--checkpoint", fake_checkpoint, "--bench", bench, "--no-figures"]
    _run(base)
    assert seen["method"] == "cdpn"
    _run(base + ["--method", "cdpn"])
    assert seen["method"] == "cdpn"
    line = _one_error_line(_run(base + ["--method", "nerfloc"], ok=False))
    assert line == (f"Error: --method nerfloc: {fake_checkpoint} is a 'cdpn' checkpoint (the "
                    f"method is read from it; leave out --method or name 'cdpn')")
    line = _one_error_line(_run(base + ["--method", "no-such"], ok=False))
    assert line.startswith("Error: unknown method 'no-such'; registered: ")


def test_refine_fields_is_refused_for_the_reference_rows(bench, tmp_path):
    """The reference rows are refined against the bench's own fields only: asking for other
    fields is a usage error (exit 2) that says so, not silently ignored."""
    fields = tmp_path / "sharper"
    fields.mkdir()
    r = _run(["score", "--method", "oracle", "--bench", bench, "--no-figures", "--out",
              tmp_path / "o", "--refine-fields", fields], ok=False)
    assert r.exit_code == 2 and "--refine-fields refines a method's predictions" in r.output
    assert not (tmp_path / "o" / "metrics.json").exists()


def test_every_output_folder_holds_its_config(bench, tmp_path):
    out = tmp_path / "scored"
    _run(["score", "--method", "oracle", "--bench", bench, "--split", "test-scenes",
          "--no-figures", "--out", out, "--threads", "1"])
    doc = json.loads((out / "config.json").read_text())
    assert doc["format"] == "nerflocbench-config" and doc["command"] == "score"
    opts = doc["options"]
    assert opts["method"] == "gt-snapped" and opts["bench"] == str(bench)  # the alias resolved
    assert opts["split"] == "test-scenes" and opts["threads"] == 1 and opts["device"] == "auto"
    assert opts["out_dir"] == str(out)
    # a folder whose config.json another writer made (a training run's) keeps it
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"config": {"method": "nerfloc"}}))
    _run(["score", "--method", "oracle", "--bench", bench, "--no-figures", "--out", run])
    assert json.loads((run / "config.json").read_text()) == {"config": {"method": "nerfloc"}}
    assert json.loads((run / "config.score.json").read_text())["command"] == "score"


# --------------------------------------------------------------------------------------------
# inspect of shards and benchmarks
# --------------------------------------------------------------------------------------------
def test_inspect_a_bench_and_a_shard(bench):
    manifest = json.loads((bench / "manifest.json").read_text())
    r = _run(["inspect", bench])
    assert r.output.startswith(f"benchmark: 3 shards, schema v{manifest['schema_version']}, "
                               f"preset ")
    for split in ("train", "val", "test-scenes"):
        assert re.search(rf"^  {split}: 1 clips, 2 views$", r.output, re.M), r.output
    assert "objects by class: " in r.output and "total size: " in r.output
    entry = manifest["shards"][0]
    r = _run(["inspect", bench / entry["file"]])
    lines = r.output.splitlines()
    assert lines[0].startswith(f"shard {(bench / entry['file']).name}: clip {entry['clip_id']}")
    assert re.search(r"^  views: 2 \(0 novel\), rays 24x18 \(HxW\), 16 samples", r.output, re.M)
    assert f"  objects: {entry['objects']}" in lines
    assert "fine samples: float16" in r.output and "coarse samples: float16" in r.output
    r = _run(["inspect", bench, "--draw", bench / "x.png"], ok=False)
    assert r.exit_code == 2 and "--draw applies to clips only" in r.output


# --------------------------------------------------------------------------------------------
# one-line errors
# --------------------------------------------------------------------------------------------
def _broken(tmp_path, kind):
    """(arguments, text the one error line holds) of a runtime failure."""
    if kind == "corrupt shard":
        f = tmp_path / "bad.h5"
        f.write_bytes(b"not hdf5 at all")
        return ["inspect", f], "not a readable HDF5 file"
    if kind == "manifest not JSON":
        (tmp_path / "manifest.json").write_text("{oops")
        return ["inspect", tmp_path], "manifest.json: not valid JSON"
    if kind == "no manifest":
        return (["score", "--method", "oracle", "--bench", tmp_path, "--no-figures"],
                f"{tmp_path}: no manifest.json; build the benchmark first")
    if kind == "clip without files":
        (tmp_path / "clip").mkdir()
        return ["inspect", tmp_path / "clip", "--no-video"], "clip clip: missing geometry"
    if kind == "no scored runs":
        return ["leaderboard", "export", "--runs", tmp_path], "no scored run"
    if kind == "demo in a foreign folder":
        (tmp_path / "something").write_text("x")
        return ["demo", "--out", tmp_path], "holds no demo_config.json"
    raise AssertionError(kind)


@pytest.mark.parametrize("kind", ["corrupt shard", "manifest not JSON", "no manifest",
                                  "clip without files", "no scored runs",
                                  "demo in a foreign folder"])
def test_runtime_failures_are_one_line_exit_1(tmp_path, kind):
    args, text = _broken(tmp_path, kind)
    r = _run(args, ok=False)
    assert r.exit_code == 1
    line = _one_error_line(r)
    assert text in line, line
    assert "Traceback" not in r.output


@pytest.mark.parametrize("args, text", [
    (["synth", "OUT", "--categories", "cup,dragon"], "unknown categories ['dragon']"),
    (["synth", "OUT", "--size", "10"], "expected WIDTHxHEIGHT"),
    (["build", "CLIP", "--out", "OUT", "--splits", "50/50"], "--splits"),
    (["train-model", "--bench", "BENCH", "--modality", "X+Q"], "--modality"),
    (["score", "--bench", "BENCH"], "give exactly one of --checkpoint and --predictions"),
    (["download", "--root", "OUT"], "name the clips"),
])
def test_usage_errors_exit_2(tmp_path, bench, args, text):
    args = [{"OUT": tmp_path / "o", "CLIP": tmp_path, "BENCH": bench}.get(a, a) for a in args]
    r = _run(args, ok=False)
    assert r.exit_code == 2 and text in r.output, r.output


def test_fit_preset_choices_are_the_fit_presets():
    """``fit --preset`` and ``build --nerf-preset`` offer exactly the fit presets (the CLI
    names them without importing torch), each a FitPreset of that name with a fixed count."""
    from nerflocbench.cli import FIT_PRESET_NAMES
    from nerflocbench.nerf.presets import PRESETS
    assert FIT_PRESET_NAMES == list(PRESETS)
    for name, p in PRESETS.items():
        assert p.name == name and p.iterations > 0 and p.time_budget is None
    for cmd, opt in (("fit", "preset"), ("build", "nerf_preset")):
        param = next(p for p in main.commands[cmd].params if p.name == opt)
        assert list(param.type.choices) == FIT_PRESET_NAMES
    assert PRESETS["refine"].iterations > PRESETS["default"].iterations
    assert max(r for _, r in PRESETS["refine"].res_schedule) > max(
        r for _, r in PRESETS["default"].res_schedule)


def test_preset_choices_are_the_preset_tables():
    """Every ``--preset`` / ``--suite`` choice of the command line is a name of its preset
    table (nerflocbench/presets.py), and every name is offered."""
    from nerflocbench.dataset.build_config import PRESETS as BUILD
    from nerflocbench.demo import SUITES
    from nerflocbench.training.config import PRESETS as TRAIN
    for cmd, opt, table in (("build", "preset", BUILD), ("train-model", "preset", TRAIN),
                            ("ablate", "preset", TRAIN), ("demo", "suite", SUITES)):
        param = next(p for p in main.commands[cmd].params if p.name == opt)
        assert sorted(param.type.choices) == sorted(table.names()), (cmd, opt)
