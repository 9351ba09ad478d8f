"""Fixtures shared by several test files."""

import json
import os
from pathlib import Path

import pytest


def _shared_data() -> Path:
    """The project's shared test data: ``$NERFLOCBENCH_SHARED_DATA``, else ``../shared/data``
    beside the checkout, else ``/work/shared/data`` (a clone elsewhere on this machine)."""
    env = os.environ.get("NERFLOCBENCH_SHARED_DATA")
    if env:
        return Path(env)
    beside = Path(__file__).resolve().parents[2] / "shared" / "data"
    return beside if beside.exists() else Path("/work/shared/data")


#: The project's shared test data (see :func:`_shared_data`).
SHARED_DATA = _shared_data()


@pytest.fixture(scope="session")
def iou_cases():
    """The 100 cases of ``iou3d_vectors.json`` (boxes, keypoints, expected IoU)."""
    path = SHARED_DATA / "iou3d_vectors.json"
    if not path.exists():
        pytest.skip(f"test vectors not found at {path}")
    return json.loads(path.read_text())["cases"]
