"""Reports of a scored run: the printed table, ``per_class.csv``, PR-curve and qualitative PNGs.

* :func:`format_table` - the paper's table: one row per class plus mAP, columns AP@0.1, @0.5,
  @0.9 and Average, percentages with two decimals (files keep fractions).
* :func:`per_class_frame` / ``per_class.csv`` - one row per class (and ``mAP``): gt count,
  AP at every threshold, Average, recall@0.5, as fractions; symmetric and refined columns
  when those blocks exist.
* :func:`plot_pr_curves` - the accumulated precision/recall arrays of each class
  (:class:`~nerflocbench.evaluation.protocols.Accumulation`, phase 2 of the scoring; ``compute_ap``
  of a curve is the class's AP) at a few thresholds, one PNG per class; :func:`pr_curves`
  accumulates them for records scored elsewhere.
* :func:`draw_qualitative` - ground truth (red) and predictions (blue) projected on the
  rendered fine view ``views/fine/rgb``: the 12 box edges from the 8 corners (Objectron
  order), cut at the near plane (parts behind the camera are not drawn; boxes entirely
  behind are skipped) and clipped to the image.

Figures use matplotlib's Agg backend (no display needed).
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..atomic import atomic_path
from ..geometry.boxes import BOX_EDGES
from .protocols import accumulate, evaluate_matches

__all__ = ["HEADLINE", "format_table", "per_class_frame", "pr_curves", "plot_pr_curves",
           "clip_segment", "box_segments_2d", "draw_qualitative", "write_qualitative",
           "write_reports", "pct"]

#: Headline thresholds of the tables (docs/EVALUATION.md).
HEADLINE = ("0.1", "0.5", "0.9")
NEAR_PLANE = 1e-3  # metres: box edges are cut at z = NEAR_PLANE before projecting


def pct(x) -> str:
    """A fraction as a percentage with two decimals (``0.5123 -> "51.23"``); None -> ``-``."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{100.0 * float(x):.2f}"


def _class_average(per_class: Mapping[str, float | None]) -> float | None:
    vals = list(per_class.values())
    if not vals or any(v is None for v in vals):
        return None
    return float(np.mean(vals))


def _headline(block: Mapping) -> list[str]:
    keys = list(block["mAP"])
    return [k for k in HEADLINE if k in keys] or keys[:3]


def _table_rows(block: Mapping, suffix: str = "", classes: Sequence[str] | None = None):
    cols = _headline(block)
    rows = []
    names = classes if classes is not None else [c for c in block["per_class"]
                                                 if block.get("per_class_num_gt", {}).get(c, 1)]
    for c in names:
        ap = block["per_class"].get(c)
        if ap is None:
            continue
        rows.append([c + suffix] + [pct(ap.get(k)) for k in cols] + [pct(_class_average(ap))])
    rows.append(["mAP" + suffix] + [pct(block["mAP"].get(k)) for k in cols]
                + [pct(block["average"])])
    return cols, rows


def _render(header: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(str(r[i])) for r in [header] + rows) for i in range(len(header))]
    line = lambda r: "  ".join(str(v).ljust(w) if i == 0 else str(v).rjust(w)  # noqa: E731
                               for i, (v, w) in enumerate(zip(r, widths)))
    return "\n".join([line(header), "-" * len(line(header))] + [line(r) for r in rows])


def format_table(metrics: Mapping) -> str:
    """The run's table as text: AP per class and mAP at the headline thresholds and Average,
    percentages with two decimals; then the symmetric rows (cup, bottle, mAP) and the refined
    table when present."""
    cols, rows = _table_rows(metrics)
    sym = metrics.get("symmetric")
    if sym:
        present = [c for c in sym.get("symmetric_classes", []) if sym["per_class"].get(c)
                   and sym.get("per_class_num_gt", {}).get(c, 0)]
        rows += _table_rows(sym, " (sym)", present)[1]
    header = ["class"] + [f"AP@{k}" for k in cols] + ["Average"]
    title = (f"protocol {metrics['protocol']}, split {metrics.get('split')}: "
             f"{metrics['num_views']} views, {metrics['num_gt']} objects, "
             f"{metrics.get('num_predictions', 0)} predictions (AP in %)")
    parts = [title, _render(header, rows)]
    ref = metrics.get("refined")
    if ref:
        _, rrows = _table_rows(ref, " (refined)")
        if ref.get("symmetric"):
            s = ref["symmetric"]
            present = [c for c in s.get("symmetric_classes", []) if s["per_class"].get(c)
                       and s.get("per_class_num_gt", {}).get(c, 0)]
            rrows += _table_rows(s, " (refined, sym)", present)[1]
        parts += ["", "after test-time refinement:", _render(header, rrows)]
    return "\n".join(parts)


def per_class_frame(metrics: Mapping):
    """pandas DataFrame: one row per class and a last ``mAP`` row; columns ``class``,
    ``num_gt``, ``AP@t`` for every threshold, ``Average``, ``recall@0.5`` (fractions), then
    ``sym_AP@t`` / ``sym_Average`` and ``refined_AP@t`` / ``refined_Average`` when present."""
    import pandas as pd

    keys = list(metrics["mAP"])
    blocks = [("", metrics)]
    if metrics.get("symmetric"):
        blocks.append(("sym_", metrics["symmetric"]))
    if metrics.get("refined"):
        blocks.append(("refined_", metrics["refined"]))
    classes = list(metrics["per_class"])
    rows = []
    for c in classes + ["mAP"]:
        row = {"class": c,
               "num_gt": (metrics.get("per_class_num_gt", {}).get(c) if c != "mAP"
                          else metrics["num_gt"])}
        for prefix, b in blocks:
            ap = b["mAP"] if c == "mAP" else (b["per_class"].get(c) or {})
            for k in keys:
                row[f"{prefix}AP@{k}"] = ap.get(k)
            row[f"{prefix}Average"] = b["average"] if c == "mAP" else (
                _class_average(ap) if ap else None)
            if prefix == "":
                rec = b["recall"] if c == "mAP" else b.get("per_class_recall", {}).get(c, {})
                row["recall@0.5"] = (rec or {}).get("0.5")
        rows.append(row)
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------------------------
# PR curves
# --------------------------------------------------------------------------------------------
def _project(points, k):
    from ..geometry.cameras import project
    return project(np.asarray(points, np.float64), np.asarray(k, np.float64))


def pr_curves(records: Sequence[Mapping], protocol: str = "ranked",
              thresholds: Sequence[float] | None = None, ious_key: str = "ious") -> dict:
    """Precision/recall curves of each class, traced as the protocol does.

    Args:
        records: per-view records as :func:`~nerflocbench.evaluation.protocols.evaluate`
            takes them, here with IoUs under ``ious_key`` (P, G) (those of
            :func:`~nerflocbench.evaluation.scoring.score_records`).
        protocol: ``ranked`` / ``nerfloc-paper`` (confidence-ranked walk, one point per
            prediction) or ``objectron`` (one point per view, dataset order).
        thresholds: IoU thresholds (default: the protocol's).

    Returns:
        ``{class: {threshold key: (recall (N,), precision (N,))}}`` for the classes with
        counted gt (:meth:`~nerflocbench.evaluation.protocols.Accumulation.pr_curves`);
        ``compute_ap(recall, precision)`` is the class's AP.
    """
    views = records if ious_key == "ious" else [{**r, "ious": r[ious_key]} for r in records]
    return accumulate(evaluate_matches(views, protocol, thresholds)).pr_curves()


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", str(name)).strip("_") or "x"


def plot_pr_curves(curves: Mapping, out_dir: str | os.PathLike,
                   keys: Sequence[str] = HEADLINE, title: str = "") -> list[Path]:
    """One PNG per class, ``pr_<class>.png``: precision against recall at the thresholds
    ``keys`` (those present), the AP of each in the legend (percent)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .ap import compute_ap

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for cls, per_t in curves.items():
        fig, ax = plt.subplots(figsize=(4.2, 3.6), dpi=100)
        for k in [k for k in keys if k in per_t] or list(per_t)[:3]:
            r, p = per_t[k]
            ap = compute_ap(r, p)
            ax.step(np.concatenate([[0.0], r]), np.concatenate([[p[0] if p.size else 0], p]),
                    where="post", label=f"IoU {k}: AP {100 * ap:.2f}")
        ax.set_xlim(0, 1.0)
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("recall")
        ax.set_ylabel("precision")
        ax.set_title(f"{cls} {title}".strip(), fontsize=9)
        ax.legend(fontsize=7, loc="lower left")
        fig.tight_layout()
        path = out / f"pr_{_safe(cls)}.png"
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png")
        plt.close(fig)
        paths.append(path)
    return paths


# --------------------------------------------------------------------------------------------
# qualitative overlays
# --------------------------------------------------------------------------------------------
def clip_segment(p, q, width: float, height: float):
    """Liang-Barsky clip of the 2D segment p-q (pixels) to [0, width] x [0, height]; the
    clipped (2, 2) segment, or None when it lies outside."""
    p, q = np.asarray(p, np.float64), np.asarray(q, np.float64)
    d = q - p
    t0, t1 = 0.0, 1.0
    for pk, qk in ((-d[0], p[0]), (d[0], width - p[0]), (-d[1], p[1]), (d[1], height - p[1])):
        if pk == 0:
            if qk < 0:
                return None
            continue
        r = qk / pk
        if pk < 0:
            t0 = max(t0, r)
        else:
            t1 = min(t1, r)
        if t0 > t1:
            return None
    return np.stack([p + t0 * d, p + t1 * d])


def box_segments_2d(corners, k, width: int, height: int, near: float = NEAR_PLANE):
    """Image segments of a box's 12 edges: ``corners`` (8|9, 3) in the OpenCV camera frame
    (metres, Objectron order), ``k`` (3, 3) intrinsics (pixels). Each edge is cut at the
    plane z = ``near`` (the part behind is dropped), projected, and clipped to the
    width x height image. Returns a list of (2, 2) pixel segments (empty when the box is
    behind the camera or outside the image)."""
    c8 = np.asarray(corners, np.float64)[-8:]
    segs = []
    for a, b in BOX_EDGES - 1:
        pa, pb = c8[a], c8[b]
        za, zb = pa[2], pb[2]
        if za < near and zb < near:
            continue
        if za < near or zb < near:
            s = (near - za) / (zb - za)
            cut = pa + s * (pb - pa)
            pa, pb = (cut, pb) if za < near else (pa, cut)
        uv = _project(np.stack([pa, pb]), k)
        seg = clip_segment(uv[0], uv[1], width, height)
        if seg is not None:
            segs.append(seg)
    return segs


def draw_qualitative(image: np.ndarray, k, gt_boxes, pred_boxes, path: str | os.PathLike,
                     title: str = "", pred_labels: Sequence[str] | None = None) -> Path:
    """Save a PNG of ``image`` (H, W, 3) uint8 with ground-truth boxes (N, 8|9, 3) in red and
    predicted boxes (M, 8|9, 3) in blue, camera frame, metres; ``k`` (3, 3) pixels. Small
    renders are shown enlarged (nearest neighbour), at least 320 pixels high."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    h, w = image.shape[:2]
    scale = max(1.0, 320.0 / h)
    fig = plt.figure(figsize=(w * scale / 100, h * scale / 100 + 0.3), dpi=100)
    ax = fig.add_axes([0, 0, 1, h / (h + 30 / scale)])
    ax.imshow(image, extent=(0, w, h, 0), interpolation="nearest")
    for boxes, colour, lw in ((gt_boxes, "#ff2020", 2.0), (pred_boxes, "#1f4fff", 1.2)):
        for b in boxes:
            for seg in box_segments_2d(b, k, w, h):
                ax.plot(seg[:, 0], seg[:, 1], color=colour, linewidth=lw)
    if pred_labels:
        for b, lab in zip(pred_boxes, pred_labels):
            segs = box_segments_2d(b, k, w, h)
            if segs:
                pts = np.concatenate(segs)
                ax.text(pts[:, 0].min(), pts[:, 1].min(), lab, color="#1f4fff", fontsize=6,
                        va="bottom", clip_on=True)
    ax.set_xlim(0, w)
    ax.set_ylim(h, 0)
    ax.axis("off")
    if title:
        fig.text(0.01, 0.99, title, fontsize=7, va="top")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=path.suffix.lstrip(".") or "png")
    plt.close(fig)
    return path


def _pick_views(records: Sequence[Mapping], num: int) -> list[int]:
    """Up to ``num`` record indices spread evenly over the views that have counted gt."""
    cand = [i for i, r in enumerate(records) if len(r["gt_categories"])
            and not np.all(np.asarray(r["gt_ignore"], bool))]
    if not cand or num <= 0:
        return []
    if len(cand) <= num:
        return cand
    return [cand[int(round(j * (len(cand) - 1) / (num - 1)))] if num > 1 else cand[0]
            for j in range(num)]


def write_qualitative(records: Sequence[Mapping], bench_dir: str | os.PathLike,
                      out_dir: str | os.PathLike, num: int = 4) -> list[Path]:
    """Qualitative PNGs of up to ``num`` views (spread over the split): the rendered fine view
    with the gt (red) and the top max(1, G) predictions by score (blue), G = gt boxes of the
    view. Files ``<clip id>_v<view>.png``."""
    from ..dataset.reader import open_shard

    paths = []
    for i in _pick_views(records, num):
        r = records[i]
        with open_shard(Path(bench_dir) / r["file"]) as sh:
            image = np.asarray(sh["views/fine/rgb"][r["view"]])
        scores = np.asarray(r["pred_scores"], np.float64)
        top = np.argsort(-scores, kind="stable")[:max(1, len(r["gt_categories"]))]
        preds = np.asarray(r["pred_corners"])[top] if top.size else np.zeros((0, 8, 3))
        labels = [f"{r['pred_categories'][j]} {scores[j]:.2f}" for j in top]
        paths.append(draw_qualitative(
            image, r["K"], np.asarray(r["gt_corners"]), preds,
            Path(out_dir) / f"{_safe(r['shard'])}_v{r['view']}.png",
            title=f"{r['shard']} view {r['view']}: gt red, predictions blue", pred_labels=labels))
    return paths


def write_reports(result, out_dir: str | os.PathLike, figures: bool = True,
                  num_qualitative: int = 4) -> dict[str, Path]:
    """``per_class.csv`` and, with ``figures``, ``pr_curves/pr_<class>.png`` (and
    ``pr_curves_symmetric/`` for the symmetric classes, ``pr_curves_refined/``) and
    ``qualitative/*.png`` of a :class:`~nerflocbench.evaluation.scoring.ScoreResult`; the PR
    curves are the result's accumulated arrays (``accumulation``,
    ``symmetric_accumulation``), not a new walk over its records."""
    out = Path(out_dir)
    paths: dict[str, Path] = {}
    csv = out / "per_class.csv"
    with atomic_path(csv) as tmp:
        per_class_frame(result.metrics).to_csv(tmp, index=False)
    paths["per_class_csv"] = csv
    if not figures:
        return paths
    m = result.metrics
    tag = f"({m['protocol']}, {m['split']})"
    plot_pr_curves(result.accumulation.pr_curves(), out / "pr_curves", title=tag)
    paths["pr_curves"] = out / "pr_curves"
    if m.get("symmetric"):
        sym = {c: v for c, v in result.symmetric_accumulation.pr_curves().items()
               if c in m["symmetric"]["symmetric_classes"]}
        plot_pr_curves(sym, out / "pr_curves_symmetric", title=f"symmetric IoU {tag}")
        paths["pr_curves_symmetric"] = out / "pr_curves_symmetric"
    if result.refined is not None:
        plot_pr_curves(result.refined.accumulation.pr_curves(), out / "pr_curves_refined",
                       title=f"refined {tag}")
        paths["pr_curves_refined"] = out / "pr_curves_refined"
    if num_qualitative > 0:
        write_qualitative(result.records, result.bench_dir, out / "qualitative", num_qualitative)
        paths["qualitative"] = out / "qualitative"
        if result.refined is not None:
            write_qualitative(result.refined.records, result.bench_dir,
                              out / "qualitative_refined", num_qualitative)
            paths["qualitative_refined"] = out / "qualitative_refined"
    return paths
