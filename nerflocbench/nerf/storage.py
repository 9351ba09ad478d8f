"""Saving a fitted field to ``field.pt`` and loading it back, whatever its registered type.

On disk: ``{"type_config": JSON text {"type": class name, "config": constructor keyword
arguments}, "state_dict": tensors}``, only tensors and strings, so that
``torch.load(weights_only=True)`` reads it. A type loads when it is in
:data:`~nerflocbench.nerf.field.FIELD_TYPES`: the grid field, and the original NeRF of
:mod:`.vanilla`, imported here for that registration alone.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from ..atomic import atomic_path
from ..errors import NerfLocBenchError, one_line
from . import vanilla  # noqa: F401  (registers VanillaNeRF)
from .field import FIELD_TYPES, GridField, RadianceField


def save_field(result_or_field, out_dir) -> Path:
    """Write ``out_dir/field.pt``: ``{"type_config": JSON string, "state_dict": tensors}``.

    Only tensors and strings are stored (loadable with ``torch.load(weights_only=True)``).
    Returns the path written.
    """
    field = getattr(result_or_field, "field", result_or_field)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg = json.dumps({"type": type(field).__name__, "config": field.config()})
    state = {k: v.detach().cpu() for k, v in field.state_dict().items()}
    path = out / "field.pt"
    with atomic_path(path, keep_name=True) as tmp:
        torch.save({"type_config": cfg, "state_dict": state}, tmp)
    return path


def load_field(path, device="cpu") -> RadianceField:
    """Rebuild a field saved by :func:`save_field` (``path`` = the file or its folder)."""
    path = Path(path)
    if path.is_dir():
        path = path / "field.pt"
    try:  # whatever the bytes are (a foreign pickle, a list, a wrong config): one line
        blob = torch.load(path, map_location=device, weights_only=True)
        meta = json.loads(blob["type_config"])
        cls = FIELD_TYPES[meta["type"]]
        field = cls(**meta["config"])
        state = blob["state_dict"]
        if isinstance(field, GridField):
            field.occupancy = state["occupancy"].clone()
        field.load_state_dict(state)
    except Exception as exc:  # noqa: BLE001
        raise NerfLocBenchError(f"{path}: not a saved field ({one_line(exc, 160)})") from None
    return field.to(device)
