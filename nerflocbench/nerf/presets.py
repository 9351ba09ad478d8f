"""Fitting presets: training resolution, schedules and the grid field's settings."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass

from ..presets import PresetTable


@dataclass(frozen=True)
class FitPreset:
    """Settings of :func:`~nerflocbench.nerf.fit.fit_clip`.

    Sizes are pixels of the portrait training frames; ``res_schedule`` is
    ``((iteration, grid vertices per axis), ...)`` (coarse-to-fine growth);
    ``time_budget`` seconds of training (None, every preset's default: run exactly
    ``iterations``, so that a fit, and every shard built from it, does not depend on how busy
    the machine was). The training trajectory depends only on iterations (never on the
    clock), so a budget stops the same run earlier.
    """

    name: str
    width: int = 180
    height: int = 240
    iterations: int = 600
    time_budget: float | None = None
    batch_rays: int = 2048
    res_schedule: tuple = ((0, 64), (100, 96), (250, 128), (450, 160))
    inner_fraction: float = 0.75
    samples_per_voxel: float = 1.5
    samples_front: int = 8
    cull_transmittance: float = 1e-3
    lr_grid: float = 0.1
    lr_background: float = 0.05
    lr_decay_iters: int = 4000       # lr multiplied by 0.1 every lr_decay_iters
    occ_warmup: int = 40             # no pruning before this iteration
    occ_every: int = 16
    occ_threshold: float = 5e-3
    init_sigma: float = 1e-2         # initial opacity per cell
    tv_weight: float = 0.0
    bg_res: int = 16
    # --- the real-capture recipe (issue 28; nerflocbench.nerf.fit's docstring): each part
    # an option, off unless a preset turns it on, so that the tiny preset's fits (the demo's
    # shards) stay bit for bit what they were; valid_mask is on everywhere, and changes
    # nothing on a clip that marks no pixel invalid (every clip but undistorted scenes)
    valid_mask: bool = True          # never train on pixels a clip marks invalid (never scored)
    appearance: bool = False         # per-frame affine colour transforms (nerf.appearance)
    lr_appearance: float = 5e-3
    appearance_weight: float = 1e-2  # times AffineAppearance.regulariser() in the loss
    pose_refine: bool | str = False  # per-frame SE(3) corrections (nerf.pose_refine); "auto":
                                     # except where the poses are exact (poses_known_exact)
    lr_pose: float = 1e-3            # radians (rotation) and camera distances (translation)
    pose_start: int = 100            # corrections learnt from this iteration on
    pose_weight: float = 1.0         # times PoseCorrections.regulariser() in the loss
    far_from_aabb: bool = False      # the outer shell sampled only as far as instant-ngp's
                                     # aabb_scale box reaches (nerf.bounds.aabb_far)
    heldout: str = "raw"             # psnr_heldout's protocol: "raw" or "aligned" (nerf.heldout);
                                     # "auto": raw where the poses are exact, else aligned
    align_steps: int = 30            # "aligned": pose steps per held-out frame
    align_rays: int = 1024           # "aligned": pixels of its left half they are fitted on

    def to_dict(self) -> dict:
        return asdict(self)


#: The fit presets, a :class:`~nerflocbench.presets.PresetTable` (a name -> preset mapping).
PRESETS: PresetTable[FitPreset] = PresetTable("fit preset", FitPreset, {
    # 200 iterations: the demo builds its clips in one-thread workers, and more iterations
    # gained little PSNR for their time (docs/MEASUREMENTS.md, "Fit presets").
    "tiny": FitPreset(name="tiny", width=90, height=120, iterations=200,
                      batch_rays=2048, res_schedule=((0, 48), (80, 64), (160, 80)),
                      lr_decay_iters=1000),
    # The real-capture recipe of issue 28 on: per-frame appearance, valid pixels, and where
    # the poses are estimates (not the toolkit's synthetic clips) pose refinement and the
    # "aligned" held-out protocol. Fewer samples (one per cell, pruning at 1 % opacity, rays
    # ended at 1 % transmittance) pay for 720 iterations instead of 600 in less time
    # (docs/REAL_CAPTURES.md; benchmarks/real_capture.py measures each choice).
    "default": FitPreset(name="default", iterations=720, samples_per_voxel=1.0,
                         cull_transmittance=1e-2, occ_threshold=1e-2, appearance=True,
                         pose_refine="auto", heldout="auto"),
    # For test-time refinement (``score --refine-fields``): 1500 iterations on a grid grown to
    # 192^3, the sharpest density of the presets (the refinement snaps faces to it) at several
    # times the default's cost (docs/MEASUREMENTS.md, "Fit presets").
    "refine": FitPreset(name="refine", iterations=1500,
                        res_schedule=((0, 64), (100, 96), (250, 128), (450, 160), (800, 192))),
})


#: The settings each fit preset name stood for while a build's configuration hash named the
#: preset only (before the real-capture recipe, issue 28): every field (but ``name``) that
#: :func:`hash_fields` leaves out at this value. A name not listed stands for these
#: ``"default"`` values. Frozen literals, never read from :data:`PRESETS` or the class's
#: defaults, so that changing a preset or a default changes the hash; a field added to
#: :class:`FitPreset` gets the value that reproduces the behaviour before it here (or every
#: build's hash changes).
HASH_REFERENCE: dict[str, dict] = {
    "default": {
        "width": 180, "height": 240, "iterations": 600, "time_budget": None, "batch_rays": 2048,
        "res_schedule": [[0, 64], [100, 96], [250, 128], [450, 160]], "inner_fraction": 0.75,
        "samples_per_voxel": 1.5, "samples_front": 8, "cull_transmittance": 1e-3,
        "lr_grid": 0.1, "lr_background": 0.05, "lr_decay_iters": 4000, "occ_warmup": 40,
        "occ_every": 16, "occ_threshold": 5e-3, "init_sigma": 1e-2, "tv_weight": 0.0,
        "bg_res": 16,
        # the recipe's options off (valid_mask: never training on invalid pixels, the only
        # behaviour of the clips that mark some)
        "valid_mask": True, "appearance": False, "lr_appearance": 5e-3,
        "appearance_weight": 1e-2, "pose_refine": False, "lr_pose": 1e-3, "pose_start": 100,
        "pose_weight": 1.0, "far_from_aabb": False, "heldout": "raw", "align_steps": 30,
        "align_rays": 1024,
    },
}
HASH_REFERENCE["tiny"] = {**HASH_REFERENCE["default"], "width": 90, "height": 120,
                          "iterations": 200, "res_schedule": [[0, 48], [80, 64], [160, 80]],
                          "lr_decay_iters": 1000}
HASH_REFERENCE["refine"] = {**HASH_REFERENCE["default"], "iterations": 1500,
                            "res_schedule": [[0, 64], [100, 96], [250, 128], [450, 160],
                                             [800, 192]]}


def hash_fields(preset) -> dict:
    """The fields of a fit preset (a name or a :class:`FitPreset`) that a build's
    configuration hash records beside the preset's name: every field whose value (as JSON)
    differs from the one :data:`HASH_REFERENCE` gives the name, as protobuf leaves out a
    field at its default. Empty for a preset that fits as the name did before the recipe
    options (the tiny preset), so that its builds keep their hash."""
    p = get_preset(preset)
    ref = HASH_REFERENCE.get(p.name, HASH_REFERENCE["default"])
    doc = json.loads(json.dumps(asdict(p)))
    doc.pop("name")
    return {k: v for k, v in sorted(doc.items()) if k not in ref or ref[k] != v}


def get_preset(preset, **overrides) -> FitPreset:
    """A preset by name (``tiny``, ``default``, ``refine``) or a :class:`FitPreset`, with
    field overrides (:meth:`~nerflocbench.presets.PresetTable.with_overrides`: an unknown
    name, field or a value of the wrong type is a one-line error)."""
    return PRESETS.with_overrides(preset, **overrides)
