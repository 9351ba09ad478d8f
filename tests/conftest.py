"""Fixtures shared by several test files."""

import json
from pathlib import Path

import pytest

#: The reference data the suite reads, kept in the repository (copied from the project's
#: shared test data; ``tests/data/README.md`` says what each file is). A missing file is an
#: error, never a skip: a clone anywhere tests the same things.
DATA = Path(__file__).resolve().parent / "data"
SHARED_DATA = DATA  # the name the test modules import


def data_file(name: str) -> Path:
    """``tests/data/<name>``; fails the test loudly when it is missing."""
    path = DATA / name
    if not path.exists():
        pytest.fail(f"test data {path} is missing from the checkout", pytrace=False)
    return path


@pytest.fixture(scope="session")
def iou_cases():
    """The 100 cases of ``iou3d_vectors.json`` (boxes, keypoints, expected IoU)."""
    return json.loads(data_file("iou3d_vectors.json").read_text())["cases"]
