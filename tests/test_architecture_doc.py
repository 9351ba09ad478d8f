"""``docs/ARCHITECTURE.md`` stays true to the file tree.

- every module under ``nerflocbench/``, ``model/``, ``baselines/`` and ``benchmarks/`` (except
  ``__init__.py`` files and the protoc-generated ``*_pb2`` modules) is named by its path, and
  every file under ``data_specs/`` too;
- every repository path, and every dotted ``nerflocbench.*`` module name, that the page names
  exists.

Nothing of the toolkit is imported: the tests walk the tree and read the page.

Run as a script (``python tests/test_architecture_doc.py``) it prints the imports that point up
the layers of the page's section 1, and the import cycles, read from the AST of every module:
what the page's "known exceptions" list should hold.
"""

from __future__ import annotations

import ast
import collections
import fnmatch
import math
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "ARCHITECTURE.md"

#: folders whose Python modules the page must name
MODULE_ROOTS = ("nerflocbench", "model", "baselines", "benchmarks")
#: folders (and files) a path named on the page may start with
REPO_ROOTS = MODULE_ROOTS + ("data_specs", "docs", "tests", "pyproject.toml", "README.md")
#: installed name of each top-level folder of the package (``package-dir`` in pyproject.toml)
PACKAGE_DIRS = {"nerflocbench": "nerflocbench", "model": "nerflocbench.model",
                "baselines": "nerflocbench.baselines", "data_specs": "nerflocbench.data_specs"}

_CODE = re.compile(r"`([^`\n]+)`")
_LINE = re.compile(r":\d+$")


def _is_generated(path: Path) -> bool:
    return path.name.endswith("_pb2.py")


def _skip(path: Path) -> bool:
    return "__pycache__" in path.parts or any(p.startswith(".") for p in path.parts)


def required_modules() -> list[str]:
    """Repository-relative paths of the modules the page must name."""
    out = []
    for top in MODULE_ROOTS:
        for path in sorted((ROOT / top).rglob("*.py")):
            rel = path.relative_to(ROOT)
            if _skip(rel) or path.name == "__init__.py" or _is_generated(path):
                continue
            out.append(rel.as_posix())
    return out


def required_specs() -> list[str]:
    """Repository-relative paths of the files under ``data_specs/``."""
    return [p.relative_to(ROOT).as_posix() for p in sorted((ROOT / "data_specs").rglob("*"))
            if p.is_file() and not _skip(p.relative_to(ROOT))]


def doc_code_spans(text: str | None = None) -> list[str]:
    """Every inline code span of the page, ``:line`` suffixes removed."""
    text = DOC.read_text(encoding="utf-8") if text is None else text
    return [_LINE.sub("", span.strip()) for span in _CODE.findall(text)]


def doc_paths(text: str | None = None) -> set[str]:
    """The repository paths the page names (code spans starting with a repository folder)."""
    out = set()
    for span in doc_code_spans(text):
        head = span.split("/", 1)[0]
        if head in REPO_ROOTS and (span == head or "/" in span or "." in head):
            out.add(span)
    return out


def doc_dotted_modules(text: str | None = None) -> set[str]:
    """The dotted ``nerflocbench.*`` names the page names."""
    return {s for s in doc_code_spans(text)
            if re.fullmatch(r"nerflocbench(\.[A-Za-z_][A-Za-z0-9_]*)+", s)}


def module_paths() -> dict[str, Path]:
    """Installed dotted name -> file, for every module of the package (packages by their
    ``__init__.py``)."""
    out = {}
    for top, dotted in PACKAGE_DIRS.items():
        for path in sorted((ROOT / top).rglob("*.py")):
            rel = path.relative_to(ROOT / top)
            if _skip(rel):
                continue
            parts = list(rel.with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join([dotted] + parts)] = path
    return out


# ---------------------------------------------------------------------------------- tests


def test_doc_exists_and_names_paths():
    assert DOC.is_file(), "docs/ARCHITECTURE.md is missing"
    assert len(doc_paths()) > 50


def test_path_extraction():
    text = ("a `nerflocbench/cli.py:12` b `model/` c `manifest.json` d `fields/<stem>/field.pt` "
            "e `benchmarks/*.py` f `nerflocbench.io.clip` g `x/y.py`")
    assert doc_paths(text) == {"nerflocbench/cli.py", "model/", "benchmarks/*.py"}
    assert doc_dotted_modules(text) == {"nerflocbench.io.clip"}


def test_every_module_is_named_by_its_path():
    named = doc_paths()
    missing = [m for m in required_modules() if m not in named]
    assert not missing, ("modules not named in docs/ARCHITECTURE.md (add one line each to "
                         "section 3): " + ", ".join(missing))


def test_every_data_spec_is_named_by_its_path():
    named = doc_paths()
    missing = [m for m in required_specs() if m not in named]
    assert not missing, "data_specs files not named in docs/ARCHITECTURE.md: " + ", ".join(missing)


def test_every_named_path_exists():
    gone = []
    for span in sorted(doc_paths()):
        if any(c in span for c in "*?["):
            if not list(ROOT.glob(span)):
                gone.append(span)
        elif not (ROOT / span).exists():
            gone.append(span)
    assert not gone, "docs/ARCHITECTURE.md names paths that do not exist: " + ", ".join(gone)


def test_every_named_dotted_module_exists():
    known = module_paths()
    gone = sorted(name for name in doc_dotted_modules() if name not in known)
    assert not gone, ("docs/ARCHITECTURE.md names modules that do not exist: "
                      + ", ".join(gone))


# ------------------------------------------------------------------- the import report

def doc_layers(text: str | None = None) -> list[tuple[str, float]]:
    """(path, layer) for every repository path the table of the page's section 1 names in its
    "Where" column: a file, a folder (ending in ``/``) or a glob; the row ``-`` (scripts) is
    ``math.inf``, above every layer. The table is the one statement of the layers: this
    report and ``tests/test_layers.py`` read it from here."""
    text = DOC.read_text(encoding="utf-8") if text is None else text
    section = text.split("\n## 1. Layers", 1)[1].split("\n## ", 1)[0]
    out = []
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 3 or not (cells[0].isdigit() or cells[0] == "-"):
            continue
        layer = int(cells[0]) if cells[0].isdigit() else math.inf
        for span in _CODE.findall(cells[2]):
            if span.split("/", 1)[0] in REPO_ROOTS:
                out.append((span, layer))
    return out


def _glob_match(rel: str, pattern: str) -> bool:
    """``rel`` matches the glob ``pattern`` segment by segment (``*`` never crosses a ``/``)."""
    parts, pats = rel.split("/"), pattern.split("/")
    return len(parts) == len(pats) and all(map(fnmatch.fnmatchcase, parts, pats))


def layer_of_path(rel: str, layers: list[tuple[str, float]] | None = None) -> float | None:
    """Layer of the repository-relative file ``rel``: the row naming that very file, else the
    longest folder or glob of the table that holds it; None when no row does."""
    layers = doc_layers() if layers is None else layers
    exact = [layer for pattern, layer in layers if pattern == rel]
    if exact:
        return exact[0]
    held = [(len(pattern), layer) for pattern, layer in layers
            if (pattern.endswith("/") and rel.startswith(pattern))
            or (any(c in pattern for c in "*?[") and _glob_match(rel, pattern))]
    return max(held)[1] if held else None


def module_layers() -> dict[str, float | None]:
    """Installed dotted name -> layer (see :func:`layer_of_path`), for every module."""
    layers = doc_layers()
    return {name: layer_of_path(path.relative_to(ROOT).as_posix(), layers)
            for name, path in module_paths().items()}


def file_imports(name: str, path: Path, mods) -> list[tuple[str, int, bool]]:
    """(imported module, line, at module level?) of every import statement of the module
    ``name`` read from ``path``, resolved to the modules of ``mods`` (dotted names): relative
    or absolute, at module level or inside a function (lazy), ``from pkg import sub`` as an
    import of ``pkg.sub`` when ``sub`` is a module, and ``importlib.import_module`` /
    ``__import__`` calls with a literal name. Names outside ``mods`` (the standard library,
    torch) and imports of ``name`` itself are left out."""
    is_pkg = path.name == "__init__.py"
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    lazy = {id(n) for f in ast.walk(tree)
            if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            for n in ast.walk(f) if n is not f}
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".")
                base = base if is_pkg else base[:-1]
                base = base[:len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            subs = [f"{mod}.{a.name}" for a in node.names if f"{mod}.{a.name}" in mods]
            targets = subs + ([mod] if len(subs) < len(node.names) else [])
        elif isinstance(node, ast.Call) and node.args and \
                isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str):
            fn = node.func
            called = fn.attr if isinstance(fn, ast.Attribute) else getattr(fn, "id", "")
            if called not in ("import_module", "__import__"):
                continue
            targets = [node.args[0].value]
        else:
            continue
        for target in targets:
            parts = target.split(".")
            while parts and ".".join(parts) not in mods:
                parts.pop()
            dst = ".".join(parts)
            if dst and dst != name:
                out.append((dst, node.lineno, id(node) not in lazy))
    return out


def import_edges() -> dict[str, dict[str, tuple[int, bool]]]:
    """module -> imported module -> (first line, at module level?), inside the package
    (:func:`file_imports`; a module-level import of a pair wins over a lazy one)."""
    mods = module_paths()
    edges: dict[str, dict[str, tuple[int, bool]]] = collections.defaultdict(dict)
    for name, path in mods.items():
        if _is_generated(path):
            continue
        for dst, line, top in file_imports(name, path, mods):
            old = edges[name].get(dst)
            if old is None or (top and not old[1]) or (top == old[1] and line < old[0]):
                edges[name][dst] = (line, top)
    return edges


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    sys.setrecursionlimit(max(10000, sys.getrecursionlimit()))

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def import_graph(edges, mods, skip=(), module_level_only: bool = False) -> dict[str, set[str]]:
    """module -> the modules importing it runs: each imported module of ``edges``
    (:func:`import_edges`) and the package ``__init__`` files above it, which Python runs
    first (importing ``a.b.c`` runs ``a/b/__init__.py``; the packages the importer itself
    sits in are already running and left out). ``skip``: (importer, imported) pairs of
    ``edges`` left out with the package edges that only they bring; ``module_level_only``:
    lazy imports left out (what runs when the module itself is imported)."""
    skip = set(skip)
    graph: dict[str, set[str]] = collections.defaultdict(set)
    for src, e in edges.items():
        for dst, (_, top) in e.items():
            if (src, dst) in skip or (module_level_only and not top):
                continue
            parts = dst.split(".")
            for k in range(2, len(parts) + 1):
                pkg = ".".join(parts[:k])
                if pkg in mods and pkg != src and not src.startswith(pkg + "."):
                    graph[src].add(pkg)
    return graph


def report() -> str:
    mods = module_paths()
    edges = import_edges()
    layer = module_layers()

    def where(name: str, line: int) -> str:
        return f"{mods[name].relative_to(ROOT).as_posix()}:{line}"

    lines = ["Imports that point up the layers:"]
    for src in sorted(edges):
        for dst, (line, top) in sorted(edges[src].items()):
            if (layer[dst] or 0) > (layer[src] or 0):
                lines.append(f"  {where(src, line)} -> {dst} "
                             f"[{layer[src]} -> {layer[dst]}, "
                             f"{'module level' if top else 'lazy'}]")
    lines.append("Import cycles (every import):")
    for comp in cycles({s: set(e) for s, e in edges.items()}):
        lines.append("  " + ", ".join(comp))
        for src in comp:
            for dst, (line, top) in sorted(edges[src].items()):
                if dst in comp:
                    lines.append(f"    {where(src, line)} -> {dst} "
                                 f"({'module level' if top else 'lazy'})")
    lines.append("Import-time cycles (module-level imports, package __init__ files included):")
    for comp in cycles(import_graph(edges, mods, module_level_only=True)):
        lines.append("  " + ", ".join(comp))
    return "\n".join(lines)


def test_import_report_runs():
    text = report()
    assert "point up" in text and "cycles" in text


if __name__ == "__main__":
    print(report())
