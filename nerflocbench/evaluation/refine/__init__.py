"""Test-time refinement of predicted 3D boxes against the NeRF's density (``score --refine``).

A network predicts a box roughly; the fitted radiance field knows where the matter is. Each box
is snapped onto the field's occupancy by a coarse-to-fine *search* (no learned parts); the
options named below are the fields of :class:`RefineConfig`:

1. **Upright frame.** The box (fitted to a true box with
   :func:`~nerflocbench.geometry.boxes.box_from_corners`) is moved to the world frame; with
   ``upright=True`` (Objectron boxes are gravity aligned) its axis closest to the world ``up``
   becomes exactly ``up`` (sign kept) and the other two are made horizontal.
2. **Occupancy grid.** ``res[p]^3`` points on a regular grid over the box enlarged by
   ``margins[p]`` of its size per side (pass p = 0 coarse, later passes fine), in the box's
   frame, all boxes of the view in one batched density query. A point is *occupied*
   (``criterion="density"``, the default) when sigma exceeds half the 99th percentile of
   sigma over the box's coarse grid (the half-maximum iso-surface: fitted fields' surfaces
   are blurred and their density scale varies), or (``criterion="transmittance"``) when a ray
   coming from outside the search region along each of the 6 axis directions is at least
   half absorbed there (optical depth >= ln 2: the surface a camera sees; scale free).
3. **Ground plane.** With ``ground=True`` the floor found on its density profile (step 7,
   ``faces="profile"``) or else the highest grid level below the box centre whose
   ring of cells outside the box's footprint is more than half occupied is the floor; every
   occupied point at or below it is dropped, and an object reaching down to within two cells of
   it gets its bottom face on the floor's top.
4. **The object.** The occupied points are split into 6-connected components
   (``scipy.ndimage.label``); the components with at least ``keep_fraction`` of the largest
   count of points inside the current box are the object, and so are those with at least
   ``keep_inside`` of their own points inside it (the fragments a thin part breaks into at
   the threshold); neighbours and floaters that only reach into the margin are dropped.
5. **Yaw.** The box is rotated about its vertical axis by the angle within ``yaw_range[p]``
   degrees (steps ``yaw_step[p]``; 45 in the coarse pass: every orientation of a box's
   footprint) whose footprint (area of the object's points' extents in
   the two horizontal axes) is smallest; among angles within ``yaw_tolerance`` (1 %) of the
   smallest area the one closest to the current yaw wins, so round objects keep their
   predicted yaw.
6. **Extents.** Each face goes to the object's extreme point along its axis plus half a cell.
7. **Faces and floor on their density profiles** (``faces="profile"``, the default). Fitted
   fields' surfaces are blurred over about a voxel (~1 cm on CPU fits), and their density
   differs from face to face and from the floor (a thin, faint layer, often 10-20x fainter
   than the objects), so no single threshold fits a whole box. Before the search, the
   floor under each upright box is found as the peak (the top of its plateau) of the median
   sigma over a ring around the footprint, profiled in height (:func:`~.profiles.profile_floor`); the
   search then ignores everything up to 1 cm above it. After the search (twice): each face's
   profile, the ``profile_quantile`` of sigma over 80 % of the face, every millimetre from 3
   cm inside to 2 cm outside, puts the face where the profile falls to half its peak walking
   outwards (:func:`~.profiles.profile_faces`); a box whose bottom is within max(3 cm, 10 % of its
   height) of the floor rests on it, and so does one up to 30 % of its height above it (or
   whose box as given stood that near the floor) with matter in the gap (the faint, unseen
   lower part of an object, not air: :func:`~.profiles.gap_is_filled`).
   ``faces="occupied"`` instead bisects each face on "some point of a ``face_samples``^2
   grid over the face (95 % of it) is occupied" and the floor on "more than half of a ring
   of points around the footprint is occupied" (the earlier rule). Before either
   (``face_yaw``), each vertical face is bisected on its two lateral halves: the line
   through the two face points gives a sub-step yaw residual; when the four faces agree
   (within 0.3 degrees) the box turns by their median (irregular or round objects, whose
   faces disagree, keep their yaw).

8. **Faces no camera saw** (``unseen_faces="floor"``, with the capture's cameras: the shard's
   observation views). A capture circles part of an object, and a fitted field leaves little
   or no density behind the faces turned away from every camera; snapped to it, a cereal
   box's 6 cm thin side can collapse to 1-2 cm. Along a horizontal axis with a face that no
   camera sees (none on its outer side, ``seen_elevation`` degrees above its plane), the box
   may not end smaller than ``unseen_min`` x its starting size: the unseen face moves out,
   the seen one stays (:func:`~.unseen.keep_unseen_faces`).
9. **Scores** (with the cameras). The field did not measure a side face no camera sees, so
   each such face of the refined box multiplies its score by ``unseen_score``
   (:func:`~.unseen.hidden_faces`; :func:`refine_predictions` keeps ``raw_score``): among
   boxes scored alike, those measured on every face rank first.

Capture range: when the object's points reach the boundary of the coarse search region (a
box predicted too small or off centre), the coarse pass is repeated around the grown box, at
most ``grow`` times, before the fine passes.

Safeguards: a box whose object has no occupied points, whose refined box has an IoU below
``min_iou`` with the box it started from, or whose sizes grew by more than ``max_growth``
(it took in a neighbour) is returned unchanged (a false positive in empty space stays where
it was, and a box does not jump to another object).

Everything is in metres; ``corners`` follow the Objectron order of
:mod:`nerflocbench.geometry.boxes`.

Modules: :mod:`.config` (:class:`RefineConfig`), :mod:`.box` (a box in its upright frame,
density sampling, point grids), :mod:`.search` (steps 2-6 on a sampled grid), :mod:`.profiles`
(step 7, ``faces="profile"``), :mod:`.bisection` (``faces="occupied"`` and ``face_yaw``),
:mod:`.unseen` (step 8), :mod:`.boxes` (:func:`refine_boxes`, one view's boxes), :mod:`.predictions`
(:func:`refine_predictions`, views of a benchmark against their clips' fields).

What the refinement gains on perturbed and predicted boxes, and how each default was
chosen, is measured by ``benchmarks/refine.py`` and ``score --refine``: docs/MEASUREMENTS.md,
"Test-time refinement", gives the commands and their figures.
"""

from .boxes import refine_boxes
from .config import DEFAULT_UP, RefineConfig
from .predictions import refine_predictions

__all__ = ["RefineConfig", "refine_boxes", "refine_predictions", "DEFAULT_UP"]
