"""Typed model options: NeRFLocConfig (documented fields, strict keys, the default preset's
values) and the options each registered method declares (strict overrides)."""

import inspect
from dataclasses import fields

import pytest
import torch

from nerflocbench.errors import NerfLocBenchError
from nerflocbench.model import NeRFLocConfig, build_nerfloc
from nerflocbench.model.crop import crop_cascade
from nerflocbench.model.nerfloc import INFO_FIELDS
from nerflocbench.training.config import PRESETS, TrainConfig, build_model, method_options
from nerflocbench.training.registry import METHOD_OPTIONS, METHODS, RUN_OPTIONS

from conftest import benchmark_module

torch.set_num_threads(1)

INFO = {"num_samples": 16, "height": 24, "width": 18, "num_classes": 9}
ALL = ["nerfloc", "3detr", "cdpn", "detr3d"]


def test_every_field_is_documented():
    """One ``#:`` comment (meaning, units or choices) right above every field."""
    lines = inspect.getsource(NeRFLocConfig).splitlines()
    for f in fields(NeRFLocConfig):
        at = next(i for i, line in enumerate(lines) if line.strip().startswith(f"{f.name}:"))
        assert lines[at - 1].strip().startswith("#:"), f.name


def test_unknown_key_is_a_one_line_error_naming_it():
    with pytest.raises(NerfLocBenchError, match=r"unknown NeRF-Loc option\(s\) 'd_modle'") as e:
        NeRFLocConfig.from_dict({"d_modle": 64, "tokens": "patch"})
    assert "\n" not in str(e.value) and "known: modality" in str(e.value)
    assert "d_model" in str(e.value) and "'tokens'" not in str(e.value)
    with pytest.raises(NerfLocBenchError, match="nerfloc model options: .*'slices'"):
        build_nerfloc({"slices": 3}, INFO)
    assert NeRFLocConfig.from_dict({"tokens": "patch"}).tokens == "patch"  # others: defaults


def test_defaults_are_the_default_preset():
    """The dataclass defaults ARE the default preset's model options, and a default nerfloc
    run (its modality, streams, fusion and head included) builds exactly NeRFLocConfig()."""
    preset = PRESETS["default"].model
    assert NeRFLocConfig.from_dict(preset) == NeRFLocConfig()
    assert all(getattr(NeRFLocConfig(), k) == v for k, v in preset.items())
    resolved = TrainConfig(bench="").resolve()["model"]
    assert NeRFLocConfig.from_dict(resolved) == NeRFLocConfig()
    assert NeRFLocConfig().slice_pool == 6 and NeRFLocConfig().up is True
    assert set(NeRFLocConfig().options()) == set(NeRFLocConfig.option_names())
    assert not set(INFO_FIELDS) & set(NeRFLocConfig.option_names())


def test_presets_hold_options_some_method_reads():
    readers = set().union(*(opts for opts in METHOD_OPTIONS.values() if opts))
    for name, preset in PRESETS.items():
        assert set(preset.model) <= readers, name
        assert set(preset.model) >= set(PRESETS["default"].model), name  # overrides
        NeRFLocConfig.from_dict(preset.model)   # all NeRF-Loc options


def test_a_presets_method_options_apply_to_that_method_only():
    """The tiny preset's NeRF-Loc runs 3 crop steps over depth groups of 8 samples (chosen
    on val, selections.yaml's nerfloc-crop then nerfloc-design); the baselines keep the
    preset's shared 4 steps, nerfloc-paper its own design's 1, and a run's override wins
    over all of them."""
    tiny = PRESETS["tiny"]
    assert dict(tiny.methods) == {"nerfloc": {"crop_steps": 3, "depth_group": 8}}
    assert tiny.model["crop_steps"] == 4 and tiny.model["depth_group"] == 16
    assert TrainConfig(bench="", preset="tiny").resolve()["model"]["depth_group"] == 8
    steps = {m: TrainConfig(bench="", method=m, preset="tiny").resolve()["model"]["crop_steps"]
             for m in ("nerfloc", "nerfloc-paper", "3detr", "cdpn", "detr3d")}
    assert steps == {"nerfloc": 3, "nerfloc-paper": 1, "3detr": 4, "cdpn": 4, "detr3d": 4}
    over = TrainConfig(bench="", method="nerfloc", preset="tiny",
                       model_overrides={"crop_steps": 4}).resolve()["model"]
    assert over["crop_steps"] == 4
    assert tiny.method_model("nerfloc")["crop_min_next"] == tiny.model["crop_min_next"]
    with pytest.raises(TypeError):
        tiny.methods["nerfloc"]["crop_steps"] = 2         # read-only like the rest
    for name, preset in PRESETS.items():                 # only options the method reads
        for method, opts in preset.methods.items():
            assert set(opts) <= set(METHOD_OPTIONS[method]), (name, method)


def test_each_selections_first_variant_is_its_default():
    """benchmarks/selections.yaml: the first variant of every selection is the default of
    its time (no overrides of its own); NeRF-Loc's preset holds what its selections chose,
    and a selection's own overrides keep only what a later selection changed."""
    selection = benchmark_module("selection")
    doc = selection.load_selections()
    for name, sel in doc.items():
        first = sel["variants"][0]
        assert not first.get("model") and not first.get("train"), name
    nerfloc = PRESETS["tiny"].methods["nerfloc"]
    crop = doc["nerfloc-crop"]["variants"]
    assert "chosen" in crop[0]["name"]
    assert all(v["model"]["crop_steps"] != nerfloc["crop_steps"] for v in crop[1:])
    design = doc["nerfloc-design"]
    chosen = [v for v in design["variants"] if "chosen" in v["name"]]
    assert len(chosen) == 1 and chosen[0]["model"] == {"depth_group": nerfloc["depth_group"]}
    for name in ("nerfloc-crop", "nerfloc-design"):       # made at the groups of 16 then
        assert doc[name]["model"] == {"depth_group": 16} != {"depth_group":
                                                              nerfloc["depth_group"]}
    assert selection.overrides(design, design["variants"][1], "model") == {
        "depth_group": 16, "decoder": "queries"}


def test_training_presets_are_one_preset_table():
    """The training presets (nerflocbench/presets.py's PresetTable of TrainPreset): typed,
    named, read-only, each with a baselines' size preset the baselines know."""
    from nerflocbench.baselines.common import BASELINE_SIZES
    from nerflocbench.presets import PresetTable
    from nerflocbench.training.config import TrainOptions, TrainPreset
    assert isinstance(PRESETS, PresetTable) and PRESETS.names() == ("default", "tiny")
    for name, preset in PRESETS.items():
        assert isinstance(preset, TrainPreset) and preset.name == name
        assert preset.baseline_sizes in BASELINE_SIZES, name
        assert isinstance(preset.train, TrainOptions)
        with pytest.raises(TypeError):
            preset.model["d_model"] = 1                   # a preset cannot be changed in place
    assert (PRESETS["tiny"].baseline_sizes, PRESETS["default"].baseline_sizes) == ("tiny", "full")
    with pytest.raises(NerfLocBenchError, match="^unknown training preset 'huge'; choose one "
                                                "of default, tiny$"):
        TrainConfig(bench="", preset="huge").resolve()
    with pytest.raises(NerfLocBenchError, match="training preset 'tiny': baseline_sizes must"):
        PRESETS.with_overrides("tiny", baseline_sizes=1)


@pytest.mark.parametrize("method,key,reader", [("3detr", "tokens", "nerfloc, nerfloc-paper"),
                                               ("nerfloc", "num_points", "3detr"),
                                               ("cdpn", "dec_layers",
                                                "3detr, detr3d, nerfloc, nerfloc-paper"),
                                               ("detr3d", "nope", None)])
def test_unknown_override_is_a_one_line_error(method, key, reader):
    with pytest.raises(NerfLocBenchError, match=f"model_overrides: {method} does not read "
                                                f"model option\\(s\\) '{key}'") as e:
        TrainConfig(bench="", method=method, preset="tiny", model_overrides={key: 1}).resolve()
    msg = str(e.value)
    assert "\n" not in msg and "its options: " in msg
    listed = msg.split("its options: ")[1].split(", ")
    assert set(listed) == METHOD_OPTIONS[method] - set(RUN_OPTIONS)
    assert (f"(read by {reader})" in msg) if reader else "read by" not in msg


def test_run_options_are_not_overrides():
    with pytest.raises(NerfLocBenchError, match="'modality' is set by TrainConfig's own "
                                                "field.*--modality") as e:
        TrainConfig(bench="", method="3detr", model_overrides={"modality": "X"}).resolve()
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("method,over,attr,value", [("3detr", {"num_points": 64}, "num_points",
                                                     64),
                                                    ("3detr", {"crop_refine": 0}, "refiners",
                                                     None),
                                                    ("nerfloc", {"tokens": "patch"},
                                                     "token_kind", "patch")])
def test_valid_override_is_used(method, over, attr, value):
    cfg = TrainConfig(bench="", method=method, preset="tiny", model_overrides=over).resolve()
    assert all(cfg["model"][k] == v for k, v in over.items())
    assert getattr(build_model(cfg, INFO), attr) == value


@pytest.mark.parametrize("method", ["cdpn", "detr3d"])
def test_size_option_override_is_used(method):
    def size(over):
        cfg = TrainConfig(bench="", method=method, preset="tiny",
                          model_overrides=over).resolve()
        return sum(p.numel() for p in build_model(cfg, INFO).parameters())
    assert size({"channels": [8, 16, 32]}) < size({})


@pytest.mark.parametrize("preset", list(PRESETS))
@pytest.mark.parametrize("method", ALL)
def test_every_method_builds_from_every_preset(method, preset):
    cfg = TrainConfig(bench="", method=method, preset=preset).resolve()
    got = {}
    METHODS["_record"] = lambda o, i: got.update(o) or METHODS[method](o, i)
    METHOD_OPTIONS["_record"] = METHOD_OPTIONS[method]
    try:
        torch.manual_seed(0)
        model = build_model({**cfg, "method": "_record"}, INFO)
    finally:
        METHODS.pop("_record"), METHOD_OPTIONS.pop("_record")
    assert isinstance(model, torch.nn.Module)
    assert set(got) <= METHOD_OPTIONS[method]          # the network gets only its options
    assert set(got) == set(cfg["model"]) & METHOD_OPTIONS[method]


def _recording(config):
    """A copy of a frozen config that records the names of the fields read from it (after
    its construction), and the set they go into."""
    read = set()

    class Recording(type(config)):
        def __getattribute__(self, name):
            read.add(name)
            return super().__getattribute__(name)

    copy = Recording(**{f.name: getattr(config, f.name) for f in fields(config)})
    read.clear()
    return copy, read


class Recording(dict):
    """A dict that records the keys read from it."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.read = set()

    def get(self, key, default=None):
        self.read.add(key)
        return super().get(key, default)

    def __getitem__(self, key):
        self.read.add(key)
        return super().__getitem__(key)

    def __contains__(self, key):
        self.read.add(key)
        return super().__contains__(key)


@pytest.mark.parametrize("method", ["3detr", "cdpn", "detr3d"])
def test_baselines_declare_exactly_what_they_read(method):
    """A baseline's declared options are its typed config's fields, and its network reads
    every one of them (with the crop stage on, so that every crop option is read)."""
    from nerflocbench.baselines import cdpn, detr3d, threedetr
    module, net = {"3detr": (threedetr, threedetr.ThreeDETR), "cdpn": (cdpn, cdpn.CDPN),
                   "detr3d": (detr3d, detr3d.DETR3D)}[method]
    config_class = {"3detr": threedetr.ThreeDETRConfig, "cdpn": cdpn.CDPNConfig,
                    "detr3d": detr3d.DETR3DConfig}[method]
    assert METHOD_OPTIONS[method] == set(config_class.option_names()) == module.OPTIONS
    cfg = TrainConfig(bench="", method=method, preset="tiny").resolve()
    config = config_class.from_options(method_options(method, cfg["model"]))
    recording, read = _recording(config)
    net(recording, INFO)
    assert read & set(config_class.option_names()) == METHOD_OPTIONS[method]


def test_crop_options_are_what_crop_cascade_reads():
    from nerflocbench.model.crop import CROP_OPTIONS
    opts = Recording({"crop_refine": 2, "modality": "X"})
    assert crop_cascade(opts, ("fine",), 9, 16) is not None
    assert opts.read == CROP_OPTIONS | {"modality"}
    assert CROP_OPTIONS <= set(NeRFLocConfig.option_names())


def test_size_presets_share_their_keys():
    from nerflocbench.baselines import cdpn, detr3d, threedetr
    for mod in (cdpn, detr3d, threedetr):
        assert set(mod.TINY) == set(mod.FULL) and set(mod.TINY) <= mod.OPTIONS, mod.__name__


@pytest.mark.parametrize("method", ["3detr", "cdpn", "detr3d"])
def test_baseline_sizes_is_a_named_preset_value(method):
    """The tiny or full sizes of a baseline's own options are the preset's ``baseline_sizes``,
    not a rule on ``d_model``; a config without it (a checkpoint written before it) takes them
    by ``d_model`` as it was built."""
    from nerflocbench.baselines import cdpn, detr3d, threedetr
    module = {"3detr": threedetr, "cdpn": cdpn, "detr3d": detr3d}[method]
    config_class = {"3detr": threedetr.ThreeDETRConfig, "cdpn": cdpn.CDPNConfig,
                    "detr3d": detr3d.DETR3DConfig}[method]

    def own(preset, **over):
        cfg = TrainConfig(bench="", method=method, preset=preset, model_overrides=over)
        model = cfg.resolve()["model"]
        config = config_class.from_options(method_options(method, model))
        return model.get("baseline_sizes"), config.own_options(module.TINY, module.FULL)

    assert own("tiny") == ("tiny", module.TINY)
    assert own("default") == ("full", module.FULL)
    assert own("default", d_model=64) == ("full", module.FULL)     # the preset's name wins
    assert own("tiny", baseline_sizes="full") == ("full", module.FULL)
    old = config_class.from_options({"d_model": 64})                # no baseline_sizes
    assert old.own_options(module.TINY, module.FULL) == module.TINY
    assert config_class.from_options({"d_model": 256}).sizes() == "full"
    with pytest.raises(NerfLocBenchError, match=f"^{method} model options: baseline_sizes "
                                                f"must be one of tiny, full, got 'huge'$"):
        config_class.from_options({"baseline_sizes": "huge"})
    with pytest.raises(NerfLocBenchError, match=rf"^{method} model options: unknown option\(s\)"
                                                rf" 'tokens'; known: "):
        config_class.from_options({"tokens": "patch"})


@pytest.mark.parametrize("method", ALL + ["nerfloc-paper"])
def test_a_run_stores_only_its_methods_options(method):
    for preset in PRESETS:
        model = TrainConfig(bench="", method=method, preset=preset).resolve()["model"]
        assert set(model) <= METHOD_OPTIONS[method] | set(RUN_OPTIONS), (method, preset)
        assert set(RUN_OPTIONS) <= set(model)
        assert method_options(method, model) == {k: v for k, v in model.items()
                                                 if k in METHOD_OPTIONS[method]}


def test_stored_config_keys_are_checked():
    """A stored ``model`` dict may hold other methods' preset options (checkpoints written
    before a run stored only its method's did): they are left out when the network is built;
    an option no method reads is refused."""
    cfg = TrainConfig(bench="", method="3detr", preset="tiny").resolve()
    assert "tokens" not in cfg["model"]                  # another method's: not stored
    old = {**cfg, "model": {**PRESETS["tiny"].model, **cfg["model"]}}
    assert "tokens" in old["model"] and "tokens" not in method_options("3detr", old["model"])
    torch.manual_seed(0)
    now = build_model(cfg, INFO)
    torch.manual_seed(0)
    before = build_model(old, INFO, "old.pt")
    assert all(torch.equal(a, b) for a, b in zip(now.state_dict().values(),
                                                 before.state_dict().values()))
    with pytest.raises(NerfLocBenchError, match="run.pt: model option.*'bogus' read by no "
                                                "method; 3detr's options: baseline_sizes") as e:
        build_model({**cfg, "model": {**cfg["model"], "bogus": 1}}, INFO, "run.pt")
    assert "\n" not in str(e.value)


def test_crop_min_next_shrinks_the_cube_of_the_later_steps_only():
    """``crop_min_next`` is the smallest half side of steps 2.. (a cup's box, 5 cm half size,
    is read in a 0.08 m cube there instead of the first step's 0.15 m); left out, every step
    keeps ``crop_min``."""
    import torch
    opts = {"crop_refine": 4, "crop_steps": 3, "crop_min": 0.15, "modality": "X"}
    same = crop_cascade(opts, ("fine",), 9, 16)
    assert [s.min_half_m for s in same] == [0.15, 0.15, 0.15]
    cascade = crop_cascade({**opts, "crop_min_next": 0.08}, ("fine",), 9, 16)
    assert [s.min_half_m for s in cascade] == [0.15, 0.08, 0.08]
    t = torch.linspace(1.0, 2.0, 8)[None]                        # normalised unit: 1 m
    unit = torch.tensor([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)],
                        dtype=torch.float32)
    corners = (0.05 * unit)[None, None]                           # 5 cm half sizes
    batch = {"t": t, "up": torch.tensor([[0.0, -1.0, 0.0]])}
    half = [float(step.crop(corners, batch)[3]) for step in cascade]
    assert half == pytest.approx([0.15, 0.08, 0.08])
