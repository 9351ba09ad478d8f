"""Lazy video frames through OpenCV (``cv2.VideoCapture``), and the writer used for clips.

Frames come out as (H, W, 3) uint8 RGB in the clip's *portrait* orientation. A decoder that
honours a rotation tag already returns portrait frames; one that does not (or a file without a
tag holding landscape frames) returns landscape frames, which are turned 90 degrees clockwise
(``u_p = H_l - v_l, v_p = u_l``) so that frames, intrinsics and keypoints agree.

Frame count policy: at open time the container's ``CAP_PROP_FRAME_COUNT`` is trusted when it is
positive (MOV/MP4 store it exactly); when it is not, the frames are counted by grabbing them
once. Either way, :meth:`VideoFrames.iter_frames` verifies the count as it decodes and raises
:class:`~nerflocbench.io.clip.ClipFormatError` if the stream ends early or holds extra frames,
and :meth:`VideoFrames.__call__` raises if a frame cannot be decoded.

Memory: nothing holds more than ``cache_size`` decoded frames (default 4, about 33 MB at
1440 x 1920), so a 300-frame full-size clip never needs gigabytes.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from pathlib import Path
from typing import Iterator

import numpy as np

from .clip import ClipFormatError
from ..errors import NerfLocBenchError

#: How far ahead of the decoder's position a request may be served by decoding forward
#: instead of seeking (seeking costs a keyframe decode plus the frames up to the target).
_FORWARD_WINDOW = 16

#: Codecs tried by :func:`write_video`, best first: FourCC, human name. PNG-in-MOV is lossless
#: (decoded frames equal the written ones bit for bit: PSNR infinite) and OpenCV's bundled
#: FFmpeg both writes and reads it, seeking included; FFV1 (also lossless) is the fallback.
#: Lossy codecs (MJPG, MPEG-4 part 2) are not offered: their decoding error would be of the
#: order of the error a NeRF fit is judged by, since the frames feed the fit (their PSNR and
#: the PNG codec's cost: docs/MEASUREMENTS.md, "Clip video codecs").
VIDEO_CODECS = (("png ", "PNG (lossless)"), ("FFV1", "FFV1 (lossless)"))


#: OpenCV's FFmpeg backend prints FFmpeg's own log lines (``[mov,mp4,...] moov atom not
#: found``) straight onto stderr when it opens a broken file; the toolkit says what is wrong
#: in its own one-line error instead (:func:`container_problem`). The backend reads this
#: variable once, when it first opens a file, and -8 is FFmpeg's ``AV_LOG_QUIET``; a value
#: the user set is kept (e.g. 32, ``AV_LOG_INFO``, to see FFmpeg's messages).
FFMPEG_LOG_ENV = "OPENCV_FFMPEG_LOGLEVEL"


def _cv2():
    os.environ.setdefault(FFMPEG_LOG_ENV, "-8")   # before the first capture or writer
    try:
        import cv2
    except ImportError as exc:  # pragma: no cover - opencv is a core dependency
        raise NerfLocBenchError(f"OpenCV (cv2) is needed to read or write video: {exc}") from exc
    return cv2


#: The top-level atoms (boxes) a QuickTime / MP4 file may start with.
_FIRST_ATOMS = {b"ftyp", b"moov", b"mdat", b"wide", b"free", b"skip", b"pnot", b"uuid"}


def container_problem(path: Path | str) -> str | None:
    """Why ``path`` cannot be a QuickTime / MP4 video, from its top-level atoms (each a
    4-byte big-endian size, then a 4-byte type): ``"empty file"``, ``"not a QuickTime / MP4
    file"``, ``"no 'moov' atom (the file is truncated?)"``, or None when the container looks
    whole (a decoder may still fail on its frames). Reads 8 bytes per atom, never the data."""
    path = Path(path)
    try:
        size = path.stat().st_size
        if size == 0:
            return "empty file"
        with open(path, "rb") as fh:
            offset, first = 0, True
            while offset + 8 <= size:
                fh.seek(offset)
                head = fh.read(16)
                n, kind = int.from_bytes(head[:4], "big"), head[4:8]
                if first and kind not in _FIRST_ATOMS:
                    return "not a QuickTime / MP4 file"
                first = False
                if kind == b"moov":
                    return None
                if n == 1 and len(head) >= 16:    # a 64-bit size follows the type
                    n = int.from_bytes(head[8:16], "big")
                elif n == 0:                      # the last atom, to the end of the file
                    n = size - offset
                if n < 8:
                    return "not a QuickTime / MP4 file (an atom with a bad size)"
                offset += n
    except OSError as exc:
        return f"cannot be read ({exc.strerror or exc})"
    return "no 'moov' atom (the file is truncated?)" if not first else \
        "not a QuickTime / MP4 file"


def probe_video(path: Path | str, clip_name: str) -> tuple[int, int, int]:
    """Open a video and return ``(width, height, num_frames)`` of its decoded frames.

    The size is the one of the first decoded frame (pixels, as the decoder returns it, before
    any turn to portrait); ``num_frames`` follows the policy in the module docstring.

    Raises:
        ClipFormatError: the file cannot be opened or holds no decodable frame.
    """
    cv2 = _cv2()
    path = Path(path)
    try:
        cap = cv2.VideoCapture(str(path))
    except Exception as exc:  # cv2.error and friends
        raise ClipFormatError(f"clip {clip_name}: cannot open video {path}: {exc}") from None
    try:
        if not cap.isOpened():
            why = container_problem(path)
            raise ClipFormatError(f"clip {clip_name}: cannot open video {path}"
                                  + (f": {why}" if why else ""))
        ok, frame = cap.read()
        if not ok or frame is None or frame.ndim != 3:
            raise ClipFormatError(f"clip {clip_name}: video {path} has no decodable frame")
        height, width = frame.shape[:2]
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        if count <= 0:  # container does not say: count by grabbing
            count = 1
            while cap.grab():
                count += 1
        return int(width), int(height), count
    except ClipFormatError:
        raise
    except Exception as exc:
        raise ClipFormatError(f"clip {clip_name}: cannot decode video {path}: {exc}") from None
    finally:
        cap.release()


class VideoFrames:
    """Random and sequential access to a video's frames, decoded on demand.

    Args:
        path: the video file.
        num_frames: the number of frames the clip has (N).
        rotate: turn each decoded frame 90 degrees clockwise (landscape -> portrait).
        size: the portrait frame size ``(width, height)`` every returned frame must have.
        clip_name: used in error messages.
        cache_size: how many decoded frames to keep (LRU).

    ``frames(i)`` returns frame ``i`` as (H, W, 3) uint8 RGB. It serves a cached frame, decodes
    forward from the open decoder's position when ``i`` is a little ahead of it, and seeks
    otherwise. :meth:`iter_frames` decodes every frame in order with its own decoder.
    """

    def __init__(self, path: Path | str, num_frames: int, rotate: bool,
                 size: tuple[int, int], clip_name: str, cache_size: int = 4):
        self.path = Path(path)
        self.num_frames = int(num_frames)
        self.rotate = bool(rotate)
        self.size = (int(size[0]), int(size[1]))
        self.clip_name = clip_name
        self.cache_size = max(1, int(cache_size))
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self._cap = None
        self._next = 0  # index of the frame the open decoder returns next

    # ----------------------------------------------------------------- helpers
    def _error(self, what: str) -> ClipFormatError:
        return ClipFormatError(f"clip {self.clip_name}: video {self.path}: {what}")

    def _open(self):
        cv2 = _cv2()
        try:
            cap = cv2.VideoCapture(str(self.path))
        except Exception as exc:
            raise self._error(f"cannot open: {exc}") from None
        if not cap.isOpened():
            raise self._error("cannot open")
        return cap

    def _convert(self, bgr: np.ndarray, i: int) -> np.ndarray:
        cv2 = _cv2()
        if bgr is None or bgr.ndim != 3 or bgr.shape[2] != 3:
            raise self._error(f"frame {i} is not a 3-channel image")
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        if self.rotate:
            rgb = cv2.rotate(rgb, cv2.ROTATE_90_CLOCKWISE)
        w, h = self.size
        if rgb.shape[:2] != (h, w):
            raise self._error(f"frame {i} is {rgb.shape[1]}x{rgb.shape[0]} after orientation, "
                              f"expected {w}x{h}")
        return np.ascontiguousarray(rgb)

    def _remember(self, i: int, frame: np.ndarray) -> None:
        self._cache[i] = frame
        self._cache.move_to_end(i)
        while len(self._cache) > self.cache_size:
            self._cache.popitem(last=False)

    # ------------------------------------------------------------------ access
    def __call__(self, i: int) -> np.ndarray:
        """Frame ``i`` (0 <= i < N) as (H, W, 3) uint8 RGB, portrait."""
        i = int(i)
        if not 0 <= i < self.num_frames:
            raise IndexError(f"clip {self.clip_name}: frame {i} out of range 0..{self.num_frames - 1}")
        hit = self._cache.get(i)
        if hit is not None:
            self._cache.move_to_end(i)
            return hit
        cv2 = _cv2()
        try:
            if self._cap is None:
                self._cap = self._open()
                self._next = 0
            if not (self._next <= i < self._next + _FORWARD_WINDOW):
                self._cap.set(cv2.CAP_PROP_POS_FRAMES, i)
                self._next = i
            while self._next < i:
                if not self._cap.grab():
                    raise self._error(f"stream ended before frame {i}")
                self._next += 1
            ok, bgr = self._cap.read()
        except ClipFormatError:
            self.close()
            raise
        except Exception as exc:  # cv2.error
            self.close()
            raise self._error(f"cannot decode frame {i}: {exc}") from None
        if not ok:
            self.close()
            raise self._error(f"cannot decode frame {i}")
        self._next = i + 1
        frame = self._convert(bgr, i)
        self._remember(i, frame)
        return frame

    def iter_frames(self) -> Iterator[np.ndarray]:
        """Yield frames 0..N-1 in order, (H, W, 3) uint8 RGB, decoding one at a time.

        Raises:
            ClipFormatError: the stream ends before N frames or holds more than N.
        """
        cap = self._open()
        try:
            for i in range(self.num_frames):
                try:
                    ok, bgr = cap.read()
                except Exception as exc:
                    raise self._error(f"cannot decode frame {i}: {exc}") from None
                if not ok:
                    raise self._error(f"stream ended after {i} frames, expected {self.num_frames}")
                yield self._convert(bgr, i)
            try:
                extra = cap.grab()
            except Exception:
                extra = False
            if extra:
                raise self._error(f"holds more than the {self.num_frames} frames of its geometry")
        finally:
            cap.release()

    def close(self) -> None:
        """Release the random-access decoder (frames are still readable: it reopens)."""
        if self._cap is not None:
            try:
                self._cap.release()
            except Exception:  # pragma: no cover
                pass
        self._cap = None
        self._next = 0

    def __getstate__(self):
        """Picklable (e.g. for DataLoader workers): the decoder and cache are not carried."""
        state = self.__dict__.copy()
        state["_cap"], state["_next"], state["_cache"] = None, 0, OrderedDict()
        return state

    def __del__(self):  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass


def write_video(path: Path | str, frames, size: tuple[int, int], fps: float = 30.0,
                expected: int | None = None) -> int:
    """Write RGB frames to ``path`` (a .MOV container), losslessly; return the frame count.

    Args:
        path: output file (its extension selects the container; ``video.MOV`` for clips).
        frames: iterable of (H, W, 3) uint8 RGB frames, all of ``size``.
        size: ``(width, height)`` in pixels.
        fps: frames per second stored in the container.
        expected: if given, the number of frames that must be written.

    The codec is the first of :data:`VIDEO_CODECS` that OpenCV's FFmpeg can open.

    Raises:
        NerfLocBenchError: no codec can be opened, a frame has the wrong shape or dtype, or the
            count differs from ``expected``.
    """
    cv2 = _cv2()
    path = Path(path)
    width, height = int(size[0]), int(size[1])
    if not (fps > 0 and np.isfinite(fps)):
        raise NerfLocBenchError(f"video {path}: fps must be positive, got {fps}")
    writer = None
    tried = []
    for fourcc, name in VIDEO_CODECS:
        try:
            w = cv2.VideoWriter(str(path), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*fourcc),
                                float(fps), (width, height))
        except Exception as exc:
            tried.append(f"{name}: {exc}")
            continue
        if w.isOpened():
            writer = w
            break
        w.release()
        tried.append(name)
    if writer is None:
        raise NerfLocBenchError(f"video {path}: OpenCV cannot open a writer "
                                f"(tried {', '.join(tried)})")
    count = 0
    try:
        for frame in frames:
            frame = np.asarray(frame)
            if frame.shape != (height, width, 3) or frame.dtype != np.uint8:
                raise NerfLocBenchError(
                    f"video {path}: frame {count} is {frame.shape} {frame.dtype}, "
                    f"expected ({height}, {width}, 3) uint8 RGB")
            writer.write(cv2.cvtColor(np.ascontiguousarray(frame), cv2.COLOR_RGB2BGR))
            count += 1
    finally:
        writer.release()
    if expected is not None and count != expected:
        raise NerfLocBenchError(f"video {path}: wrote {count} frames, the clip has {expected}")
    return count
