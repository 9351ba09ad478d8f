"""A compact leaderboard with intervals, overall and per class, from scored runs.

For every scored run under ``--runs`` (each ``metrics.json`` written by ``nerflocbench score``
or the demo; unrefined rows), prints mAP@0.1, mAP@0.5 and the Average with their 95 %
intervals (a bootstrap over the split's clips, :mod:`nerflocbench.evaluation.bootstrap`),
then per class AP@0.1 and AP@0.5 with theirs. Runs scored before the per-class intervals
existed are scored again from their ``predictions.json`` (``--bench`` needed; the same
numbers, the same seeded bootstrap).

Usage::

    python benchmarks/leaderboard_summary.py --runs demo_out/runs --bench demo_out/bench
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def pct(x) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


def cell(value, interval) -> str:
    if interval is None:
        return pct(value)
    return f"{pct(value)} [{pct(interval[0])}-{pct(interval[1])}]"


def load_runs(runs: Path, bench: str | None) -> list[dict]:
    out = []
    for path in sorted(runs.rglob("metrics.json")):
        m = json.loads(path.read_text())
        if m.get("format") != "nerflocbench-metrics":
            continue
        iv = m.get("intervals") or {}
        if not iv.get("per_class") and bench and (path.parent / "predictions.json").is_file():
            from nerflocbench.evaluation.scoring import score_predictions
            again = score_predictions(path.parent / "predictions.json", bench, m["split"],
                                      m["protocol"]).metrics
            if again["mAP"] != m["mAP"]:
                raise SystemExit(f"{path}: scoring its predictions again gives other numbers")
            m["intervals"] = again["intervals"]
        out.append(m)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", required=True)
    ap.add_argument("--bench", default=None)
    args = ap.parse_args(argv)
    runs = sorted(load_runs(Path(args.runs), args.bench),
                  key=lambda m: -(m.get("average") or -1))
    classes = sorted({c for m in runs for c in m.get("classes_in_mean", [])})
    print("| method | mAP@0.1 | mAP@0.5 | Average | "
          + " | ".join(f"{c} AP@0.1 / AP@0.5" for c in classes) + " |")
    print("|---|---|---|---|" + "---|" * len(classes))
    for m in runs:
        iv = m.get("intervals") or {}
        row = [str(m.get("method")), cell(m["mAP"].get("0.1"), (iv.get("mAP") or {}).get("0.1")),
               cell(m["mAP"].get("0.5"), (iv.get("mAP") or {}).get("0.5")),
               cell(m.get("average"), iv.get("average"))]
        for c in classes:
            ap_c = (m.get("per_class") or {}).get(c) or {}
            ci = (iv.get("per_class") or {}).get(c) or {}
            row.append(f"{cell(ap_c.get('0.1'), ci.get('0.1'))} / "
                       f"{cell(ap_c.get('0.5'), ci.get('0.5'))}")
        print("| " + " | ".join(row) + " |")
    split = {m.get("split") for m in runs}
    print(f"\nsplit {', '.join(sorted(map(str, split)))}; percent; [95 % interval, bootstrap "
          f"over clips]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
