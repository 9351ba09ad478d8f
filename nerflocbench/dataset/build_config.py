"""The configuration of a build: everything a shard's content depends on, and its hash.

- :class:`BuildPreset`: the sizes of a build (H x W rays, N samples per ray, views and novel
  views per clip, the sampling rule, the NeRF fit preset) and :data:`PRESETS`, the named ones;
- :class:`BuildConfig`: a preset with the seed, the split fractions, the poor-fit threshold and
  the time budget; its canonical JSON (the manifest's ``config``) and its sha256 (every shard's
  ``config_hash``: a bench never lists shards of two configurations);
- :func:`config_like`: the configuration an existing benchmark was built with
  (``build --like``).

The device and the thread count are left out of the JSON and the hash: they say where a build
runs, not what it asks for.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass, fields

from ..errors import NerfLocBenchError
from ..presets import PresetTable
from .layout import BenchLayout
from .manifest import MANIFEST_NAME, read_manifest
from .schema import load_schema

__all__ = ["BuildPreset", "PRESETS", "BuildConfig", "config_like"]


@dataclass(frozen=True)
class BuildPreset:
    """Sizes of a build. ``height`` x ``width`` rays (portrait), ``num_samples`` per ray."""

    name: str
    height: int
    width: int
    num_samples: int
    num_views: int
    nerf_preset: str
    coarse_focal_divisor: float = 1.5
    novel_views: int = 0
    novel_jitter_m: float = 0.05
    novel_jitter_deg: float = 5.0
    sample_range: str = "focus"        # focus (per view, see sample_range) | scene (v1 rule)
    focus_halfwidth: float = 0.5       # x the median camera distance to the focus point


#: The build presets, a :class:`~nerflocbench.presets.PresetTable` (a name -> preset mapping).
PRESETS: PresetTable[BuildPreset] = PresetTable("build preset", BuildPreset, {
    # The paper's: 240 x 180 rays, 64 samples, about 20 views per clip.
    "default": BuildPreset("default", 240, 180, 64, 20, "default"),
    # Tests and the demo: the whole field of view at a lower resolution, few views; 32 samples
    # over the focus range (about 4-5 cm apart on demo clips).
    "tiny": BuildPreset("tiny", 48, 36, 32, 6, "tiny"),
})


@dataclass
class BuildConfig:
    preset: BuildPreset
    seed: int = 0
    fractions: tuple[float, float, float] = (0.7, 0.1, 0.2)
    min_psnr: float | None = None
    device: str = "auto"
    threads: int | None = None
    #: NeRF training seconds (None: the fit preset's fixed iteration count only). A budget
    #: makes shards depend on the machine's speed; it is recorded in the config and manifest.
    time_budget: float | None = None

    def to_json(self) -> dict:
        """The configuration as the manifest records it and :meth:`hash` hashes it; ``fit``:
        the NeRF fit preset's settings that differ from what its name stood for before the
        fit recipe options (:func:`~nerflocbench.nerf.presets.hash_fields`), left out when
        none does (the tiny preset), so that such builds keep their hash."""
        d = asdict(self)
        d.pop("device")
        d.pop("threads")
        from ..nerf.presets import PRESETS as FIT_PRESETS, hash_fields
        if self.preset.nerf_preset in FIT_PRESETS:
            fit = hash_fields(self.preset.nerf_preset)
            if fit:
                d["fit"] = fit
        return d

    def hash(self) -> str:
        """sha256 of the canonical JSON of everything that changes a shard's content."""
        text = json.dumps({"config": self.to_json(), "schema": load_schema().version},
                          sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()


def config_like(bench_dir: str | os.PathLike) -> "BuildConfig":
    """The build configuration of an existing benchmark (its ``manifest.json``): preset
    (sizes, views, sampling rule, NeRF preset), seed, split fractions, PSNR threshold and
    time budget, so that new clips are built exactly as its shards were. ``bench_dir``: the
    folder, or an open :class:`~.bench.Bench` (its manifest as read when opened)."""
    if not BenchLayout(bench_dir).manifest.is_file():
        raise NerfLocBenchError(f"--like {bench_dir}: no {MANIFEST_NAME}; not a built benchmark")
    try:
        manifest = read_manifest(bench_dir)   # the one reader of manifest.json
    except NerfLocBenchError as exc:   # not JSON, not an object: said as before, the reader's
        #                                line in brackets
        raise NerfLocBenchError(f"--like {bench_dir}: its manifest holds no readable build "
                                f"configuration ({exc})") from None
    try:
        doc = manifest["config"]
        known = {f.name for f in fields(BuildPreset)}
        unknown = sorted(set(doc["preset"]) - known)
        if unknown:
            raise NerfLocBenchError(f"--like {bench_dir}: its preset has fields this toolkit "
                                    f"does not know ({', '.join(unknown)}); upgrade nerflocbench")
        cfg = BuildConfig(BuildPreset(**doc["preset"]), seed=int(doc["seed"]),
                          fractions=tuple(doc["fractions"]), min_psnr=doc.get("min_psnr"),
                          time_budget=doc.get("time_budget"))
    except (KeyError, TypeError, ValueError, json.JSONDecodeError) as exc:
        raise NerfLocBenchError(f"--like {bench_dir}: its manifest holds no readable build "
                                f"configuration ({type(exc).__name__}: {exc})") from None
    return cfg
