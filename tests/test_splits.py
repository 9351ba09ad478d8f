"""The split names (:mod:`nerflocbench.dataset.splits`): defined once, read by the scorer and
the command line, and the functions that place clips and views in them."""

from __future__ import annotations

import os
import subprocess
import sys

import click
import pytest

from nerflocbench.dataset import splits
from nerflocbench.dataset.splits import (CLIP_SPLITS, SCORING_SPLITS, SPLITS, split_of_clip,
                                         view_in_split)
from nerflocbench.errors import NerfLocBenchError


def _choices(command: str, option: str) -> tuple:
    from nerflocbench.cli import main
    params = {p.name: p for p in main.commands[command].params}
    assert isinstance(params[option].type, click.Choice)
    return tuple(params[option].type.choices)


def test_the_names_and_their_order():
    assert CLIP_SPLITS == ("train", "val", "test-scenes")
    assert SPLITS == CLIP_SPLITS + ("test-views",)
    assert SCORING_SPLITS == SPLITS + ("all",)


def test_the_scorer_and_the_command_line_read_the_same_names():
    from nerflocbench.evaluation import ground_truth
    assert ground_truth.SCORING_SPLITS is SCORING_SPLITS
    for command in ("score", "ablate"):
        assert _choices(command, "split") == SCORING_SPLITS, command
    for name in SCORING_SPLITS:
        ground_truth.check_split(name)
    with pytest.raises(NerfLocBenchError, match="test-views, all"):
        ground_truth.check_split("test")


def test_a_clip_lands_in_a_clip_split_by_its_id_alone():
    got = {split_of_clip(f"clip/{i}") for i in range(200)}
    assert got == set(CLIP_SPLITS)
    assert split_of_clip("clip/7") == split_of_clip("clip/7", fractions=(0.7, 0.1, 0.2))
    assert {split_of_clip(f"clip/{i}", fractions=(1, 0, 0)) for i in range(50)} == {"train"}


def test_every_view_is_in_exactly_one_view_split():
    every = splits.TEST_VIEW_EVERY
    for clip_split in CLIP_SPLITS:
        for view in range(2 * every):
            homes = [s for s in SPLITS if view_in_split(s, clip_split, view)]
            assert len(homes) == 1, (clip_split, view, homes)
            assert view_in_split("all", clip_split, view)
    assert view_in_split("test-views", "train", every - 1)
    assert not view_in_split("train", "train", every - 1)


def test_an_unknown_split_is_refused_with_every_name():
    with pytest.raises(ValueError) as err:
        view_in_split("test", "train", 0)
    for name in SCORING_SPLITS:
        assert name in str(err.value)


def test_the_command_line_starts_without_numpy():
    # the split names come from a module without numpy, the protocol names only when shown
    code = "import sys, nerflocbench.cli; print(sorted({'numpy', 'torch'} & set(sys.modules)))"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "[]"
