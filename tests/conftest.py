"""Fixtures shared by several test files.

- ``make_bench`` (session) and ``bench`` (module): fabricated benchmarks
  (``tests/fixtures/fake_bench.py``), each size made once per session. A test file sets its
  bench's size once, ``BENCH = dict(clips=..., views=..., splits=..., seed=...)`` (the
  arguments of :func:`~fixtures.fake_bench.make_fake_bench`), or a test asks for another size
  with ``@pytest.mark.parametrize("bench", [dict(...)], indirect=True)``; a test that needs
  a bench of its own calls ``make_bench(...)``. Benches are shared: a test that changes files
  copies its bench first (``shutil.copytree``).
- ``iou_cases``: the reference IoU cases of ``tests/data``.
"""

import hashlib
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


def benchmark_module(name: str):
    """``benchmarks/NAME.py`` loaded as a module (the benchmarks are programs, not a package),
    for the tests that call a benchmark's functions."""
    import importlib.util
    path = Path(__file__).resolve().parents[1] / "benchmarks" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"benchmark_{name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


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


def _bench_key(size: dict) -> tuple:
    """A hashable key of ``make_fake_bench``'s arguments (lists become tuples)."""
    return tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in size.items()))


def _tree_digest(root: Path) -> str:
    """sha256 over the names and bytes of every file under ``root``."""
    h = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        h.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="session")
def make_bench(tmp_path_factory):
    """``make_bench(clips=4, views=5, splits=None, seed=0, **more) -> Path``: a fabricated
    bench of that size (the arguments of ``make_fake_bench``), made at its first request and
    shared for the session. Asking for a size again checks that no test changed its files (a
    test that changes them must copy the bench first)."""
    from fixtures.fake_bench import make_fake_bench
    made: dict[tuple, tuple[Path, str]] = {}

    def make(**size) -> Path:
        key = _bench_key(size)
        if key in made:
            path, digest = made[key]
            assert _tree_digest(path) == digest, (
                f"a test changed the shared bench {path} ({size}); copy it first")
            return path
        path = make_fake_bench(tmp_path_factory.mktemp("bench"), **size)
        made[key] = (path, _tree_digest(path))
        return path

    return make


@pytest.fixture(scope="module")
def bench(request, make_bench):
    """The test file's fabricated bench: the size of ``request.param`` (indirect
    parametrisation) or else of the file's ``BENCH`` dict."""
    size = getattr(request, "param", None)
    if size is None:
        size = getattr(request.module, "BENCH", None)
    if size is None:
        pytest.fail(f"{request.module.__name__} asks for `bench` but sets no BENCH size",
                    pytrace=False)
    return make_bench(**size)


@pytest.fixture
def torch_loads(monkeypatch):
    """Every ``torch.load`` call while the test runs, as ``(path, weights_only)`` pairs, for
    the tests that a command reads a checkpoint once (torch imported on first use)."""
    import torch
    calls: list[tuple[str, object]] = []
    real = torch.load

    def counting(f, *a, **kw):
        calls.append((str(f), kw.get("weights_only")))
        return real(f, *a, **kw)

    monkeypatch.setattr(torch, "load", counting)
    return calls
