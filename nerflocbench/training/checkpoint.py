"""Checkpoints: writing them atomically, reading one once, and the resume check.

A checkpoint (``OUT/last.pt``, ``OUT/best.pt``) is a dict of tensors, dicts, lists, strings
and numbers, read back with ``torch.load(weights_only=True)`` (no pickled objects):
``format`` :data:`CHECKPOINT_FORMAT`, ``version``, ``config`` (the resolved configuration of
:mod:`.config`), ``info`` (``num_samples`` N, ``height`` H, ``width`` W, ``num_classes``),
``manifest_hash``, ``bench_config_hash``, ``epoch``, ``step``, ``history``, the ``model`` and
``optimizer`` state dicts and the CPU / CUDA RNG states (:func:`checkpoint_state`).

:class:`Checkpoint` is one file read once: :meth:`Checkpoint.load` runs :func:`load_checkpoint`
(the format, the size limits of :mod:`nerflocbench.limits`, the typed train options, the
model options checked), and :attr:`Checkpoint.network` builds its network once, sized on
the meta device first. A caller that needs the network and the dict (``score
--checkpoint``) loads one and passes it on, so the file is read once.

A resume (:func:`resumed_or_new`) must ask for the run's configuration, more epochs
excepted; the model options compared are those the method reads.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Callable

import torch
from torch import nn

from ..atomic import atomic_path
from ..dataset.manifest import is_manifest_hash
from ..errors import NerfLocBenchError
from . import registry
from .config import TrainConfig, TrainOptions, build_model, method_options
from .registry import RUN_OPTIONS

CHECKPOINT_FORMAT = "nerflocbench-checkpoint"
CHECKPOINT_VERSION = 1


def bench_config_hash(bench_dir: str | os.PathLike) -> str | None:
    """The build configuration hash of a benchmark (its manifest's ``config_hash``): shards
    of equal hashes were sampled alike, so a model trained on one bench can be scored on the
    other (``nerflocbench build --like``)."""
    from ..dataset.manifest import read_manifest
    return read_manifest(bench_dir).get("config_hash")


def check_bench_config(state: dict, bench_dir: str | os.PathLike, where: str) -> None:
    """Refuse to run a checkpoint on shards built with another configuration than the ones it
    was trained on (checkpoints from before this check carry no hash and pass)."""
    trained = state.get("bench_config_hash")
    here = bench_config_hash(bench_dir)
    if trained and here and trained != here:
        raise NerfLocBenchError(f"{where} was trained on shards of build configuration "
                                f"{trained[:12]}..., {bench_dir} holds {here[:12]}...: build the "
                                f"clips with `nerflocbench build --like <training bench>`")


def checkpoint_state(*, config: dict, info: dict, manifest_hash: str,
                     bench_config_hash: str | None, epoch: int, step: int, history: list,
                     model: nn.Module, optimizer: torch.optim.Optimizer,
                     device: torch.device) -> dict:
    """The checkpoint dict of a run after ``epoch`` epochs (1-based) and ``step`` optimiser
    steps (see the module doc); the RNG states are this process's now (CUDA's when ``device``
    is a CUDA device)."""
    return {
        "format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION,
        "config": config, "info": info, "manifest_hash": manifest_hash,
        "bench_config_hash": bench_config_hash, "epoch": epoch, "step": step,
        "history": history, "model": model.state_dict(),
        "optimizer": optimizer.state_dict(), "rng_cpu": torch.get_rng_state(),
        "rng_cuda": torch.cuda.get_rng_state_all() if device.type == "cuda" else [],
    }


def save_checkpoint(path: Path, state: dict) -> None:
    """``torch.save`` to a file of ``path``'s name in a temporary folder beside it (unique per
    process and call: :func:`nerflocbench.atomic.atomic_path` with ``keep_name``, so the
    bytes do not depend on a temporary name), fsync, then ``os.replace`` onto ``path``."""
    with atomic_path(path, fsync=True, keep_name=True) as tmp:
        torch.save(state, tmp)


def load_checkpoint(path: str | os.PathLike) -> dict:
    """A checkpoint, read with ``weights_only=True`` (no pickled objects); its
    ``config["train"]`` is read through :class:`TrainOptions` (an unknown key is a one-line
    error; the options a checkpoint predates get their defaults) and its ``config["model"]``
    checked by :func:`method_options` (kept as stored: a resume compares it with the asked
    configuration); the dimensions of ``config["model"]`` and ``info`` are bounded
    (:func:`nerflocbench.limits.check_dimensions`) before any network is built."""
    from ..limits import check_dimensions
    state = torch.load(path, map_location="cpu", weights_only=True)
    if state.get("format") != CHECKPOINT_FORMAT:
        raise NerfLocBenchError(f"{path}: not a nerflocbench checkpoint")
    config = state.get("config")
    for part, values in (("config.model", config.get("model") if isinstance(config, dict)
                          else None), ("info", state.get("info"))):
        if isinstance(values, dict):
            check_dimensions(values, f"{path} ({part})")
    if isinstance(config, dict) and isinstance(config.get("train"), dict):
        config["train"] = TrainOptions.from_dict(config["train"], str(path)).to_dict()
    if isinstance(config, dict) and isinstance(config.get("model"), dict):
        if config.get("method") in registry.METHODS:   # else building it says it is unknown
            method_options(config["method"], config["model"], str(path))
    return state


def load_model(path: str | os.PathLike) -> tuple[nn.Module, dict]:
    """(network in eval mode with the checkpoint's weights, checkpoint dict): the
    :attr:`Checkpoint.network` and :attr:`Checkpoint.state` of ``Checkpoint.load(path)``."""
    ckpt = Checkpoint.load(path)
    return ckpt.network, ckpt.state


class Checkpoint:
    """One checkpoint file, read once (:func:`load_checkpoint`: ``weights_only=True``, the
    format and the size limits checked); its network is built on first use of
    :attr:`network` and kept.

    ``path``: the file; ``state``: the whole checkpoint dict (see the module doc);
    ``config``, ``info``, ``method``, ``epoch``: parts of it."""

    def __init__(self, path: str | os.PathLike, state: dict):
        self.path = Path(path)
        self.state = state
        self._network: nn.Module | None = None

    @classmethod
    def load(cls, path: str | os.PathLike) -> Checkpoint:
        """The checkpoint at ``path`` (one ``torch.load``)."""
        return cls(path, load_checkpoint(path))

    @property
    def config(self) -> dict:
        """The resolved configuration the run trained with (``TrainConfig.resolve``)."""
        return self.state["config"]

    @property
    def info(self) -> dict:
        """``num_samples`` N, ``height`` H, ``width`` W, ``num_classes`` of its benchmark."""
        return self.state["info"]

    @property
    def method(self) -> str:
        return str(self.config.get("method", "?"))

    @property
    def epoch(self) -> int:
        """Epochs done when it was written."""
        return int(self.state["epoch"])

    @property
    def network(self) -> nn.Module:
        """The network in eval mode with the stored weights, built once. Sized on the meta
        device first (:func:`nerflocbench.limits.check_network_size`): too large a one, or one
        whose tensors the stored weights do not fit, is refused before anything is
        allocated."""
        if self._network is None:
            self._network = self._build()
        return self._network

    def _build(self) -> nn.Module:
        from ..limits import check_network_size
        state, where = self.state, str(self.path)
        weights = state.get("model")
        check_network_size(lambda: build_model(state["config"], state["info"], where),
                           where, weights if isinstance(weights, dict) else None,
                           network=self.method)
        model = build_model(state["config"], state["info"], where)
        try:
            model.load_state_dict(state["model"])
        except RuntimeError as exc:   # the weights of another version's network
            lines = str(exc).splitlines()
            first = lines[1].strip() if len(lines) > 1 else str(exc)
            raise NerfLocBenchError(f"{where}: its weights do not fit this toolkit's "
                                    f"{self.method} network (written by another version?): "
                                    f"{first[:160]}") from exc
        return model.eval()


def _flat(d: dict, prefix: str = "") -> dict:
    """``{"model": {"fusion": ...}}`` -> ``{"model.fusion": ...}``."""
    items = {}
    for key, value in d.items():
        if isinstance(value, dict):
            items.update(_flat(value, f"{prefix}{key}."))
        else:
            items[f"{prefix}{key}"] = value
    return items


def _canonical(d: dict) -> dict:
    return _flat(json.loads(json.dumps(d, sort_keys=True, default=str)))


def _as_read(config: dict) -> dict:
    """``config`` with the model options its method reads (and :data:`RUN_OPTIONS`) only: the
    ones a resume must keep (another method's preset options do not change the network)."""
    model = config["model"]
    read = method_options(config["method"], model)
    return {**config, "model": {k: v for k, v in model.items() if k in read or k in RUN_OPTIONS}}


def config_differences(config: dict, cfg: TrainConfig) -> str:
    """Where a run's stored ``config`` (a checkpoint's ``config``) and the configuration
    ``cfg`` asks for differ, as one phrase (``"model.crop_steps (4 in the run, 3 asked)"``,
    the first four keys, method, preset and seed first), or ``""`` when they agree. The
    epochs are left out (a run may be continued for more), and of the model options only
    those the method reads count."""
    ran, asked = _canonical(_as_read(config)), _canonical(_as_read(cfg.resolve()))
    absent = object()
    differ = sorted((k for k in set(ran) | set(asked)
                     if k != "train.epochs" and ran.get(k, absent) != asked.get(k, absent)),
                    key=lambda k: (k.count("."), k))

    def shown(d, k):
        return repr(d[k]) if k in d else "unset"

    listed = ", ".join(f"{k} ({shown(ran, k)} in the run, {shown(asked, k)} asked)"
                       for k in differ[:4])
    return listed + (f" and {', '.join(differ[4:])}" if len(differ) > 4 else "")


def resumed_or_new(cfg: TrainConfig, ckpt_path: Path, bench_hash: str,
                   say: Callable[[str], None], bench=None,
                   open_checkpoint: Callable[[Path], Checkpoint] | None = None
                   ) -> tuple[dict | None, dict]:
    """(checkpoint to resume or None, the run's configuration). A resume must ask for the
    run's configuration (more epochs excepted; of the model options, those the method reads):
    checked before anything in OUT is written, so a refused resume changes nothing.

    ``bench``: the run's :class:`~nerflocbench.dataset.bench.Bench` when the caller opened
    one (the hashes compared without reading the manifest again), else ``cfg.bench``.
    ``open_checkpoint``: how ``ckpt_path`` is read, once (default :meth:`Checkpoint.load`;
    the command line passes its own, which turns a broken file into one line naming it)."""
    if not ckpt_path.is_file():
        if cfg.resume:
            say(f"no checkpoint in {ckpt_path.parent}: starting a new run")
        return None, cfg.resolve()
    if not cfg.resume:
        raise NerfLocBenchError(f"{ckpt_path} exists: pass --resume to continue it, or "
                                f"choose another --out")
    state = (open_checkpoint or Checkpoint.load)(ckpt_path).state
    if not is_manifest_hash(state["manifest_hash"], cfg.bench if bench is None else bench,
                            bench_hash):
        raise NerfLocBenchError(f"{ckpt_path} was trained on a benchmark with another "
                                f"manifest (hash {state['manifest_hash'][:12]}...)")
    config = state["config"]
    differ = config_differences(config, cfg)
    if differ:
        raise NerfLocBenchError(f"{ckpt_path}: --resume asks for another configuration "
                                f"than the run's: {differ}; resume with the run's "
                                f"options (see {ckpt_path.parent / 'config.json'}) or choose "
                                f"another --out")
    config = _as_read(config)   # a checkpoint written before it stored only the method's
    #                             options keeps the other methods' too: left out from now on
    if cfg.epochs is not None:
        config["train"]["epochs"] = int(cfg.epochs)
    say(f"resuming {ckpt_path} after epoch {state['epoch']}")
    return state, config


