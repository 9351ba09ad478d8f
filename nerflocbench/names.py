"""The file names a clip id becomes, checked against the file system before any work.

A clip's id names its outputs: ``shards/<clip_shard_name>`` (written under a temporary name
``<name>.<pid>.<8 hex>.tmp`` first, :func:`nerflocbench.atomic.temporary_path`) and its NeRF's
folder ``fields/<shard stem>/`` (in a bench, or under ``fit --fields-dir``). A file system
caps one name (a path component) at ``NAME_MAX`` bytes, 255 on ext4, XFS, Btrfs and tmpfs:
an id whose names do not fit fails with ``OSError [Errno 36]`` only when the first file is
written, after the NeRF is fitted. :func:`check_clip_names` refuses such ids in one line
before anything starts. Names are never changed here: an ordinary id's shard keeps its name.
"""

from __future__ import annotations

import hashlib
import os
import re
from pathlib import Path
from typing import Iterable

from .atomic import temporary_path
from .errors import NerfLocBenchError

__all__ = ["NAME_MAX_FALLBACK", "PID_DIGITS", "shard_filename", "clip_shard_name", "name_max",
           "longest_temporary_name", "check_clip_names"]

#: Bytes of one name where the file system does not say (POSIX systems' common NAME_MAX).
NAME_MAX_FALLBACK = 255
#: Digits of the largest pid a temporary name can hold: Linux's PID_MAX_LIMIT is 2**22
#: (4194304, 7 digits), the most ``/proc/sys/kernel/pid_max`` may be set to.
PID_DIGITS = 7

_SAFE = re.compile(r"[^A-Za-z0-9._-]+")


def shard_filename(clip_id: str) -> str:
    """File name of a clip's shard: the clip id with path separators as ``__`` (``chair__batch-24__33.h5``)."""
    return _SAFE.sub("_", clip_id.replace("/", "__")) + ".h5"


def clip_shard_name(clip_id: str) -> str:
    """File name of a clip's shard, unique per exact clip id (the one home of the name; the
    clip's NeRF goes to ``fields/<name without .h5>``).

    A readable id (ASCII letters, digits, ``._-``, ``/`` separators, no ``__``) keeps
    :func:`shard_filename`'s name (``chair/batch-24/33`` -> ``chair__batch-24__33.h5``); any
    other id, whose slug loses information (``cam ü 1`` and ``cam é 1`` both slug to
    ``cam_1``), gets the slug plus the first 10 hex digits of the sha256 of its exact UTF-8
    text (``cam_1-<hash>.h5``)."""
    slug = shard_filename(clip_id)
    if "__" not in clip_id and slug == clip_id.replace("/", "__") + ".h5":
        return slug
    digest = hashlib.sha256(clip_id.encode("utf-8", "surrogatepass")).hexdigest()[:10]
    return f"{slug[:-3]}-{digest}.h5"


def name_max(folder: str | os.PathLike) -> int:
    """The longest name, in bytes, the file system of ``folder`` (or of its nearest existing
    ancestor: the folder may not exist yet) allows; :data:`NAME_MAX_FALLBACK` when it does
    not say."""
    p = Path(folder).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    try:
        return int(os.pathconf(p, "PC_NAME_MAX"))
    except (AttributeError, OSError, ValueError):  # no pathconf (Windows), or no answer
        return NAME_MAX_FALLBACK


def longest_temporary_name(name: str) -> int:
    """Bytes of the longest temporary name :func:`~nerflocbench.atomic.temporary_path` gives
    the output ``name``: its own name with this process's pid widened to
    :data:`PID_DIGITS` digits (another process writing it may have a longer pid)."""
    tmp = temporary_path(Path(name)).name
    return len(tmp.encode("utf-8", "surrogatepass")) - len(str(os.getpid())) + PID_DIGITS


def _short(clip_id: str, keep: int = 48) -> str:
    return repr(clip_id if len(clip_id) <= keep else clip_id[:keep] + "...")


def check_clip_names(clips: Iterable[tuple[str, str]], out_dir: str | os.PathLike,
                     shards: bool = True) -> None:
    """Refuse, in one line naming the input, a clip whose output names do not fit the file
    system of ``out_dir``.

    Args:
        clips: ``(source, clip_id)`` pairs; ``source`` (the clip's folder, or the index or
            root it is listed in) is what the message names.
        out_dir: the folder written into (a bench, or ``fit --fields-dir``'s folder).
        shards: the outputs include the clip's shard (``build``): its name and its
            temporary's are checked with its fields folder; False: the fields folder alone
            (``fit --fields-dir``).

    Raises:
        NerfLocBenchError: ``<source>: clip id '...' (N characters) is too long for a file
        name: ...``.
    """
    limit = name_max(out_dir)
    for source, clip_id in clips:
        shard = clip_shard_name(clip_id)
        stem = shard[:-len(".h5")] if shard.endswith(".h5") else shard
        names = []  # (what, its longest bytes, bytes of the clip-derived part)
        if shards:
            names.append(("its shard's temporary name (shards/<name>.h5.<pid>.<hex>.tmp)",
                          longest_temporary_name(shard), _bytes(shard[:-len(".h5")])))
        names.append(("its NeRF's folder name (fields/<name>/)", _bytes(stem), _bytes(stem)))
        for what, size, base in names:
            if size > limit:
                raise NerfLocBenchError(
                    f"{source}: clip id {_short(clip_id)} ({len(clip_id)} characters) is too "
                    f"long for a file name: {what} would be {size} bytes, over the {limit} "
                    f"bytes a name may have on the file system of {out_dir}; rename the clip "
                    f"so that <name> ({base} bytes now) has at most {base - (size - limit)}")


def _bytes(name: str) -> int:
    return len(name.encode("utf-8", "surrogatepass"))
