"""The layering check (issue 27): imports point down the layers and never run in a circle.

- The layers are the table of ``docs/ARCHITECTURE.md``, section 1, read by
  ``test_architecture_doc.doc_layers`` (the one statement of them): a module may import from
  its own layer and the layers below it, never from one above. Every module sits in a row.
- Every import counts (``test_architecture_doc.file_imports``): at module level or inside a
  function, relative or absolute, ``import_module`` with a literal name, the imports of package
  ``__init__`` files, and the ``__init__`` files that importing a submodule runs first.
- No cycle among modules, whatever their layers.
- :data:`KNOWN` holds the exceptions still tolerated while their fixes land, as exact
  (importer, imported) edges. The list only shrinks: a listed edge that is gone, or that is no
  longer an exception (neither upward nor inside a cycle), fails the test until its line is
  deleted.
- Module-level imports come before the first function or class of a module: an import placed
  after one (``# noqa: E402``) is how a circle is dodged at import time.
- Run time agrees for the rule the trainer relies on: importing every training module loads
  no evaluation module.

Nothing of the toolkit is imported but by the subprocess of the last test.
"""

import ast
import os
import subprocess
import sys

from test_architecture_doc import (ROOT, cycles, file_imports, import_edges, import_graph,
                                   module_layers, module_paths)

#: (importer, imported) edges tolerated while their fix lands (none today), each with a
#: comment naming who removes it; a listed edge must still be an exception (upward, or inside a
#: cycle), so the list only shrinks: delete a line when its edge is gone.
KNOWN: set[tuple[str, str]] = set()

#: modules tolerated for now with module-level imports after a function or class; delete a
#: line when its module has none
KNOWN_LATE: set[str] = set()

#: folders whose modules may not import late (the package; scripts and tests may)
PACKAGE_ROOTS = ("nerflocbench", "model", "baselines", "data_specs")


def _upward(edges, layer):
    """(importer, imported, line) of the imports that point up the layers."""
    return [(src, dst, line) for src, e in edges.items() for dst, (line, _) in e.items()
            if layer.get(src) is not None and layer.get(dst) is not None
            and layer[dst] > layer[src]]


def _stale(known, edges, mods, layer) -> list[str]:
    """The edges of ``known`` that are no exception any more: gone from ``edges``
    (:func:`import_edges`), or neither upward nor inside a cycle of the import graph (the
    package ``__init__`` files an edge runs count as its own)."""
    up = {(src, dst) for src, dst, _ in _upward(edges, layer)}
    in_loop = {m: set(c) for c in cycles(import_graph(edges, mods)) for m in c}
    stale = []
    for src, dst in sorted(known):
        if dst not in edges.get(src, {}):
            stale.append(f"{src} -> {dst} (gone)")
        elif (src, dst) not in up and not in_loop.get(src, set()) & \
                import_graph({src: {dst: edges[src][dst]}}, mods)[src]:
            stale.append(f"{src} -> {dst} (no longer upward nor in a cycle)")
    return stale


def _where(src: str, line: int) -> str:
    return f"{module_paths()[src].relative_to(ROOT).as_posix()}:{line}"


# ---------------------------------------------------------------------- the check itself


def test_the_import_reader_sees_every_kind_of_import(tmp_path):
    src = tmp_path / "mod.py"
    src.write_text("import os\n"
                   "import pkg.a.deep\n"
                   "from . import b\n"
                   "def f():\n"
                   "    from ..other import thing\n"
                   "    importlib.import_module('pkg.c')\n"
                   "class K:\n"
                   "    from .b import name\n")
    mods = {"pkg", "pkg.a", "pkg.a.deep", "pkg.b", "pkg.c", "pkg.other", "pkg.a.mod"}
    found = file_imports("pkg.a.mod", src, mods)
    assert ("pkg.a.deep", 2, True) in found
    assert ("pkg.other", 5, False) in found and ("pkg.c", 6, False) in found
    assert ("pkg.a", 3, True) in found                   # `from . import b`: b is not pkg.a.b
    assert ("pkg.a", 8, True) in found                   # a class body runs at import
    assert not any(dst == "os" for dst, *_ in found)


def test_the_graph_runs_package_init_files_and_finds_loops():
    mods = {"p", "p.q", "p.q.r", "p.s", "t", "t.u"}
    edges = {"t.u": {"p.q.r": (1, False)}, "p.q": {"t.u": (2, True)}}
    graph = import_graph(edges, mods)
    assert graph["t.u"] == {"p.q", "p.q.r"}              # importing p.q.r runs p/q/__init__
    assert cycles(graph) == [["p.q", "t.u"]]
    assert cycles(import_graph(edges, mods, skip={("t.u", "p.q.r")})) == []
    assert cycles(import_graph(edges, mods, module_level_only=True)) == []


def test_every_module_sits_in_a_layer():
    layer = module_layers()
    assert len(layer) > 50 and len(set(layer.values()) - {None}) >= 8
    loose = sorted(module_paths()[m].relative_to(ROOT).as_posix()
                   for m, n in layer.items() if n is None)
    assert not loose, ("modules in no row of the layer table of docs/ARCHITECTURE.md, "
                       "section 1 (add them to their layer's row): " + ", ".join(loose))


def test_no_import_points_up():
    bad = [f"{_where(src, line)} imports {dst}"
           for src, dst, line in _upward(import_edges(), module_layers())
           if (src, dst) not in KNOWN]
    assert not bad, ("imports that point up the layers of docs/ARCHITECTURE.md: "
                     + "; ".join(sorted(bad)))


def test_no_import_cycle():
    loops = cycles(import_graph(import_edges(), module_paths(), skip=KNOWN))
    assert not loops, "import cycles: " + "; ".join(", ".join(c) for c in loops)


def test_a_known_edge_must_still_be_an_exception():
    mods = {"p", "p.low", "p.high", "p.other", "q", "q.x"}
    layer = {"p": 0, "p.low": 0, "p.high": 1, "p.other": 0, "q": 0, "q.x": 0}
    edges = {"p.low": {"p.high": (3, True), "p.other": (4, True), "q.x": (5, False)},
             "q.x": {"p.low": (1, True)}}
    assert _stale({("p.low", "p.high")}, edges, mods, layer) == []        # upward
    assert _stale({("p.low", "q.x")}, edges, mods, layer) == []           # closes a cycle
    assert _stale({("q.x", "p.low")}, edges, mods, layer) == []           # in the same cycle
    assert _stale({("p.low", "p.other")}, edges, mods, layer) == [
        "p.low -> p.other (no longer upward nor in a cycle)"]
    assert _stale({("p.other", "p.low")}, edges, mods, layer) == ["p.other -> p.low (gone)"]


def test_known_exceptions_are_still_exceptions():
    stale = _stale(KNOWN, import_edges(), module_paths(), module_layers())
    assert not stale, ("fixed, so delete their lines from KNOWN in tests/test_layers.py: "
                       + "; ".join(stale))


def test_no_module_level_import_after_a_function_or_class():
    late = []
    for top in PACKAGE_ROOTS:
        for path in sorted((ROOT / top).rglob("*.py")):
            if "__pycache__" in path.parts or path.name.endswith("_pb2.py"):
                continue
            seen_def = False
            for node in ast.parse(path.read_text(encoding="utf-8")).body:
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                    seen_def = True
                elif seen_def and isinstance(node, (ast.Import, ast.ImportFrom)):
                    late.append(f"{path.relative_to(ROOT).as_posix()}:{node.lineno}")
    bad = [where for where in late if where.split(":")[0] not in KNOWN_LATE]
    assert not bad, ("module-level imports after a function or class (a circle dodged at "
                     "import time? break the circle instead): " + ", ".join(bad))
    fixed = KNOWN_LATE - {where.split(":")[0] for where in late}
    assert not fixed, ("no late imports left, so delete their lines from KNOWN_LATE in "
                       "tests/test_layers.py: " + ", ".join(sorted(fixed)))


# ------------------------------------------------------------------------------ run time

FORBIDDEN = "nerflocbench.evaluation"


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
    assert count >= 2, res.stdout          # detections, trainer
