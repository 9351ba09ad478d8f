"""Splits of a NeRFLocBench dataset.

- ``train``, ``val`` and ``test-scenes`` are disjoint sets of whole clips. By default a clip's
  split is fixed by a stable hash of its id: ``u = int(sha256(clip_id.encode('utf-8'))[:8
  bytes], big-endian) / 2**64`` in [0, 1); ``u < f_train`` -> train, ``u < f_train + f_val`` ->
  val, else test-scenes (default fractions 0.7 / 0.1 / 0.2). The hash depends on nothing but the
  id, so adding clips never moves existing ones. Public index lists (Objectron's
  ``*_annotations_train`` / ``*_annotations_test``) may be given instead: their train ids are
  split into train and val by the same hash (renormalised), their test ids are test-scenes.
- ``test-views`` holds out every 5th observation view (view index % 5 == 4) of the train
  clips; those views are not in ``train``.
"""

from __future__ import annotations

import hashlib
from typing import Iterable

#: The splits a clip is placed in (the manifest's ``splits`` keys), in this order.
CLIP_SPLITS = ("train", "val", "test-scenes")
#: Every split of views: the clip splits, then ``test-views`` (held-out views of train clips).
SPLITS = CLIP_SPLITS + ("test-views",)
#: What a scorer may be asked for: every split, or ``all`` (every view of the benchmark).
SCORING_SPLITS = SPLITS + ("all",)
TEST_VIEW_EVERY = 5


def clip_hash_fraction(clip_id: str) -> float:
    """The stable number in [0, 1) that places ``clip_id`` in a split."""
    digest = hashlib.sha256(clip_id.encode("utf-8")).digest()
    return int.from_bytes(digest[:8], "big") / 2.0 ** 64


def split_of_clip(clip_id: str, fractions: tuple[float, float, float] = (0.7, 0.1, 0.2),
                  public_test_ids: Iterable[str] | None = None,
                  public_train_ids: Iterable[str] | None = None) -> str:
    """``train``, ``val`` or ``test-scenes`` for a clip (see the module docstring)."""
    f_train, f_val, f_test = fractions
    total = f_train + f_val + f_test
    if min(fractions) < 0 or total <= 0:
        raise ValueError(f"split fractions must be non-negative with a positive sum, got {fractions}")
    u = clip_hash_fraction(clip_id)
    if public_test_ids is not None or public_train_ids is not None:
        test = set(public_test_ids or ())
        if clip_id in test:
            return "test-scenes"
        if public_train_ids is not None and clip_id not in set(public_train_ids):
            raise ValueError(f"clip {clip_id} is in neither public index list")
        return "train" if u < f_train / max(f_train + f_val, 1e-12) else "val"
    if u < f_train / total:
        return "train"
    if u < (f_train + f_val) / total:
        return "val"
    return "test-scenes"


def parse_fractions(text: str) -> tuple[float, float, float]:
    """``"70/10/20"`` or ``"0.7,0.1,0.2"`` -> (0.7, 0.1, 0.2) normalised."""
    parts = [p for p in text.replace(",", "/").split("/") if p.strip()]
    if len(parts) != 3:
        raise ValueError(f"expected three split fractions like 70/10/20, got {text!r}")
    vals = [float(p) for p in parts]
    if min(vals) < 0 or sum(vals) <= 0:
        raise ValueError(f"split fractions must be non-negative with a positive sum, got {text!r}")
    s = sum(vals)
    return tuple(v / s for v in vals)  # type: ignore[return-value]


def view_in_split(split: str, clip_split: str, view_index: int) -> bool:
    """Whether view ``view_index`` of a clip in ``clip_split`` belongs to ``split``."""
    held = view_index % TEST_VIEW_EVERY == TEST_VIEW_EVERY - 1
    if split == "all":
        return True
    if split == "train":
        return clip_split == "train" and not held
    if split == "test-views":
        return clip_split == "train" and held
    if split in ("val", "test-scenes"):
        return clip_split == split
    raise ValueError(f"unknown split {split!r}; expected one of {', '.join(SCORING_SPLITS)}")
