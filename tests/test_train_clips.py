"""benchmarks/train_clips.py: its variants differ in their train clips alone."""

import pytest

from conftest import benchmark_module


def test_variants_parse_and_sort():
    tc = benchmark_module("train_clips")
    assert tc.parse_variants("18:30, 9:60,18:30") == [(9, 60), (18, 30)]
    for bad in ("9", "9:x", "0:10", ""):
        with pytest.raises(SystemExit):
            tc.parse_variants(bad)


def test_a_larger_train_split_only_adds_train_clips():
    from nerflocbench.dataset.splits import split_of_clip
    from nerflocbench.demo import demo_clip_seeds
    tc = benchmark_module("train_clips")
    small = tc.variant_config("hard", 9, 60, ("nerfloc",))
    large = tc.variant_config("hard", 27, 20, ("nerfloc",))
    assert (small.epochs, large.epochs, large.methods, large.references) == \
        (60, 20, ("nerfloc",), ("geometric",))
    assert large.split_clips[1:] == small.split_clips[1:]
    by = {}
    for cfg in (small, large):
        seeds = demo_clip_seeds(cfg)
        by[cfg.split_clips[0]] = {sp: {s for s in seeds
                                       if split_of_clip(f"synth_{s:05d}", cfg.fractions) == sp}
                                  for sp in ("train", "val", "test-scenes")}
    assert by[9]["val"] == by[27]["val"] and by[9]["test-scenes"] == by[27]["test-scenes"]
    assert by[9]["train"] < by[27]["train"] and len(by[27]["train"]) == 27
