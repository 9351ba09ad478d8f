"""The one preset mechanism (nerflocbench/presets.py): names, look-up, overrides, checks."""

from __future__ import annotations

from dataclasses import FrozenInstanceError, dataclass

import pytest

from nerflocbench.errors import NerfLocBenchError
from nerflocbench.presets import PresetTable


@dataclass(frozen=True)
class Sizes:
    name: str
    width: int = 8
    scale: float = 1.0
    budget: float | None = None
    mode: bool | str = False
    schedule: tuple = ((0, 4),)
    pair: tuple[int, int] = (1, 2)
    labels: tuple[str, ...] = ()


def _table() -> PresetTable:
    return PresetTable("size preset", Sizes, {"small": Sizes("small", width=4),
                                              "large": Sizes("large", width=64, scale=2.0)})


def test_names_keep_the_listed_order_and_the_table_is_a_mapping():
    t = _table()
    assert t.names() == ("small", "large")
    assert list(t) == ["small", "large"] and len(t) == 2 and "small" in t
    assert t["large"].width == 64
    assert ", ".join(t) == "small, large"
    assert [p.name for p in t.values()] == ["small", "large"]


def test_get_by_name_or_instance_and_one_line_error_naming_the_known():
    t = _table()
    assert t.get("small") is t["small"]
    own = Sizes("own", width=3)
    assert t.get(own) is own
    with pytest.raises(NerfLocBenchError) as err:
        t.get("medium")
    msg = str(err.value)
    assert "\n" not in msg
    assert msg == "unknown size preset 'medium'; choose one of small, large"
    assert t.get("medium", None) is None             # a mapping's get with a default
    with pytest.raises(KeyError):
        t["medium"]


def test_with_overrides_replaces_without_converting():
    t = _table()
    assert t.with_overrides("small") is t["small"]   # no overrides: the preset itself
    p = t.with_overrides("small", width=5, budget=3, mode="auto", pair=(3, 4),
                         labels=("a", "b"))
    assert (p.name, p.width, p.budget, p.mode, p.pair, p.labels) == \
        ("small", 5, 3, "auto", (3, 4), ("a", "b"))
    assert type(p.budget) is int                     # stored as given (a hash reads it)
    assert t["small"].width == 4                     # the table's preset untouched
    with pytest.raises(FrozenInstanceError):
        p.width = 6
    q = t.with_overrides(Sizes("own"), scale=0.5)
    assert q.name == "own" and q.scale == 0.5


def test_unknown_override_is_one_line_naming_it_and_the_known_fields():
    with pytest.raises(NerfLocBenchError) as err:
        _table().with_overrides("large", widht=3, depth=2)
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith("size preset 'large': unknown field(s) 'widht', 'depth'; known: ")
    assert "name, width, scale, budget, mode, schedule, pair, labels" in msg


@pytest.mark.parametrize("key, value", [
    ("width", "8"), ("width", 8.0), ("width", True), ("scale", "1"), ("scale", False),
    ("budget", "3"), ("mode", 1), ("schedule", [(0, 4)]), ("pair", (1, 2, 3)),
    ("pair", (1, "2")), ("labels", ("a", 1)), ("name", None)])
def test_override_of_the_wrong_type_is_refused(key, value):
    with pytest.raises(NerfLocBenchError, match=f"size preset 'small': {key} must be "):
        _table().with_overrides("small", **{key: value})


@pytest.mark.parametrize("key, value", [
    ("width", 0), ("scale", 2), ("scale", 0.5), ("budget", None), ("budget", 2.5),
    ("mode", True), ("mode", "auto"), ("schedule", ()), ("pair", (0, 0)), ("labels", ())])
def test_override_of_an_allowed_type_is_kept(key, value):
    assert getattr(_table().with_overrides("small", **{key: value}), key) == value


def test_setting_an_entry_checks_its_type_and_name():
    t = _table()
    t["tiny"] = Sizes("tiny", width=1)
    assert t.names() == ("small", "large", "tiny")
    with pytest.raises(TypeError, match="must be a Sizes"):
        t["dict"] = {"name": "dict"}
    with pytest.raises(ValueError, match="its name is 'small'"):
        t["other"] = Sizes("small")
    del t["tiny"]
    assert t.names() == ("small", "large")
    with pytest.raises(TypeError, match="not a dataclass"):
        PresetTable("thing", dict, {})


def test_monkeypatch_setitem_restores_the_entry(monkeypatch):
    """Tests patch a preset with monkeypatch.setitem (a mapping's get with a default)."""
    t = _table()
    old = t["small"]
    with monkeypatch.context() as m:
        m.setitem(t, "small", Sizes("small", width=99))
        m.setitem(t, "extra", Sizes("extra"))
        assert t["small"].width == 99 and "extra" in t
    assert t["small"] is old and "extra" not in t


def test_another_name_field():
    @dataclass(frozen=True)
    class Suite:
        suite: str
        objects: int | None = 3

    t = PresetTable("suite", Suite, {"easy": Suite("easy"), "hard": Suite("hard", None)},
                    name_field="suite")
    assert t.with_overrides("hard", objects=2) == Suite("hard", 2)
    with pytest.raises(NerfLocBenchError, match="^suite 'easy': unknown field"):
        t.with_overrides("easy", object=2)
