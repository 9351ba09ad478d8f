"""The leaderboard's interval columns (mAP@0.1_lo ... Average_hi) from each run's bootstrap."""

import io

import pandas as pd
import pytest
import torch

from nerflocbench.evaluation.ground_truth import load_ground_truth
from nerflocbench.evaluation.leaderboard import INTERVAL_COLUMNS, export_leaderboard
from nerflocbench.evaluation.scoring import save_result, score_predictions
from fixtures.fake_bench import make_fake_bench

torch.set_num_threads(1)


def test_every_row_carries_its_interval(tmp_path):
    bench = make_fake_bench(tmp_path / "bench", clips=4, views=3, seed=6,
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
