"""The options of test-time refinement: :class:`RefineConfig`."""

from __future__ import annotations

from dataclasses import dataclass

from ...errors import NerfLocBenchError

__all__ = ["DEFAULT_UP", "RefineConfig", "CRITERIA", "FACE_RULES", "UNSEEN_RULES"]

#: World up of Objectron / ARKit / the synthetic clips.
DEFAULT_UP = (0.0, 1.0, 0.0)
#: What "occupied" can mean (:attr:`RefineConfig.criterion`).
CRITERIA = ("transmittance", "density")
#: How faces are placed after the search (:attr:`RefineConfig.faces`).
FACE_RULES = ("profile", "occupied")
#: What becomes of the faces no camera saw (:attr:`RefineConfig.unseen_faces`).
UNSEEN_RULES = ("floor", "measure")


@dataclass(frozen=True)
class RefineConfig:
    """How :func:`~nerflocbench.evaluation.refine.refine_boxes` snaps boxes onto a field's
    density (the steps are those of :mod:`nerflocbench.evaluation.refine`). Lengths are
    metres, angles degrees; the defaults are the measured ones of ``score --refine``.
    A sequence option gives one value per search pass (pass 0 coarse, later passes fine; the
    last entry is used for every pass beyond it).

    Raises :class:`~nerflocbench.errors.NerfLocBenchError` for an unknown ``criterion`` or
    ``faces``.
    """

    iters: int = 2
    """Search passes: pass 0 coarse (``margins[0]``, ``res[0]``, ``yaw_range[0]``), passes 1..
    fine (the last entry of each sequence); 0 returns the boxes fitted to true boxes,
    unrefined."""

    up: tuple[float, float, float] = DEFAULT_UP
    """(3,) world up (ARKit / Objectron: +y); normalised before use."""

    upright: bool = True
    """Make the boxes gravity aligned: their most vertical axis becomes ``up`` exactly, the
    other two horizontal."""

    ground: bool = True
    """Detect a floor below each box, leave it out of the object, and rest a box that reaches
    down to it on it."""

    margins: tuple[float, ...] = (0.3, 0.06)
    """Search region per pass: fraction of the box size added on each side."""

    res: tuple[int, ...] = (40, 48)
    """Grid points per axis of the search region, per pass."""

    yaw_range: tuple[float, ...] = (45.0, 2.0)
    """Yaw searched per pass, degrees either way of the current yaw. 45 in the coarse pass
    covers every orientation of a box's footprint (a quarter turn maps a box onto itself), so
    a start whose yaw is off by more than 15 degrees (the demo's laptops: a median 25) is
    still found; 15 lost them (README, "Choices, measured")."""

    yaw_step: tuple[float, ...] = (1.0, 0.25)
    """Step of the yaw search per pass, degrees."""

    yaw_tolerance: float = 0.01
    """Footprints within this fraction of the smallest one tie, and of those the angle
    nearest the current yaw wins (round objects keep their yaw)."""

    criterion: str = "density"
    """What "occupied" means. ``"density"``: sigma above a threshold,
    ``relative_threshold`` x the 99th percentile of sigma over the box's coarse grid (at least
    ``min_sigma`` /m): the half-maximum iso-surface of the blurred, semi-transparent surfaces
    fitted fields have (their density scale varies by clip and fit); with
    ``relative_threshold=None`` the absolute threshold ``-ln(1 - occ_threshold) / occ_step``
    (69 /m by default). ``"transmittance"``: the optical depth reaching the point from outside
    the search region, along every axis direction, is at least ``-ln(1 - occ_threshold)`` (ln
    2: the point where a ray from outside is half absorbed, the surface a camera sees); scale
    free and exact on sharp fields, but a field whose objects are semi-transparent (total
    optical depth ~1, as CPU-budget fits) loses them."""

    relative_threshold: float | None = 0.5
    """``criterion="density"``: the threshold as a fraction of the 99th percentile of sigma
    over the box's coarse grid; None: the absolute threshold (see ``criterion``)."""

    min_sigma: float = 1.0
    """``criterion="density"``: the relative threshold is at least this, per metre."""

    occ_threshold: float = 0.5
    """Fraction of a ray absorbed at the surface: optical depth ``-ln(1 - occ_threshold)``
    (``criterion="transmittance"``, and the absolute density threshold)."""

    occ_step: float = 0.01
    """Metres over which the absolute density threshold reaches that optical depth."""

    keep_fraction: float = 0.2
    """Connected components with fewer points inside the box than this fraction of the best
    one are not part of the object (neighbours and floaters reaching into the margin)."""

    keep_inside: float | None = 0.2
    """A component below ``keep_fraction`` is kept too when at least this fraction of its
    points lies inside the box: a part of the object that the threshold cut off from the rest
    (a laptop's thin lid breaks up into fragments of a few grid points), not a neighbour that
    reaches in from outside (most of it outside); None: ``keep_fraction`` alone decides."""

    face_samples: int = 24
    """Points per side of the grid over a face (``faces="occupied"`` bisection and the
    sub-step yaw)."""

    bisect_steps: int = 10
    """Bisection steps of the sub-cell face, floor and yaw refinements (0: none of them)."""

    face_yaw: bool = True
    """Sub-step yaw from the tilt of the bisected vertical faces, when the four agree."""

    min_iou: float = 0.2
    """A refined box with an IoU below this against the box it started from is rejected
    (returned as given)."""

    max_growth: float = 1.75
    """... and so is one whose sizes (sorted) grew by more than this factor over the start's
    (it took in a neighbour)."""

    grow: int = 2
    """Extra coarse passes, at most, for boxes whose object reaches the boundary of the coarse
    search region (boxes predicted too small or off centre)."""

    faces: str = "profile"
    """``"profile"``: faces and floor on their own density profiles (half-peak points);
    ``"occupied"``: faces bisected on the occupancy threshold."""

    profile_iters: int = 2
    """Rounds of face and floor profiles (``faces="profile"``)."""

    profile_quantile: float | tuple[float, ...] = 0.75
    """Quantile of sigma over a face that is profiled; a tuple: each is profiled and the
    outermost half-peak point wins."""

    unseen_faces: str = "floor"
    """With the capture's cameras given: ``"floor"``, along a horizontal axis with a face no
    camera sees (none on its outer side, ``seen_elevation`` above its plane), the box may not
    end smaller than ``unseen_min`` x the start box's size: the unseen face moves out to it,
    the seen face opposite staying put (the field knows nothing behind an unseen face; step
    8); ``"measure"``: such faces are placed on the field like the others."""

    unseen_min: float = 0.9
    """``unseen_faces="floor"``: the fraction of the start's size (1: an unseen face never
    makes the box smaller than it started; 0.9 chosen on the demo's validation clips, 0.7-1.0
    tried: README, "Choices, measured")."""

    unseen_score: float = 0.97
    """With the capture's cameras given, a refined box's score is multiplied by this for each
    horizontal face of it that no camera sees (``seen_elevation``): the field did not measure
    that face, so the box's size along it is a guess. Among boxes scored alike, the ones
    measured on every face rank first (1: the scores are left alone; chosen on the demo's
    validation clips: README, "Choices, measured")."""

    seen_elevation: float = 10.0
    """Degrees above a face's plane (from its centre) a camera must be to see it."""

    def __post_init__(self):
        if self.criterion not in CRITERIA:
            raise NerfLocBenchError(f"criterion must be transmittance or density, got "
                                    f"{self.criterion!r}")
        if self.faces not in FACE_RULES:
            raise NerfLocBenchError(f"faces must be profile or occupied, got {self.faces!r}")
        if self.unseen_faces not in UNSEEN_RULES:
            raise NerfLocBenchError(f"unseen_faces must be floor or measure, got "
                                    f"{self.unseen_faces!r}")
        if not 0.0 <= self.unseen_min <= 1.0:
            raise NerfLocBenchError(f"unseen_min must be in [0, 1] (a fraction of the start's "
                                    f"size), got {self.unseen_min!r}")
        if not 0.0 < self.unseen_score <= 1.0:
            raise NerfLocBenchError(f"unseen_score must be in (0, 1] (a factor on the score), "
                                    f"got {self.unseen_score!r}")
        if self.keep_inside is not None and not 0.0 < self.keep_inside <= 1.0:
            raise NerfLocBenchError(f"keep_inside must be in (0, 1] (a fraction of a "
                                    f"component) or None, got {self.keep_inside!r}")
        if not 0.0 <= self.seen_elevation < 90.0:
            raise NerfLocBenchError(f"seen_elevation must be in [0, 90) degrees, got "
                                    f"{self.seen_elevation!r}")
