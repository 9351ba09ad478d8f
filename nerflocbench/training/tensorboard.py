"""Each epoch's training record also as TensorBoard scalars (``train-model --tensorboard``).

``metrics.jsonl`` stays the record of a run (one JSON object per epoch, written by the
trainer); this module shows the same numbers where users look at training curves. One record
becomes these scalars, each at step ``rec["epoch"]`` (1-based):

- ``loss/train``, ``loss_ce/train``, ``loss_l1/train``, ``loss_iou/train``: the epoch's mean
  training losses (keys ``loss*``); ``loss/val``, ``loss_ce/val``, ...: the validation losses
  (keys ``val_loss*``), so that TensorBoard draws a loss's train and val curves side by side;
- ``val/mAP@<t>`` for each IoU threshold key ``t`` of ``val_mAP`` (``val/mAP@0.1``,
  ``val/mAP@0.5``, ...; fractions in [0, 1]) and ``val/average`` (their mean);
- ``train/lr``: the learning rate at the end of the epoch; any other number ``k`` of the
  record as ``train/k`` (``val/k`` for ``val_k``), a mapping of numbers as ``train/k@key``.

``epoch`` and ``step`` are the axis, not scalars; None, booleans and text are left out.

TensorBoard is an optional extra (``pip install 'nerflocbench[tensorboard]'``): without it
:func:`tensorboard_scalars` says so in one warning line and its writer does nothing, so a run
never fails for want of it. Event files are TensorBoard's own append-only format, written
through its writer (which TensorBoard reads while a run is still writing), not through
:mod:`nerflocbench.atomic`: a run cut short leaves the events written so far, and its
``metrics.jsonl`` remains the authority.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Any, Callable, Mapping

__all__ = ["TENSORBOARD_DIR", "epoch_scalars", "TensorBoardScalars", "tensorboard_scalars"]

#: The folder of a run's event files, inside the run folder (``tensorboard --logdir runs``
#: shows every run under ``runs/``).
TENSORBOARD_DIR = "tensorboard"

#: Keys of a record that are the x axis, not scalars.
_AXIS_KEYS = ("epoch", "step")


def _number(value: Any) -> float | None:
    """``value`` as a float when it is a real number (not a boolean), else None."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    return float(value)


def epoch_scalars(rec: Mapping[str, Any]) -> dict[str, float]:
    """The TensorBoard scalars of one ``metrics.jsonl`` record: ``{tag: value}`` (the tags of
    the module docstring), in the record's key order."""
    out: dict[str, float] = {}
    for key, value in rec.items():
        if key in _AXIS_KEYS:
            continue
        split, name = ("val", key[4:]) if key.startswith("val_") else ("train", key)
        if isinstance(value, Mapping):
            for sub, item in value.items():
                number = _number(item)
                if number is not None:
                    out[f"{split}/{name}@{sub}"] = number
            continue
        number = _number(value)
        if number is None:
            continue
        out[f"{name}/{split}" if name.startswith("loss") else f"{split}/{name}"] = number
    return out


class TensorBoardScalars:
    """A callable that writes each epoch's record (:func:`epoch_scalars`) to ``log_dir``.

    ``make_writer(log_dir)`` returns an object with ``add_scalar(tag, value, global_step)``,
    ``flush()`` and ``close()`` (``torch.utils.tensorboard.SummaryWriter``'s methods), or is
    None: then nothing is written. The writer is made at the first record, so that a run
    that fails before its first epoch leaves no empty event file."""

    def __init__(self, log_dir: str | os.PathLike,
                 make_writer: Callable[[str], Any] | None) -> None:
        self.log_dir = Path(log_dir)
        self._make_writer = make_writer
        self._writer = None

    @property
    def enabled(self) -> bool:
        """Whether records are written (False without TensorBoard)."""
        return self._make_writer is not None

    def __call__(self, rec: Mapping[str, Any]) -> None:
        if self._make_writer is None:
            return
        if self._writer is None:
            self._writer = self._make_writer(str(self.log_dir))
        step = int(rec["epoch"])
        for tag, value in epoch_scalars(rec).items():
            self._writer.add_scalar(tag, value, global_step=step)
        self._writer.flush()  # on disk at each epoch: TensorBoard shows a run as it trains

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None


def _summary_writer() -> Callable[[str], Any] | None:
    """torch's ``SummaryWriter`` class, or None when TensorBoard is not installed."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # torch.utils.tensorboard imports tensorboard itself
        return None
    return SummaryWriter


def tensorboard_scalars(log_dir: str | os.PathLike) -> TensorBoardScalars:
    """The epoch callback writing TensorBoard scalars under ``log_dir`` (the trainer's
    ``on_epoch``); without TensorBoard installed, one warning line and a callback that does
    nothing."""
    make = _summary_writer()
    if make is None:
        warnings.warn("tensorboard is not installed, so no TensorBoard scalars are written "
                      "(pip install 'nerflocbench[tensorboard]'); metrics.jsonl has every "
                      "epoch", UserWarning, stacklevel=2)
    return TensorBoardScalars(log_dir, make)
