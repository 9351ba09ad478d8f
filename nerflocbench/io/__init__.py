"""Clip formats: Objectron (read and write), nerfstudio scenes (read), and the in-memory Clip.

- :func:`read_clip` reads one clip: an Objectron clip folder, a clip id under the public bucket
  layout, or a nerfstudio scene folder (detected by its ``transforms.json``).
- :func:`read_clips` reads the clips listed in an index file.
- :func:`write_objectron_clip` writes an in-memory :class:`Clip` in the Objectron format.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

from .clip import Clip, ClipFormatError, ClipObject, FrameAnnotation
from .nerfstudio import read_nerfstudio
from .objectron import OBJECTRON_CLASSES, read_index, read_objectron, write_objectron_clip

__all__ = [
    "Clip", "ClipObject", "FrameAnnotation", "ClipFormatError", "OBJECTRON_CLASSES",
    "read_clip", "read_clips", "read_nerfstudio", "write_objectron_clip",
]


def read_clip(path, clip_id: str | None = None, video: bool = True, **nerfstudio) -> Clip:
    """Read one clip.

    Args:
        path: an Objectron clip folder (``video.MOV``, ``geometry.pbdata``,
            ``annotation.pbdata``); with ``clip_id``, the root of the public layout
            (``videos/<class>/batch-i/j/`` + ``annotations/<class>/batch-i/j.pbdata``); or a
            nerfstudio scene folder (or its ``transforms.json``), read by :func:`read_nerfstudio`.
        clip_id: e.g. ``"chair/batch-24/33"``, for the public layout.
        video: also open the video (Objectron). ``False`` reads annotation + geometry alone;
            the clip then has no frames. Ignored for nerfstudio scenes (images are read lazily).
        **nerfstudio: options of :func:`read_nerfstudio` (``strict``, ``background``,
            ``new_intrinsics``) for a nerfstudio scene; an error for an Objectron clip.

    Raises:
        ClipFormatError: the clip is missing, malformed or inconsistent (with ``video=True`` a
            missing video is an error).
    """
    p = Path(path)
    if clip_id is None and ((p / "transforms.json").is_file() or
                            (p / "transforms_train.json").is_file() or     # Blender splits
                            (p.is_file() and p.suffix == ".json")):
        return read_nerfstudio(p, **nerfstudio)
    if nerfstudio:
        raise ClipFormatError(f"clip {p.name}: {', '.join(sorted(nerfstudio))} only apply to "
                              f"nerfstudio scenes (transforms.json)")
    if not p.exists():
        raise ClipFormatError(f"clip {p.name}: {p} does not exist")
    if clip_id is None and not p.is_dir():
        raise ClipFormatError(f"clip {p.name}: {p} is not a clip folder")
    return read_objectron(p, clip_id=clip_id, video=video)


def read_clips(root, index_file, video: bool = True, lazy: bool = True
               ) -> Iterator[Clip] | list[Clip]:
    """Read the clips whose ids ``index_file`` lists (one a line, blanks and ``#`` comments
    ignored) under the public-layout ``root``.

    Returns:
        A generator of :class:`Clip` (read one at a time) when ``lazy``, else a list.

    Raises:
        ClipFormatError: an unreadable index file, or a bad clip (when it is reached).
    """
    ids = read_index(index_file)

    def gen() -> Iterator[Clip]:
        for cid in ids:
            yield read_clip(root, clip_id=cid, video=video)

    return gen() if lazy else list(gen())
