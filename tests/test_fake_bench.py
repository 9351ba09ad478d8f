"""The fabricated benches of the test suite (``tests/fixtures/fake_bench.py`` and conftest's
``make_bench`` / ``bench``): one bench per size for the session, its size set once per file or
per test, and a test that changes a shared bench named."""

import json

import pytest

#: This file's bench (the ``bench`` fixture of conftest.py): its size set once for the file.
BENCH = dict(clips=1, views=2, seed=21)


def _manifest(bench):
    return json.loads((bench / "manifest.json").read_text())


def test_one_bench_per_size(make_bench, bench):
    assert make_bench(**BENCH) == bench
    other = make_bench(clips=2, views=2, seed=21)
    assert other != bench
    assert len(_manifest(bench)["shards"]) == 1 and len(_manifest(other)["shards"]) == 2
    assert make_bench(clips=2, views=2, seed=21, splits=["train", "train"]) != other


@pytest.mark.parametrize("bench", [dict(clips=2, views=3, seed=22,
                                        splits=["train", "test-scenes"])], indirect=True)
def test_a_test_asks_for_its_own_size(bench):
    entries = _manifest(bench)["shards"]
    assert sorted(e["split"] for e in entries) == ["test-scenes", "train"]
    assert {e["views"] for e in entries} == {3}


def test_a_changed_shared_bench_is_named(make_bench):
    size = dict(clips=1, views=1, seed=23)
    bench = make_bench(**size)
    manifest = bench / "manifest.json"
    before = manifest.read_bytes()
    manifest.write_bytes(before + b" ")
    try:
        with pytest.raises(AssertionError, match="changed the shared bench"):
            make_bench(**size)
    finally:
        manifest.write_bytes(before)
    assert make_bench(**size) == bench
