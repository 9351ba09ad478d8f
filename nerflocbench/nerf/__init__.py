"""Radiance fields: the field interface, volume rendering, fitting a clip, saving/loading.

World frame of the clip, metres; camera conventions of :mod:`nerflocbench.geometry.cameras`.

The original NeRF (:mod:`.vanilla`) is the reference of ``benchmarks/nerf_fit.py`` only: no
NeRF preset builds it, and it is imported from its module, not from here.
"""

from .analytic import BoxDensityField
from .bounds import capture_focus, check_poses, scene_bounds
from .field import GridField, RadianceField, register_field
from .fit import FitResult, fit_clip
from .presets import PRESETS, FitPreset, get_preset
from .render import near_far_for_view, render_view
from .compositing import volume_render
from .storage import load_field, save_field

__all__ = ["RadianceField", "GridField", "register_field", "volume_render", "render_view",
           "near_far_for_view", "scene_bounds", "capture_focus", "check_poses", "fit_clip", "FitResult",
           "save_field", "load_field", "FitPreset", "PRESETS", "get_preset", "BoxDensityField"]
