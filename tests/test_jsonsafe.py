"""nerflocbench.jsonsafe: the one JSON-safe conversion (numpy values, paths, containers)."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nerflocbench.jsonsafe import json_value, to_jsonable


def test_numpy_values_paths_and_containers_become_plain_json():
    doc = {"psnr": np.float32(21.5), "iters": np.int64(200), "ok": np.bool_(True),
           "per_frame": np.array([1.0, 2.5]), "grid": np.arange(4).reshape(2, 2),
           "where": Path("a/b.json"), "pair": (1, np.float64(0.25)), 3: None, "s": "x"}
    out = to_jsonable(doc)
    assert out == {"psnr": 21.5, "iters": 200, "ok": True, "per_frame": [1.0, 2.5],
                   "grid": [[0, 1], [2, 3]], "where": "a/b.json", "pair": [1, 0.25], "3": None,
                   "s": "x"}
    assert type(out["psnr"]) is float and type(out["iters"]) is int and type(out["ok"]) is bool
    assert type(out["pair"][1]) is float
    # the walked value and the default hook write the same text
    assert json.dumps(out) == json.dumps(doc, default=json_value)


def test_unknown_leaves_raise_or_go_through_the_fallback():
    class Odd:
        def __str__(self):
            return "odd"

    with pytest.raises(TypeError, match="Odd"):
        to_jsonable({"a": [Odd()]})
    with pytest.raises(TypeError, match="Odd"):
        json_value(Odd())
    with pytest.raises(TypeError):
        json.dumps({"a": Odd()}, default=json_value)
    assert to_jsonable({"a": [Odd(), Path("p")]}, fallback=str) == {"a": ["odd", "p"]}


def test_non_finite_floats_are_kept_for_the_writer_to_judge():
    out = to_jsonable({"a": np.float64("nan"), "b": float("inf")})
    assert math.isnan(out["a"]) and out["b"] == math.inf
    with pytest.raises(ValueError):
        json.dumps(out, allow_nan=False)


def test_importing_it_loads_no_numpy():
    code = "import sys, nerflocbench.jsonsafe; print('numpy' in sys.modules)"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "False"
