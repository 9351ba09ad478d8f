"""Seeded fuzzing of both pbdata files: every damaged clip either reads or raises ClipFormatError."""

from __future__ import annotations

import struct
import warnings

import numpy as np
import pytest

from nerflocbench.io import Clip, ClipFormatError, read_clip

from conftest import SHARED_DATA

SAMPLE = SHARED_DATA / "pbdata_sample"

NAMES = ("geometry.pbdata", "annotation.pbdata")


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b, n = n & 0x7F, n >> 7
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _reframe_varint(data: bytes) -> bytes:
    """The geometry re-framed with protobuf's varint length prefixes (wrong for Objectron)."""
    out, off = bytearray(), 0
    while off < len(data):
        (n,) = struct.unpack_from("<I", data, off)
        out += _varint(n) + data[off + 4:off + 4 + n]
        off += 4 + n
    return bytes(out)


def _mutate(rng: np.random.Generator, data: bytes, name: str, kind: str) -> bytes:
    b = bytearray(data)
    if kind == "truncate":
        return bytes(b[: int(rng.integers(0, len(b)))])
    if kind == "flip":
        for _ in range(int(rng.integers(1, 9))):
            b[int(rng.integers(0, len(b)))] ^= 1 << int(rng.integers(0, 8))
        return bytes(b)
    if kind == "random":
        return rng.integers(0, 256, int(rng.integers(0, 600)), dtype=np.uint8).tobytes()
    if kind == "overwrite":  # a run of random bytes inside the file
        start = int(rng.integers(0, len(b)))
        run = rng.integers(0, 256, int(rng.integers(1, 40)), dtype=np.uint8).tobytes()
        b[start:start + len(run)] = run
        return bytes(b)
    if kind == "framing":
        if name == "geometry.pbdata":
            return _reframe_varint(data)
        return struct.pack("<I", len(data)) + data  # a length prefix where none belongs
    if kind == "prefix":  # a huge or off-by-some length prefix
        if name == "geometry.pbdata":
            (n,) = struct.unpack_from("<I", data, 0)
            return struct.pack("<I", n + int(rng.integers(1, 2 ** 31))) + bytes(b[4:])
        return bytes(b) + b"\x12\xff\xff\x03"  # a sub-message length past the end
    raise AssertionError(kind)


KINDS = ("truncate", "flip", "random", "overwrite", "framing", "prefix")


def test_fuzz_pbdata_reads_or_raises_clip_format_error(tmp_path):
    rng = np.random.default_rng(20261213)
    originals = {n: (SAMPLE / n).read_bytes() for n in NAMES}
    folder = tmp_path / "clip"
    folder.mkdir()
    outcomes = {"read": 0, "error": 0}
    for case in range(200):
        name = NAMES[case % 2]
        kind = KINDS[(case // 2) % len(KINDS)]
        for n in NAMES:
            (folder / n).write_bytes(originals[n])
        (folder / name).write_bytes(_mutate(rng, originals[name], name, kind))
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                clip = read_clip(folder, video=False)
        except ClipFormatError as exc:
            assert "clip clip" in str(exc), (case, kind, name, str(exc))
            outcomes["error"] += 1
        except Exception as exc:  # pragma: no cover - the failure this test exists for
            pytest.fail(f"case {case} ({kind} of {name}) raised {type(exc).__name__}: {exc}")
        else:
            assert isinstance(clip, Clip)
            assert np.all(np.isfinite(clip.cam_to_world)) and np.all(np.isfinite(clip.intrinsics))
            assert np.all(clip.intrinsics[:, 0, 0] > 0) and np.all(clip.intrinsics[:, 1, 1] > 0)
            assert len(clip.annotations) == clip.num_frames
            outcomes["read"] += 1
    # both outcomes happen, so the cases are neither all harmless nor all fatal
    assert outcomes["error"] >= 50 and outcomes["read"] >= 5, outcomes


@pytest.mark.parametrize("name", NAMES)
def test_wrong_framing_is_an_error(tmp_path, name):
    originals = {n: (SAMPLE / n).read_bytes() for n in NAMES}
    for n in NAMES:
        (tmp_path / n).write_bytes(originals[n])
    rng = np.random.default_rng(0)
    (tmp_path / name).write_bytes(_mutate(rng, originals[name], name, "framing"))
    with pytest.raises(ClipFormatError):
        read_clip(tmp_path, video=False)


def test_empty_and_garbage_files(tmp_path):
    for n in NAMES:
        (tmp_path / n).write_bytes(b"")
    with pytest.raises(ClipFormatError, match="empty"):
        read_clip(tmp_path, video=False)
    (tmp_path / "geometry.pbdata").write_bytes((SAMPLE / "geometry.pbdata").read_bytes())
    (tmp_path / "annotation.pbdata").write_bytes(b"\xff" * 64)
    with pytest.raises(ClipFormatError, match="annotation"):
        read_clip(tmp_path, video=False)
