"""A compact leaderboard with intervals, overall and per class, from scored runs.

For every scored run under ``--runs`` (each ``metrics.json`` written by ``nerflocbench score``
or the demo; unrefined rows), prints mAP@0.1, mAP@0.5 and the Average with their 95 %
intervals (a bootstrap over the split's clips, :mod:`nerflocbench.evaluation.bootstrap`),
then per class AP@0.1 and AP@0.5 with theirs. Runs scored before the per-class intervals
existed are scored again from their ``predictions.json`` (``--bench`` needed; the same
numbers, the same seeded bootstrap).

With ``--paired-against ROW`` (e.g. ``geometric``) it also prints every other row's difference
to that row, ``A - ROW`` for mAP@0.1, mAP@0.5 and the Average, with the 95 % interval of a
paired bootstrap (the same resampled clips score both rows,
:func:`nerflocbench.evaluation.bootstrap.paired_intervals`) and the share of replicates in
which the row is above ROW: two rows' own intervals overlap far more often than their
paired difference includes 0.

Usage::

    python benchmarks/leaderboard_summary.py --runs demo_out/runs --bench demo_out/bench \
        [--paired-against geometric]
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
        m["_dir"] = str(path.parent)
        out.append(m)
    return out


def signed(x) -> str:
    if x is None:
        return "-"
    text = f"{100 * x:+.1f}"
    return "0.0" if text in ("+0.0", "-0.0") else text


def paired_table(runs: list[dict], bench: str, against: str) -> list[str]:
    """Each row's difference to the row of method ``against``, with paired intervals."""
    from nerflocbench.evaluation.bootstrap import paired_intervals
    from nerflocbench.evaluation.scoring import score_predictions
    refs = [m for m in runs if m.get("method") == against]
    if len(refs) != 1:
        raise SystemExit(f"--paired-against {against}: {len(refs)} scored runs of that method "
                         f"under --runs (need exactly one)")
    ref = refs[0]

    def records(m):
        res = score_predictions(Path(m["_dir"]) / "predictions.json", bench, m["split"],
                                m["protocol"], intervals=False)
        if res.metrics["mAP"] != m["mAP"]:
            raise SystemExit(f"{m['_dir']}: scoring its predictions again gives other numbers")
        return res.records

    ref_records = records(ref)
    lines = [f"| method | mAP@0.1 - {against} | above in | mAP@0.5 - {against} | above in | "
             f"Average - {against} | above in |", "|---|---|---:|---|---:|---|---:|"]
    for m in runs:
        if m is ref:
            continue
        if (m.get("split"), m.get("protocol")) != (ref.get("split"), ref.get("protocol")):
            raise SystemExit(f"{m['_dir']}: scored on {m.get('split')} / {m.get('protocol')}, "
                             f"{against} on {ref.get('split')} / {ref.get('protocol')}")
        pi = paired_intervals(records(m), ref_records, m["protocol"])
        row = [str(m.get("method"))]
        for key, a, b, iv, share in (
                ("0.1", m["mAP"].get("0.1"), ref["mAP"].get("0.1"), pi["mAP"].get("0.1"),
                 pi["share_above"]["mAP"].get("0.1")),
                ("0.5", m["mAP"].get("0.5"), ref["mAP"].get("0.5"), pi["mAP"].get("0.5"),
                 pi["share_above"]["mAP"].get("0.5")),
                ("average", m.get("average"), ref.get("average"), pi["average"],
                 pi["share_above"]["average"])):
            diff = None if a is None or b is None else a - b
            cell_ = signed(diff) if iv is None else \
                f"{signed(diff)} [{signed(iv[0])} to {signed(iv[1])}]"
            row += [cell_, "-" if share is None else f"{100 * share:.1f} %"]
        lines.append("| " + " | ".join(row) + " |")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", required=True)
    ap.add_argument("--bench", default=None)
    ap.add_argument("--paired-against", default=None, metavar="ROW",
                    help="also each row minus this row's (e.g. geometric), paired intervals")
    args = ap.parse_args(argv)
    if args.paired_against and not args.bench:
        ap.error("--paired-against needs --bench (the rows' predictions are scored again)")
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
    if args.paired_against:
        print()
        print("\n".join(paired_table(runs, args.bench, args.paired_against)))
        print(f"\npercentage points; [95 % interval of the difference, a paired bootstrap over "
              f"clips]; above in: the share of replicates in which the row is above "
              f"{args.paired_against}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
