"""The build's configuration hash (the fit preset's settings recorded, the tiny preset's hash
kept) and its poor-fit decision (on the raw held-out PSNR)."""

import json

# ---------------------------------------------------------------- the configuration hash
#: BuildConfig hashes the code gave before the hash recorded the fit preset's settings
#: (computed at fe16da4): the tiny preset's (the demo's) must stay, the default preset's must
#: not (its recipe options are on: its shards differ from those built under that hash).
TINY_HASH = "5f8e68cd18f5eb8152c8a1447eaf9318e7e0a0fc037dc4a2634764b913afc1a6"
DEFAULT_HASH_BEFORE = "825ff388ac9b36e382d1dd17db64b83363f0bde176c028cdb469397567f2de60"
DEFAULT_WITH_TINY_FIT_HASH = "b4c79057dfc643deb5c54e8df557ddc420912afbd0dd1e456f59275c04f5b71c"


def _changed(value):
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return value * 2 + 0.5
    if value is None:
        return 60.0
    if isinstance(value, str):
        return value + "-other"
    if isinstance(value, tuple):
        return value + ((9999, 8),)
    raise AssertionError(f"no other value for {value!r}")


def test_config_hash_keeps_the_tiny_preset_and_records_the_default_recipe():
    from dataclasses import replace
    from nerflocbench.dataset.build_config import PRESETS, BuildConfig
    assert BuildConfig(PRESETS["tiny"]).hash() == TINY_HASH
    assert "fit" not in BuildConfig(PRESETS["tiny"]).to_json()
    assert BuildConfig(replace(PRESETS["default"], nerf_preset="tiny")).hash() == \
        DEFAULT_WITH_TINY_FIT_HASH
    default = BuildConfig(PRESETS["default"])
    assert default.hash() != DEFAULT_HASH_BEFORE
    fit = default.to_json()["fit"]
    assert fit["appearance"] is True and fit["pose_refine"] == "auto" and fit["iterations"] == 720
    assert "width" not in fit and "name" not in fit        # at what the name stood for


def test_config_hash_changes_with_every_fit_preset_field(monkeypatch):
    """Each FitPreset field (recipe options and the rest) changes the build's hash when it
    leaves what the preset name stood for; each has a reference value (HASH_REFERENCE)."""
    from dataclasses import fields, replace
    from nerflocbench.dataset.build_config import PRESETS, BuildConfig
    from nerflocbench.nerf import presets as fit_presets
    names = [f.name for f in fields(fit_presets.FitPreset) if f.name != "name"]
    assert set(names) == set(fit_presets.HASH_REFERENCE["default"])
    tiny = fit_presets.PRESETS["tiny"]
    seen = {TINY_HASH}
    for name in names:
        monkeypatch.setitem(fit_presets.PRESETS, "tiny",
                            replace(tiny, **{name: _changed(getattr(tiny, name))}))
        h = BuildConfig(PRESETS["tiny"]).hash()
        assert h not in seen, name
        seen.add(h)
    monkeypatch.setitem(fit_presets.PRESETS, "tiny", replace(tiny))
    assert BuildConfig(PRESETS["tiny"]).hash() == TINY_HASH


# ---------------------------------------------------------------- poor fits
def test_poor_fit_is_decided_on_the_raw_heldout_psnr(tmp_path):
    """A shard records the raw protocol's held-out PSNR (what its samples, renders at the
    recorded poses, are), poor_fit is decided on it; the aligned one is recorded beside."""
    from fixtures.fake_bench import make_fake_bench
    from nerflocbench.dataset.build import aligned_psnr, manifest_entry, raw_psnr
    from nerflocbench.dataset.build_config import PRESETS, BuildConfig
    assert raw_psnr({"psnr_heldout": 35.0, "psnr_heldout_raw": 30.0}) == 30.0
    assert raw_psnr({"psnr_heldout": 27.0}) == 27.0
    bench = make_fake_bench(tmp_path / "b", clips=1, views=2)   # shards at 30 dB
    shard = next((bench / "shards").glob("*.h5"))
    assert aligned_psnr(bench, shard) is None                   # no fit metrics
    field_dir = bench / "fields" / shard.stem                   # the bench's layout
    field_dir.mkdir(parents=True)
    metrics = {"psnr_heldout": 35.0, "psnr_heldout_raw": 30.0, "heldout_protocol": "aligned"}
    (field_dir / "metrics.json").write_text(json.dumps(metrics))
    assert aligned_psnr(bench, shard) == 35.0
    for min_psnr, poor in ((32.0, True), (29.0, False), (None, False)):
        entry = manifest_entry(shard, BuildConfig(PRESETS["tiny"], min_psnr=min_psnr),
                               aligned_psnr(bench, shard))
        assert entry["poor_fit"] is poor, min_psnr
        assert entry["nerf_psnr_heldout"] == 30.0 and entry["nerf_psnr_heldout_aligned"] == 35.0
    (field_dir / "metrics.json").write_text(json.dumps({"psnr_heldout": 30.0,
                                                        "heldout_protocol": "raw"}))
    assert aligned_psnr(bench, shard) is None
