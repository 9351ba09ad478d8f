"""The leaderboard: one row per scored run found under a folder (``nerflocbench leaderboard``).

Every ``metrics.json`` under the folder (recursively) that carries ``"format":
"nerflocbench-metrics"`` is a scored run; other files called ``metrics.json`` (NeRF fits, for
instance) are listed in ``skipped`` and left out. A file that is not readable JSON, or a scored
run that does not follow ``data_specs/metrics.schema.json`` (an AP, recall or Average that is
not a fraction in [0, 1] or null - ``5.0``, ``"91%"`` -, a missing block, a count that is no
integer, ...), is also left out, listed in ``skipped`` as ``"PATH (problem)"``: a file handed
over by someone else must not print 500 % into the table, nor stop the others' rows. A run
scored with ``--refine`` adds a second row, ``refined = yes``.

Columns (:data:`COLUMNS`): method, modality, fusion, streams, refined, split, protocol,
dataset_version (the benchmark's shard schema version), manifest_hash, mAP@0.1, mAP@0.5,
mAP@0.9, Average, the 95 % intervals :data:`INTERVAL_COLUMNS` (``mAP@0.1_lo``,
``mAP@0.1_hi``, ``mAP@0.5_lo``, ``mAP@0.5_hi``, ``Average_lo``, ``Average_hi``: a bootstrap
over the split's clips, :mod:`.bootstrap`; empty for a run scored without them), recall@0.5,
views, objects, toolkit_version, git_commit, config_hash, date, run (the run's folder
relative to the searched one). CSV keeps fractions and full hashes;
Markdown prints percentages with two decimals and 12-character hashes. Rows are sorted by
split, protocol, then Average (best first).

Margins over the ``prior`` reference row (:mod:`.reference`): when some run has method
``prior``, the columns :data:`MARGIN_COLUMNS` (``margin_mAP@0.1``, ``margin_mAP@0.5``,
``margin_mAP@0.9``, ``margin_average``) follow ``Average``: for every other row, its value
minus the prior's (``mAP@...`` and ``Average``), from the prior's unrefined row of the same
split, protocol and manifest_hash (the first such run by path); empty for the prior itself and
for rows without such a prior. CSV keeps the differences as fractions, Markdown in
percentage points with a sign. Without a prior run the columns are absent.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from ..atomic import write_text_atomic
from ..errors import NerfLocBenchError
from ..schemas import first_problem
from .scoring import METRICS_FORMAT

__all__ = ["COLUMNS", "PERCENT_COLUMNS", "INTERVAL_COLUMNS", "MARGIN_COLUMNS", "collect_runs", "leaderboard_frame",
           "to_markdown", "export_leaderboard"]

#: The 95 % interval of a headline figure (a bootstrap over test clips, the run's
#: ``metrics["intervals"]``): ``<column>_lo`` and ``<column>_hi`` follow ``Average``; empty for
#: runs scored without intervals.
INTERVAL_COLUMNS = ("mAP@0.1_lo", "mAP@0.1_hi", "mAP@0.5_lo", "mAP@0.5_hi", "Average_lo",
                    "Average_hi")
COLUMNS = ("method", "modality", "fusion", "streams", "refined", "split", "protocol",
           "dataset_version", "manifest_hash", "mAP@0.1", "mAP@0.5", "mAP@0.9", "Average",
           *INTERVAL_COLUMNS, "recall@0.5", "views", "objects", "toolkit_version",
           "git_commit", "config_hash", "date", "run")
PERCENT_COLUMNS = ("mAP@0.1", "mAP@0.5", "mAP@0.9", "Average", "recall@0.5") + INTERVAL_COLUMNS
_HASH_COLUMNS = ("manifest_hash", "git_commit", "config_hash")
#: margin column -> the column it is the difference of (row minus the prior's row).
MARGIN_COLUMNS = {"margin_mAP@0.1": "mAP@0.1", "margin_mAP@0.5": "mAP@0.5",
                  "margin_mAP@0.9": "mAP@0.9", "margin_average": "Average"}


def _problem(path: Path) -> tuple[dict | None, str | None]:
    """``(doc, problem)`` of one ``metrics.json``: the parsed document, and None or the one
    line that makes it unusable (not readable JSON; for a scored run, its first deviation from
    ``metrics.schema.json``, ``"average: 5.0 is above the maximum 1"``)."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        return None, " ".join(f"not readable JSON ({exc})".split())
    if isinstance(doc, dict) and doc.get("format") == METRICS_FORMAT:
        return doc, first_problem(doc, "metrics.schema.json")
    return doc, None


def collect_runs(runs_dir: str | os.PathLike) -> tuple[list[dict], list[str]]:
    """``(runs, skipped)``: the parsed scored ``metrics.json`` files under ``runs_dir``
    (sorted by path; each with ``"_path"`` added, relative to ``runs_dir``) and the others,
    sorted by path: the path of each file that is not a scored run, ``"PATH (problem)"`` (one
    line) for each that cannot be read or breaks the schema (module docstring)."""
    root = Path(runs_dir)
    if not root.is_dir():
        raise NerfLocBenchError(f"{root}: no such folder")
    runs, skipped = [], []
    for path in sorted(root.rglob("metrics.json")):
        rel = str(path.relative_to(root))
        doc, problem = _problem(path)
        if problem is not None:
            skipped.append(f"{rel} ({problem})")
        elif not isinstance(doc, dict) or doc.get("format") != METRICS_FORMAT:
            skipped.append(rel)
        else:
            doc["_path"] = rel
            runs.append(doc)
    return runs, skipped


def _refined_label(block: dict) -> str:
    """``yes`` (refined against the bench's fields) or ``yes (fields: NAME)`` (against the
    fields of folder NAME, ``score --refine-fields``: a row not comparable to the others)."""
    fields = block.get("fields")
    return "yes" if not fields else f"yes (fields: {os.path.basename(os.path.normpath(fields))})"


def _interval_cells(intervals: dict | None) -> dict:
    """:data:`INTERVAL_COLUMNS` of a block's ``intervals`` (None where absent)."""
    iv = intervals or {}
    pairs = {"mAP@0.1": (iv.get("mAP") or {}).get("0.1"),
             "mAP@0.5": (iv.get("mAP") or {}).get("0.5"), "Average": iv.get("average")}
    out = {}
    for col, pair in pairs.items():
        lo, hi = pair if isinstance(pair, (list, tuple)) and len(pair) == 2 else (None, None)
        out[f"{col}_lo"], out[f"{col}_hi"] = lo, hi
    return out


def _row(m: dict, block: dict, refined: bool) -> dict:
    run = os.path.dirname(m["_path"]) or "."
    return {
        "method": m.get("method"), "modality": m.get("modality"), "fusion": m.get("fusion"),
        "streams": m.get("streams"), "refined": _refined_label(block) if refined else "no",
        "split": m.get("split"), "protocol": m.get("protocol"),
        "dataset_version": m.get("dataset_schema_version"),
        "manifest_hash": m.get("manifest_hash"),
        "mAP@0.1": block["mAP"].get("0.1"), "mAP@0.5": block["mAP"].get("0.5"),
        "mAP@0.9": block["mAP"].get("0.9"), "Average": block.get("average"),
        **_interval_cells(block.get("intervals")),
        "recall@0.5": (block.get("recall") or {}).get("0.5"),
        "views": block.get("num_views"), "objects": block.get("num_gt"),
        "toolkit_version": m.get("toolkit_version"), "git_commit": m.get("git_commit"),
        "config_hash": m.get("config_hash"), "date": m.get("date"), "run": run,
    }


def _add_margins(rows: list[dict]) -> bool:
    """Fill :data:`MARGIN_COLUMNS` of ``rows`` in place (see the module docstring); False,
    and nothing added, when no row is a ``prior`` run."""
    priors: dict[tuple, dict] = {}
    for r in rows:
        if r["method"] == "prior" and r["refined"] == "no":
            priors.setdefault((r["split"], r["protocol"], r["manifest_hash"]), r)
    if not any(r["method"] == "prior" for r in rows):
        return False
    for r in rows:
        p = priors.get((r["split"], r["protocol"], r["manifest_hash"]))
        for col, base in MARGIN_COLUMNS.items():
            ok = (p is not None and r["method"] != "prior" and r[base] is not None
                  and p[base] is not None)
            r[col] = float(r[base]) - float(p[base]) if ok else None
    return True


def leaderboard_frame(runs: list[dict]):
    """pandas DataFrame with :data:`COLUMNS` (plus :data:`MARGIN_COLUMNS` after ``Average``
    when a ``prior`` run is among ``runs``), one row per run (two with ``refined``)."""
    import pandas as pd

    rows = []
    for m in runs:
        rows.append(_row(m, m, False))
        if m.get("refined"):
            rows.append(_row(m, m["refined"], True))
    cols = list(COLUMNS)
    if _add_margins(rows):
        at = cols.index("Average") + 1
        cols[at:at] = list(MARGIN_COLUMNS)
    df = pd.DataFrame(rows, columns=cols)
    if len(df):
        df["_avg"] = df["Average"].astype(float).fillna(-1.0)
        df = df.sort_values(["split", "protocol", "_avg", "run"],
                            ascending=[True, True, False, True], kind="stable")
        df = df.drop(columns="_avg").reset_index(drop=True)
    return df


def _cell(col: str, v) -> str:
    if v is None or (isinstance(v, float) and v != v):
        return "-"
    if col in MARGIN_COLUMNS:
        return f"{100.0 * float(v):+.2f}"
    if col in PERCENT_COLUMNS:
        return f"{100.0 * float(v):.2f}"
    if col in _HASH_COLUMNS:
        return str(v)[:12]
    return str(v).replace("|", "\\|")


def to_markdown(df) -> str:
    """A pipe table of :func:`leaderboard_frame`: AP and recall in percent, two decimals."""
    cols = list(df.columns)
    head = [c + (" (%)" if c in PERCENT_COLUMNS else " (pp)" if c in MARGIN_COLUMNS else "")
            for c in cols]
    align = ["---:" if c in PERCENT_COLUMNS or c in MARGIN_COLUMNS or c in ("views", "objects")
             else "---" for c in cols]
    lines = ["| " + " | ".join(head) + " |", "| " + " | ".join(align) + " |"]
    for rec in df.to_dict("records"):
        lines.append("| " + " | ".join(_cell(c, rec[c]) for c in cols) + " |")
    return "\n".join(lines) + "\n"


def export_leaderboard(runs_dir: str | os.PathLike, fmt: str = "md",
                       out: str | os.PathLike | None = None) -> tuple[str, list[str]]:
    """The leaderboard of ``runs_dir`` as CSV (``fmt="csv"``, fractions) or Markdown
    (``"md"``); written to ``out`` when given. Returns ``(text, skipped files)``
    (:func:`collect_runs`: the files that are not scored runs, and the invalid ones with
    their problem, each left out while the others make the table)."""
    if fmt not in ("csv", "md"):
        raise NerfLocBenchError(f"unknown format {fmt!r}; choose csv or md")
    runs, skipped = collect_runs(runs_dir)
    if not runs:
        bad = [s for s in skipped if not s.endswith("metrics.json")]  # "PATH (problem)"
        raise NerfLocBenchError(f"{runs_dir}: no scored run (metrics.json written by "
                                f"`nerflocbench score`) found"
                                + (f"; skipped {len(bad)} invalid, e.g. {bad[0]}" if bad else ""))
    df = leaderboard_frame(runs)
    text = df.to_csv(index=False) if fmt == "csv" else to_markdown(df)
    if out is not None:
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        write_text_atomic(out, text)
    return text, skipped
