"""Schemas as data: .proto, JSON and YAML files read by writers, readers and validators.

Installed as ``nerflocbench.data_specs``; :func:`spec_path` locates a file in it.
"""

from pathlib import Path


def spec_path(name: str) -> Path:
    """Absolute path of the schema file ``name`` inside ``data_specs/``."""
    p = Path(__file__).resolve().parent / name
    if not p.exists():
        raise FileNotFoundError(f"no schema file {name!r} in {p.parent}")
    return p
