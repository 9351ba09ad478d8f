"""Tests of the hard suite's distractors (nerflocbench.io.synth, ``targets``): objects of classes
outside ``targets`` are rendered but never annotated, every clip holds ``min_targets`` target
objects, and without ``targets`` the hard suite's output stays byte for byte what it was."""

from __future__ import annotations

import hashlib

import pytest

from nerflocbench.io.synth import build_synthetic_capture, generate_clips


# ------------------------------------------------------ the default hard suite is frozen
#: sha256 of every file (and of the raw in-memory frames) of small hard clips, recorded before
#: ``targets`` was added: without ``targets`` the hard suite's output must not change, so
#: clips already generated stay the same. (video.MOV's bytes depend on the OpenCV/FFmpeg build
#: as well; the frames' digest does not.)
HARD_GOLDEN = [
    (dict(seed=33, num_frames=4, width=45, height=60, suite="hard"), {
        "annotation.pbdata": "8dc9cac3dc3fca7eb2e655ee979a3918fa637fac44bc11bfbb2727a4660768ae",
        "geometry.pbdata": "781387f396fc7efcb97ff999894c6a141af59abc88e9e4a6d72807e8d940733c",
        "synth_info.json": "3f74a4a471dbd8ae3d83a0b55741b92a2776ba6e92db7f1ca027ad5d087b774c",
        "video.MOV": "8e211a85f1bc867719b8913c1a8ff345b74c54d2ceea263e79552f88c0a199cd",
        "frames": "16a68fc0ed35f0d9f4372acbc568841488b7dd75eb7528052d5a9c42f9dbe8db"}),
    (dict(seed=9, num_frames=3, width=45, height=60, suite="hard",
          category_pool=("cup", "chair", "book"), num_objects=5), {
        "annotation.pbdata": "acc306254ca1e7d7a8bce4cd9b0239b5cb4c67792d175e49688131b3ab9bbf63",
        "geometry.pbdata": "411e0f86f585afe80ffa98ba0c237208abf286dd48517fc797cd002f32c51b89",
        "synth_info.json": "0e8625bc79f3f830689c577be7741bed8ccd6a21d1e34e2e8bb4f8b33b865117",
        "video.MOV": "4a7c2187b1b821b6797eca63cb8b70d00ac201e84b2f53898dcb3dec0e14f59d",
        "frames": "2f566821bbd51f7c9339b89cd85116cc96b245de02bbb3ab423742856496fdb3"}),
]


@pytest.mark.parametrize("kwargs,digests", HARD_GOLDEN)
def test_default_hard_suite_output_is_byte_identical(tmp_path, kwargs, digests):
    folder = generate_clips(tmp_path, num_clips=1, progress=False, **kwargs)[0]
    got = {f.name: hashlib.sha256(f.read_bytes()).hexdigest() for f in folder.iterdir()}
    kw = dict(kwargs)
    cap = build_synthetic_capture(kw.pop("seed"), kw.pop("num_frames"), kw.pop("width"),
                                  kw.pop("height"), **kw)
    h = hashlib.sha256()
    for frame in cap.frames:
        h.update(frame.tobytes())
    got["frames"] = h.hexdigest()
    assert got == digests
