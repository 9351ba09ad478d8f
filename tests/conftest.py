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


@pytest.fixture(autouse=True, scope="session")
def _private_verify_cache(tmp_path_factory):
    """The toolkit's cache of verified checksums (``nerflocbench.dataset.verify``) in a
    temporary folder for the whole session, never the user's ``~/.cache/nerflocbench``."""
    import os
    old = os.environ.get("NERFLOCBENCH_CACHE_DIR")
    os.environ["NERFLOCBENCH_CACHE_DIR"] = str(tmp_path_factory.mktemp("verify-cache"))
    yield
    if old is None:
        os.environ.pop("NERFLOCBENCH_CACHE_DIR", None)
    else:
        os.environ["NERFLOCBENCH_CACHE_DIR"] = old
