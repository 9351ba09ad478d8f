"""TensorBoard scalars of each epoch's record (:mod:`nerflocbench.training.tensorboard`): the
tags a record becomes, the writer's calls (a fake writer: TensorBoard is an optional extra),
the warning without TensorBoard, and real event files where it is installed."""

from __future__ import annotations

import json
import sys
import warnings

import pytest
from click.testing import CliRunner

from nerflocbench.cli import main
from nerflocbench.training import tensorboard as tb
from nerflocbench.training.tensorboard import (TENSORBOARD_DIR, TensorBoardScalars,
                                               epoch_scalars, tensorboard_scalars)

#: The size of this file's fabricated bench (the ``bench`` fixture of conftest.py).
BENCH = dict(clips=3, views=2, splits=["train", "val", "test-scenes"], seed=3)

#: A record as the trainer appends it to metrics.jsonl after a validated epoch.
RECORD = {"epoch": 3, "step": 12, "lr": 0.0005, "loss": 1.25, "loss_ce": 0.5, "loss_l1": 0.5,
          "loss_iou": 0.25, "val_loss": 1.5, "val_loss_ce": 0.75, "val_loss_l1": 0.5,
          "val_loss_iou": 0.25, "val_mAP": {"0.1": 0.75, "0.5": 0.25, "0.9": None},
          "val_average": 0.375}


class FakeWriter:
    """What the callback needs of ``SummaryWriter``, recording every call."""

    made: list["FakeWriter"] = []

    def __init__(self, log_dir: str) -> None:
        self.log_dir = log_dir
        self.calls: list[tuple] = []
        FakeWriter.made.append(self)

    def add_scalar(self, tag, value, global_step):
        self.calls.append(("add_scalar", tag, value, global_step))

    def flush(self):
        self.calls.append(("flush",))

    def close(self):
        self.calls.append(("close",))


@pytest.fixture(autouse=True)
def _no_writers_left():
    FakeWriter.made = []
    yield


def test_a_record_becomes_train_and_val_curves():
    assert epoch_scalars(RECORD) == {
        "train/lr": 0.0005,
        "loss/train": 1.25, "loss_ce/train": 0.5, "loss_l1/train": 0.5, "loss_iou/train": 0.25,
        "loss/val": 1.5, "loss_ce/val": 0.75, "loss_l1/val": 0.5, "loss_iou/val": 0.25,
        "val/mAP@0.1": 0.75, "val/mAP@0.5": 0.25, "val/average": 0.375,
    }


def test_the_axis_none_booleans_and_text_are_no_scalars():
    rec = {"epoch": 1, "step": 4, "loss": 2, "val_average": None, "resumed": True,
           "method": "nerfloc", "seconds": 3.5, "counts": {"views": 8, "note": "x"}}
    assert epoch_scalars(rec) == {"loss/train": 2.0, "train/seconds": 3.5,
                                  "train/counts@views": 8.0}
    assert all(isinstance(v, float) for v in epoch_scalars(rec).values())


def test_each_record_is_written_at_its_epoch_and_flushed(tmp_path):
    cb = TensorBoardScalars(tmp_path / "tb", FakeWriter)
    assert cb.enabled and FakeWriter.made == []        # no writer before the first record
    cb({"epoch": 1, "loss": 2.0})
    cb(RECORD)
    cb.close()
    assert len(FakeWriter.made) == 1
    writer = FakeWriter.made[0]
    assert writer.log_dir == str(tmp_path / "tb")
    assert writer.calls[:2] == [("add_scalar", "loss/train", 2.0, 1), ("flush",)]
    second = writer.calls[2:-2]
    assert {c[1]: c[2] for c in second} == epoch_scalars(RECORD)
    assert {c[3] for c in second} == {3}
    assert writer.calls[-2:] == [("flush",), ("close",)]


def test_without_tensorboard_one_warning_and_nothing_written(tmp_path, monkeypatch):
    # a None entry makes ``import torch.utils.tensorboard`` raise ImportError, as when the
    # tensorboard package is missing
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        cb = tensorboard_scalars(tmp_path / TENSORBOARD_DIR)
    assert len(seen) == 1
    message = str(seen[0].message)
    assert "\n" not in message and "nerflocbench[tensorboard]" in message
    assert not cb.enabled
    cb(RECORD)
    cb.close()
    assert not (tmp_path / TENSORBOARD_DIR).exists()


def test_with_tensorboard_no_warning(tmp_path, monkeypatch):
    monkeypatch.setattr(tb, "_summary_writer", lambda: FakeWriter)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cb = tensorboard_scalars(tmp_path / TENSORBOARD_DIR)
    cb(RECORD)
    assert cb.enabled and len(FakeWriter.made) == 1


def test_event_files_hold_the_scalars(tmp_path):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    log_dir = tmp_path / TENSORBOARD_DIR
    cb = tensorboard_scalars(log_dir)
    cb({**RECORD, "epoch": 1, "loss": 2.0})
    cb(RECORD)
    cb.close()
    assert any(p.name.startswith("events.out.tfevents") for p in log_dir.iterdir())
    acc = EventAccumulator(str(log_dir))
    acc.Reload()
    assert set(acc.Tags()["scalars"]) == set(epoch_scalars(RECORD))
    assert [(s.step, s.value) for s in acc.Scalars("loss/train")] == [(1, 2.0), (3, 1.25)]
    assert [s.value for s in acc.Scalars("val/mAP@0.5")] == [0.25, 0.25]


def _train(bench, out, *extra):
    return CliRunner().invoke(main, [str(a) for a in (
        "train-model", "--bench", bench, "--preset", "tiny", "--epochs", 2, "--out", out,
        "--device", "cpu", "--threads", 1, *extra)])


def test_train_model_tensorboard_writes_each_record_of_metrics_jsonl(bench, tmp_path,
                                                                     monkeypatch):
    monkeypatch.setattr(tb, "_summary_writer", lambda: FakeWriter)
    out = tmp_path / "run"
    res = _train(bench, out, "--tensorboard")
    assert res.exit_code == 0, res.output
    records = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in records] == [1, 2]
    (writer,) = FakeWriter.made
    assert writer.log_dir == str(out / TENSORBOARD_DIR)
    got = [c[1:] for c in writer.calls if c[0] == "add_scalar"]
    assert got == [(tag, value, r["epoch"]) for r in records
                   for tag, value in epoch_scalars(r).items()]
    assert {"loss/train", "val/mAP@0.5", "val/average"} <= {tag for tag, _, _ in got}
    assert writer.calls.count(("flush",)) == 2 and writer.calls[-1] == ("close",)


def test_train_model_writes_no_scalars_without_the_flag(bench, tmp_path, monkeypatch):
    monkeypatch.setattr(tb, "_summary_writer", lambda: FakeWriter)
    out = tmp_path / "run"
    res = _train(bench, out)
    assert res.exit_code == 0, res.output
    assert FakeWriter.made == [] and not (out / TENSORBOARD_DIR).exists()
    assert len((out / "metrics.jsonl").read_text().splitlines()) == 2
