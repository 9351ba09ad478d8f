"""Layers point one way: :mod:`nerflocbench.training` never imports :mod:`nerflocbench.evaluation`
(the trainer validates through a ``score_val`` hook the caller passes)."""

import ast
import os
import subprocess
import sys
from pathlib import Path

import nerflocbench

TRAINING = Path(nerflocbench.__file__).parent / "training"
FORBIDDEN = "nerflocbench.evaluation"


def _imports(path: Path, package: str) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in a module of ``package``, also those
    inside functions, and of ``import_module`` / ``__import__`` calls with a literal name."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[:len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.append((node.lineno, mod))
            out += [(node.lineno, f"{mod}.{a.name}") for a in node.names]
        elif isinstance(node, ast.Call) and node.args and \
                isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str):
            fn = node.func
            name = fn.attr if isinstance(fn, ast.Attribute) else getattr(fn, "id", "")
            if name in ("import_module", "__import__"):
                out.append((node.lineno, node.args[0].value))
    return out


def test_the_import_check_sees_relative_and_lazy_imports(tmp_path):
    src = tmp_path / "mod.py"
    src.write_text("import os\n"
                   "def f():\n"
                   "    from ..evaluation import evaluate\n"
                   "    from . import trainer\n"
                   "    importlib.import_module('nerflocbench.evaluation.scoring')\n")
    names = [n for _, n in _imports(src, "nerflocbench.training")]
    assert "nerflocbench.evaluation" in names and "nerflocbench.training.trainer" in names
    assert "nerflocbench.evaluation.scoring" in names and "os" in names


def test_no_training_module_imports_evaluation():
    files = sorted(TRAINING.glob("*.py"))
    assert {"trainer.py", "detections.py", "losses.py"} <= {f.name for f in files}
    bad = [f"{f.name}:{line} {name}" for f in files
           for line, name in _imports(f, "nerflocbench.training")
           if name == FORBIDDEN or name.startswith(FORBIDDEN + ".")]
    assert not bad, bad


def test_importing_every_training_module_loads_no_evaluation():
    code = ("import importlib, pkgutil, sys\n"
            "import nerflocbench.training as t\n"
            "names = [m.name for m in pkgutil.walk_packages(t.__path__, t.__name__ + '.')]\n"
            "for n in names:\n"
            "    importlib.import_module(n)\n"
            f"bad = sorted(m for m in sys.modules if m == {FORBIDDEN!r} "
            f"or m.startswith({FORBIDDEN + '.'!r}))\n"
            "print(len(names), bad)\n"
            "sys.exit(1 if bad else 0)\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert res.returncode == 0, res.stdout + res.stderr
    count = int(res.stdout.split()[0])
    assert count >= 5, res.stdout          # detections, losses, matcher, symmetry, trainer
