"""Fixtures shared by several test files."""

import json
from pathlib import Path

import pytest

#: The project's shared test data, beside the checkout (``../shared/data``).
SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


@pytest.fixture(scope="session")
def iou_cases():
    """The 100 cases of ``iou3d_vectors.json`` (boxes, keypoints, expected IoU)."""
    path = SHARED_DATA / "iou3d_vectors.json"
    if not path.exists():
        pytest.skip(f"test vectors not found at {path}")
    return json.loads(path.read_text())["cases"]
