"""Provenance of a scored run: what ``metrics.json`` records about the method and the code.

:func:`run_metadata` (method, modality, fusion, streams, head, preset, config and its hash, the
checkpoint's hash and training manifest), :func:`config_hash`, :func:`git_commit`;
file hashes are :func:`nerflocbench.hashing.file_sha256`'s.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
from functools import lru_cache
from pathlib import Path
from typing import Mapping

from ..hashing import file_sha256

__all__ = ["config_hash", "git_commit", "run_metadata"]


def config_hash(config: Mapping | None) -> str | None:
    """sha256 of the canonical JSON (sorted keys, no spaces) of a training config."""
    if config is None:
        return None
    text = json.dumps(config, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()


@lru_cache(maxsize=1)
def git_commit() -> str | None:
    """``git rev-parse HEAD`` of the toolkit's source tree, or None (no git, not a checkout)."""
    src = Path(__file__).resolve().parent
    try:
        res = subprocess.run(["git", "rev-parse", "HEAD"], cwd=src, capture_output=True,
                             text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    text = res.stdout.strip()
    return text if res.returncode == 0 and len(text) >= 7 else None


def run_metadata(state: Mapping | None = None, checkpoint: str | os.PathLike | None = None,
                 meta: Mapping | None = None) -> dict:
    """Method, modality, fusion, streams, head, preset, config and config hash of a run, from a
    checkpoint dict (``state``) or a predictions file's ``meta``; ``checkpoint_hash``."""
    out = {k: None for k in ("method", "modality", "fusion", "streams", "head", "preset",
                             "config", "config_hash", "checkpoint_hash",
                             "train_manifest_hash")}
    if state is not None:
        cfg = state.get("config") or {}
        model = cfg.get("model") or {}
        out.update(method=cfg.get("method"), modality=model.get("modality"),
                   fusion=model.get("fusion"), streams=model.get("streams"),
                   head=model.get("head"), preset=cfg.get("preset"), config=cfg,
                   config_hash=config_hash(cfg), train_manifest_hash=state.get("manifest_hash"))
    if meta:
        for k in ("method", "modality", "fusion", "streams", "head", "preset", "config_hash"):
            if out[k] is None and isinstance(meta.get(k), str):
                out[k] = meta[k]
    if checkpoint is not None:
        out["checkpoint_hash"] = file_sha256(checkpoint)
    return out
