"""Reading a synthetic clip's ``synth_info.json`` the same way for both suites.

The easy suite's file is frozen (its bytes never change, so the demo's clips stay the same),
and it predates the hard suite: it has no ``suite`` key and no per-object record. Every easy
object stands upright on the floor under the one fixed light, so :func:`read_synth_info`
fills those in, and a report can group the clips of both suites by scene kind (lying objects,
objects on a support, distractor classes) from one shape of record.
"""

from __future__ import annotations

import json
from pathlib import Path

from ...errors import NerfLocBenchError


def read_synth_info(folder) -> dict:
    """The clip folder's ``synth_info.json`` with the hard suite's keys present for either suite.

    Returns the file's dict plus, for an easy clip: ``suite`` ``"easy"``; ``objects`` (per
    object ``object_id``, ``category``, ``pose`` ``"upright"``, ``support`` ``"floor"``,
    ``support_height`` 0.0 and the other placement keys ``None``); ``furniture`` ``[]``;
    ``lights`` ``None`` and ``orbit`` ``None`` (the fixed light and the orbit's arc are not
    recorded in easy clips). For either suite, ``targets`` (``None`` when the clip was made
    without: every object annotated), ``min_targets`` (``None`` likewise) and per object
    ``distractor`` (``True``: rendered, never annotated; ``False`` where the file has no such
    key, as in clips made without ``targets``) are always there.

    Raises:
        NerfLocBenchError: no ``synth_info.json`` in ``folder``, or not a JSON object.
    """
    path = Path(folder) / "synth_info.json"
    try:
        info = json.loads(path.read_text())
    except FileNotFoundError:
        raise NerfLocBenchError(f"{path} not found: not a synthetic clip folder") from None
    except json.JSONDecodeError as exc:
        raise NerfLocBenchError(f"{path} is not valid JSON: {exc.msg} (line {exc.lineno})"
                                ) from None
    if not isinstance(info, dict):
        raise NerfLocBenchError(f"{path} does not hold a JSON object")
    if info.get("suite", "easy") == "easy":
        objects = [{"object_id": i + 1, "category": c, "pose": "upright", "lying_axis": None,
                    "support": "floor", "support_index": None, "support_height": 0.0,
                    "support_base": None} for i, c in enumerate(info.get("categories", []))]
        info = {**info, "suite": "easy", "objects": objects, "furniture": [], "lights": None,
                "orbit": None}
    objects = [{**o, "distractor": bool(o.get("distractor", False))}
               for o in info.get("objects", [])]
    return {**info, "objects": objects, "targets": info.get("targets"),
            "min_targets": info.get("min_targets")}
