"""The leaderboard: collecting scored runs, CSV and Markdown export, margins over the
prior reference row, CLI."""

import io
import json
import shutil
from pathlib import Path

import pandas as pd
import pytest
import torch
from click.testing import CliRunner

from nerflocbench.cli import main
from nerflocbench.dataset.manifest import manifest_hash
from nerflocbench.errors import NerfLocBenchError
from nerflocbench.evaluation.leaderboard import (COLUMNS, INTERVAL_COLUMNS, MARGIN_COLUMNS,
                                               export_leaderboard)
from nerflocbench.evaluation.ground_truth import load_ground_truth
from nerflocbench.evaluation.scoring import save_result, score_predictions
from fixtures.fake_bench import make_fake_bench

torch.set_num_threads(1)


def _views(bench, shift=0.0, keep=1.0):
    gts, _ = load_ground_truth(bench, "test-scenes")
    out = []
    for i, g in enumerate(gts):
        boxes = [{"corners": (c[1:] + shift).tolist(), "category": cat, "score": 0.9}
                 for c, cat in zip(g.gt_corners, g.gt_categories)]
        if i % round(1 / keep):
            boxes = []
        out.append({"shard": g.shard, "view": g.view, "boxes": boxes})
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("lb")
    bench = make_fake_bench(root / "bench", clips=3, views=5,
                            splits=["train", "test-scenes", "test-scenes"], seed=4)
    specs = {"perfect": ({"method": "oracle", "modality": "X"}, _views(bench)),
             "shifted": ({"method": "shifty", "modality": "C"}, _views(bench, 0.05)),
             "nested/empty": ({"method": "nothing"}, [])}
    expected = {}
    for name, (meta, views) in specs.items():
        res = score_predictions({"views": views, "meta": meta}, bench, "test-scenes")
        save_result(res, root / "runs" / name, figures=False)
        expected[meta["method"]] = res.metrics
    (root / "runs" / "fit").mkdir()
    (root / "runs" / "fit" / "metrics.json").write_text(json.dumps({"psnr_heldout": 30.0}))
    return root / "runs", expected, bench


def test_export_csv(runs, tmp_path):
    root, expected, bench = runs
    text, skipped = export_leaderboard(root, "csv", tmp_path / "lb.csv")
    assert skipped == ["fit/metrics.json"]
    assert (tmp_path / "lb.csv").read_text() == text
    df = pd.read_csv(io.StringIO(text))
    assert list(df.columns) == list(COLUMNS) and len(df) == 3
    assert list(df["method"]) == ["oracle", "shifty", "nothing"]  # best Average first
    top = df.iloc[0]
    assert top["mAP@0.1"] == 1.0 and top["mAP@0.9"] == 1.0 and top["Average"] == 1.0
    assert top["recall@0.5"] == 1.0 and top["modality"] == "X"
    shifted = df.iloc[1]
    m = expected["shifty"]
    assert shifted["mAP@0.5"] == pytest.approx(m["mAP"]["0.5"])
    assert shifted["Average"] == pytest.approx(m["average"]) and 0 < m["average"] < 1
    assert df.iloc[2]["Average"] == 0.0 and df.iloc[2]["run"] == "nested/empty"
    assert set(df["manifest_hash"]) == {manifest_hash(bench)}
    assert set(df["split"]) == {"test-scenes"} and set(df["protocol"]) == {"ranked"}
    assert set(df["views"]) == {10} and set(df["objects"]) == {m["num_gt"]}
    assert set(df["dataset_version"]) == {m["dataset_schema_version"]}
    assert set(df["toolkit_version"]) == {"0.1.0"} and set(df["refined"]) == {"no"}


def test_export_md(runs):
    root, expected, _ = runs
    text, _ = export_leaderboard(root, "md")
    lines = text.strip().splitlines()
    assert len(lines) == 2 + 3 and all(l.startswith("| ") and l.endswith(" |") for l in lines)
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    assert header[:3] == ["method", "modality", "fusion"] and "mAP@0.5 (%)" in header
    assert set(lines[1].replace("|", "").split()) <= {"---", "---:"}
    row = dict(zip(header, [c.strip() for c in lines[3].strip("|").split("|")]))
    want = expected["shifty"]
    assert row["method"] == "shifty"
    assert row["mAP@0.5 (%)"] == f"{100 * want['mAP']['0.5']:.2f}"
    assert row["Average (%)"] == f"{100 * want['average']:.2f}"
    assert row["manifest_hash"] == want["manifest_hash"][:12] and row["fusion"] == "-"
    top = dict(zip(header, [c.strip() for c in lines[2].strip("|").split("|")]))
    assert top["mAP@0.9 (%)"] == "100.00" and top["recall@0.5 (%)"] == "100.00"


def test_refined_runs_get_their_own_row(runs, tmp_path):
    root, expected, _ = runs
    m = dict(expected["shifty"])
    m["refined"] = {k: expected["oracle"][k] for k in ("mAP", "average", "recall", "num_views",
                                                       "num_gt")}
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "metrics.json").write_text(json.dumps(m))
    df = pd.read_csv(io.StringIO(export_leaderboard(tmp_path, "csv")[0]))
    assert list(df["refined"]) == ["yes", "no"] and list(df["Average"]) == [1.0, m["average"]]


def test_errors(runs, tmp_path):
    with pytest.raises(NerfLocBenchError, match="no scored run"):
        export_leaderboard(tmp_path, "md")
    root, expected, _ = runs
    bad = dict(expected["oracle"])
    del bad["mAP"]
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "metrics.json").write_text(json.dumps(bad))
    # the only run is invalid: no table, and the message names it and its problem
    with pytest.raises(NerfLocBenchError, match=r"no scored run .* skipped 1 invalid, e\.g\. "
                                                r"x/metrics.json \(missing key 'mAP'\)"):
        export_leaderboard(tmp_path, "csv")
    with pytest.raises(NerfLocBenchError, match="unknown format"):
        export_leaderboard(root, "xlsx")


def _put(board: Path, name: str, doc) -> None:
    (board / name).mkdir(parents=True)
    text = doc if isinstance(doc, str) else json.dumps(doc)
    (board / name / "metrics.json").write_text(text)


def _tampered(expected):
    """name -> (metrics.json content, the problem its skipped entry names)."""
    good = expected["shifty"]

    def edit(fn):
        doc = json.loads(json.dumps(good))
        fn(doc)
        return doc
    return {
        "avg5": (edit(lambda d: d.update(average=5.0)), "average: 5.0 is above the maximum 1"),
        "pct": (edit(lambda d: d["mAP"].update({"0.5": "91%"})),
                "mAP.0.5: expected number or null, got string"),
        "neg": (edit(lambda d: d["recall"].update({"0.5": -0.1})),
                "recall.0.5: -0.1 is below the minimum 0"),
        "cls": (edit(lambda d: d["per_class"][next(iter(d["per_class"]))].update({"0.9": 6.11})),
                "is above the maximum 1"),
        "ref": (edit(lambda d: d.update(refined={"mAP": {"0.5": 1.17}, "average": 0.5})),
                "refined.mAP.0.5: 1.17 is above the maximum 1"),
        "refstr": (edit(lambda d: d.update(refined={"mAP": {}, "average": "50 %"})),
                   "refined.average: expected number or null, got string"),
        "views": (edit(lambda d: d.update(num_views="10")),
                  "num_views: expected integer, got string"),
        "nan": (json.dumps(good).replace(f'"average": {json.dumps(good["average"])}',
                                         '"average": NaN'), "average: non-finite number nan"),
        "broken": ('{"format": "nerflocbench-metrics", "mAP": ', "not readable JSON"),
    }


def test_invalid_runs_are_skipped_and_the_export_goes_on(runs, tmp_path):
    """A metrics.json that breaks the schema (an Average of 5.0 would print as 500 %, a
    "91%" string would go into the CSV) or is not JSON is left out with a one-line reason
    naming it; the valid runs still make the table, with the same numbers."""
    root, expected, _ = runs
    board = Path(shutil.copytree(root, tmp_path / "runs"))
    want, _ = export_leaderboard(root, "csv")
    tampered = _tampered(expected)
    for name, (doc, _) in tampered.items():
        _put(board, name, doc)
    text, skipped = export_leaderboard(board, "csv")
    assert text == want                              # the same rows, the bad ones left out
    assert skipped[skipped.index("fit/metrics.json")] == "fit/metrics.json"
    for name, (_, problem) in tampered.items():
        entry = [s for s in skipped if s.startswith(f"{name}/metrics.json (")]
        assert len(entry) == 1 and problem in entry[0] and "\n" not in entry[0], (name, skipped)
    assert len(skipped) == 1 + len(tampered)
    md, _ = export_leaderboard(board, "md")
    assert "500.00" not in md and "91%" not in md and "nan" not in md.lower()


def test_cli_export_names_the_skipped_invalid_run(runs, tmp_path):
    root, expected, _ = runs
    board = Path(shutil.copytree(root, tmp_path / "runs"))
    doc, problem = _tampered(expected)["avg5"]
    _put(board, "avg5", doc)
    res = CliRunner().invoke(main, ["leaderboard", "export", "--runs", str(board),
                                    "--format", "csv"])
    assert res.exit_code == 0, res.output
    assert len(pd.read_csv(io.StringIO(res.stdout))) == 3
    assert f"avg5/metrics.json ({problem})" in res.stderr
    assert "Traceback" not in res.output


def test_schema_accepts_what_score_writes(runs):
    """The metrics score wrote pass the stricter schema, and its bounds are really there."""
    from nerflocbench.schemas import first_problem
    _, expected, _ = runs
    for m in expected.values():
        assert first_problem(m, "metrics.schema.json") is None
    bad = dict(expected["oracle"], average=1.0 + 1e-12)
    assert "above the maximum 1" in first_problem(bad, "metrics.schema.json")


def test_cli_leaderboard_export(runs, tmp_path):
    root, _, _ = runs
    runner = CliRunner()
    res = runner.invoke(main, ["leaderboard", "export", "--runs", str(root), "--format", "csv"])
    assert res.exit_code == 0, res.output
    df = pd.read_csv(io.StringIO(res.stdout))
    assert len(df) == 3 and df.iloc[0]["method"] == "oracle"
    out = tmp_path / "board.md"
    res = runner.invoke(main, ["leaderboard", "export", "--runs", str(root), "--format", "md",
                               "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert out.read_text().startswith("| method | modality |")
    assert "| oracle | X |" in out.read_text()
    res = runner.invoke(main, ["leaderboard", "export", "--runs", str(tmp_path / "none")])
    assert res.exit_code == 2
    empty = tmp_path / "empty"
    empty.mkdir()
    res = runner.invoke(main, ["leaderboard", "export", "--runs", str(empty)])
    assert res.exit_code == 1 and "no scored run" in res.output


def test_margins_over_the_prior(runs, tmp_path):
    root, expected, bench = runs
    board = Path(shutil.copytree(root, tmp_path / "runs"))
    # a prior row of the same bench, split and protocol with non-trivial numbers (the real
    # prior scores 0 on this tiny bench, which would not tell a margin from a value)
    p = dict(expected["shifty"], method="prior")
    p["mAP"] = {k: 0.5 * v for k, v in p["mAP"].items()}
    p["average"] = 0.5 * p["average"]
    assert 0 < p["mAP"]["0.5"] and 0 < p["average"]
    (board / "prior").mkdir()
    (board / "prior" / "metrics.json").write_text(json.dumps(p))
    other = score_predictions({"views": _views(bench), "meta": {"method": "objy"}}, bench,
                              "test-scenes", "objectron")  # no prior of this protocol
    save_result(other, board / "objy", figures=False)
    refined = dict(expected["shifty"])
    refined["refined"] = {k: expected["oracle"][k] for k in ("mAP", "average", "recall",
                                                             "num_views", "num_gt")}
    (board / "refined").mkdir()
    (board / "refined" / "metrics.json").write_text(json.dumps(refined))
    df = pd.read_csv(io.StringIO(export_leaderboard(board, "csv")[0]))
    cols = list(COLUMNS)
    at = cols.index("Average") + 1
    assert list(df.columns) == cols[:at] + list(MARGIN_COLUMNS) + cols[at:]
    assert list(MARGIN_COLUMNS) == ["margin_mAP@0.1", "margin_mAP@0.5", "margin_mAP@0.9",
                                    "margin_average"]
    ranked = df[(df["protocol"] == "ranked") & (df["method"] != "prior")]
    assert len(ranked) == 5  # oracle, shifty, nothing, refined's two rows
    for _, row in ranked.iterrows():
        for col, base in (("margin_mAP@0.1", "0.1"), ("margin_mAP@0.5", "0.5"),
                          ("margin_mAP@0.9", "0.9")):
            assert row[col] == pytest.approx(row[f"mAP@{base}"] - p["mAP"][base], abs=1e-12)
        assert row["margin_average"] == pytest.approx(row["Average"] - p["average"], abs=1e-12)
    top = ranked.iloc[0]
    assert top["margin_average"] == pytest.approx(1.0 - p["average"])
    nothing = df[df["method"] == "nothing"].iloc[0]
    assert nothing["margin_mAP@0.5"] == pytest.approx(-p["mAP"]["0.5"])
    assert df[df["method"] == "prior"][list(MARGIN_COLUMNS)].isna().all().all()
    assert df[df["protocol"] == "objectron"][list(MARGIN_COLUMNS)].isna().all().all()
    md = export_leaderboard(board, "md")[0].splitlines()
    header = [c.strip() for c in md[0].strip("|").split("|")]
    assert "margin_average (pp)" in header
    i = int(ranked.index[0])  # the perfect run: the prior's margin, signed, in points
    cells = dict(zip(header, [c.strip() for c in md[2 + i].strip("|").split("|")]))
    assert cells["method"] == "oracle" and cells["margin_average (pp)"].startswith("+")
    assert cells["margin_average (pp)"] == f"{100 * (1.0 - p['average']):+.2f}"
    prior_cells = dict(zip(header, [c.strip() for c in
                                    md[2 + int(df.index[df["method"] == "prior"][0])]
                                    .strip("|").split("|")]))
    assert prior_cells["margin_mAP@0.1 (pp)"] == "-"


def test_manifest_hash_is_the_content_not_the_build_timings(tmp_path):
    """The same build on a slow machine (other seconds, another key order) has the same
    manifest hash; another shard checksum or split has another."""
    import json
    bench = make_fake_bench(tmp_path / "bench", clips=2, views=2,
                            splits=["train", "test-scenes"], seed=1)
    path = bench / "manifest.json"
    doc = json.loads(path.read_text())
    for i, e in enumerate(doc["shards"]):
        e["seconds"] = {"fit": 11.2 + i, "total": 12.3 + i}
    path.write_text(json.dumps(doc))
    want = manifest_hash(bench)
    for e in doc["shards"]:
        e["seconds"] = {"fit": 35.9, "total": 41.0}          # three times slower
    path.write_text(json.dumps(dict(reversed(list(doc.items()))), indent=2))
    assert manifest_hash(bench) == want
    for change in ("sha256", "split"):
        other = json.loads(path.read_text())
        other["shards"][0][change] = "val" if change == "split" else "0" * 64
        path.write_text(json.dumps(other))
        assert manifest_hash(bench) != want, change


# --------------------------------------------------------------------------------------------
# the interval columns
# --------------------------------------------------------------------------------------------
def test_every_row_carries_its_interval(make_bench, tmp_path):
    """The interval columns (mAP@0.1_lo ... Average_hi) come from each run's bootstrap."""
    bench = make_bench(clips=4, views=3, seed=6,
                       splits=["train", "test-scenes", "test-scenes", "test-scenes"])
    gts, _ = load_ground_truth(bench, "test-scenes")
    views = []
    for i, g in enumerate(gts):        # the first clip's boxes right, the others' shifted
        shift = 0.0 if g.shard == gts[0].shard else 0.12 * (1 + i % 2)
        views.append({"shard": g.shard, "view": g.view, "boxes": [
            {"corners": (c[1:] + shift).tolist(), "category": cat, "score": 0.9}
            for c, cat in zip(g.gt_corners, g.gt_categories)]})
    res = score_predictions({"views": views, "meta": {"method": "mixed"}}, bench,
                            "test-scenes")
    iv = res.metrics["intervals"]
    assert iv["unit"] == "clip" and iv["num_clips"] == 3 and iv["replicates"] == 1000
    save_result(res, tmp_path / "runs" / "mixed", figures=False)
    quick = score_predictions({"views": views, "meta": {"method": "quick"}}, bench,
                              "test-scenes", intervals=False)
    assert quick.metrics["intervals"] is None
    save_result(quick, tmp_path / "runs" / "quick", figures=False)

    text, _ = export_leaderboard(tmp_path / "runs", "csv")
    df = pd.read_csv(io.StringIO(text))
    assert list(df.columns[df.columns.get_loc("Average") + 1:][:6]) == list(INTERVAL_COLUMNS)
    row = df[df["method"] == "mixed"].iloc[0]
    for col, key in (("mAP@0.1", "0.1"), ("mAP@0.5", "0.5")):
        assert row[f"{col}_lo"] == pytest.approx(iv["mAP"][key][0])
        assert row[f"{col}_hi"] == pytest.approx(iv["mAP"][key][1])
        assert row[f"{col}_lo"] <= row[col] <= row[f"{col}_hi"]
    assert row["Average_lo"] == pytest.approx(iv["average"][0])
    assert row["Average_lo"] < row["Average_hi"]       # the clips disagree
    assert df[df["method"] == "quick"][list(INTERVAL_COLUMNS)].isna().all(axis=None)
    md, _ = export_leaderboard(tmp_path / "runs", "md")
    assert "mAP@0.5_lo (%)" in md and f"{100 * iv['mAP']['0.5'][1]:.2f}" in md
