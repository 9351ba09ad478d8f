"""The one sha256 of a file's bytes: shard checksums in the manifest, the verification that
compares them, and the hashes of checkpoints, predictions and manifest files that
``metrics.json`` and checkpoints record.

Foundation layer: imports nothing of the toolkit, so that every layer hashes files the same way.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

__all__ = ["file_sha256"]

#: Bytes read at a time: files are hashed in blocks so that a shard of gigabytes is never
#: held in memory whole.
BLOCK_BYTES = 1 << 20


def file_sha256(path: str | os.PathLike) -> str:
    """Hex sha256 (64 lowercase hex digits) of the bytes of the file at ``path``."""
    h = hashlib.sha256()
    with open(Path(path), "rb") as f:
        for block in iter(lambda: f.read(BLOCK_BYTES), b""):
            h.update(block)
    return h.hexdigest()
