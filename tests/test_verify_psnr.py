"""verify and the held-out PSNR: a manifest entry's PSNR is its shard's (the raw protocol's,
the one ``poor_fit`` is decided on); the aligned one is recorded beside, never flagged on."""

import json
import shutil
from pathlib import Path

import pytest

from fixtures.fake_bench import make_fake_bench
from nerflocbench.dataset import verify as verify_mod
from nerflocbench.errors import NerfLocBenchError


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    return make_fake_bench(tmp_path_factory.mktemp("psnr"), clips=2, views=3,
                           splits=["train", "test-scenes"], seed=5)


@pytest.fixture
def b(bench, tmp_path):
    return Path(shutil.copytree(bench, tmp_path / "b"))


def _edit_entry(b: Path, fn) -> dict:
    man = json.loads((b / "manifest.json").read_text())
    entry = next(e for e in man["shards"] if e["split"] == "test-scenes")
    fn(entry)
    (b / "manifest.json").write_text(json.dumps(man, indent=2))
    return entry


def _refused(b: Path, *words) -> None:
    problems = verify_mod.bench_problems(b)
    assert problems and all(w in problems[0] for w in words), problems
    with pytest.raises(NerfLocBenchError) as exc:
        verify_mod.verify_bench(b)
    assert str(exc.value) == problems[0]


def test_an_honest_bench_passes(bench):
    assert verify_mod.bench_problems(bench) == []


def test_a_manifest_psnr_other_than_the_shards_is_refused(b):
    """Say the aligned protocol's figure listed instead of the shard's raw one."""
    entry = _edit_entry(b, lambda e: e.__setitem__("nerf_psnr_heldout",
                                                   e["nerf_psnr_heldout"] + 4.0))
    _refused(b, entry["file"], "held-out PSNR", "raw protocol")


def test_an_aligned_psnr_is_recorded_beside_never_flagged_on(b):
    _edit_entry(b, lambda e: e.__setitem__("nerf_psnr_heldout_aligned",
                                           e["nerf_psnr_heldout"] + 4.0))
    assert verify_mod.bench_problems(b) == []
    _edit_entry(b, lambda e: e.__setitem__("nerf_psnr_heldout_aligned", "high"))
    _refused(b, "nerf_psnr_heldout_aligned", "not a number")


def test_poor_fit_must_follow_the_shards_psnr(b):
    """The fake shards are at 30 dB with no min_psnr: a poor_fit flag is refused."""
    entry = _edit_entry(b, lambda e: e.__setitem__("poor_fit", True))
    man = json.loads((b / "manifest.json").read_text())
    man["poor_fits"] = [entry["clip_id"]]
    (b / "manifest.json").write_text(json.dumps(man, indent=2))
    _refused(b, "poor_fit True")
