"""Box symmetries for the set loss: which corner orders describe the same box.

A box in Objectron order lists its 8 corners by the signs (x, y, z) of the unit cube
(``---, --+, -+-, -++, +--, +-+, ++-, +++``, corner k = 4 [x > 0] + 2 [y > 0] + [z > 0]). A
rotation of the box's own frame that maps the box onto itself relabels its corners: the same
eight points, another order. A network that cannot tell such twins apart (a box turned by 180
degrees about its up axis looks the same, and so does a cylinder turned about its axis) is
pulled by a corner L1 in one fixed order towards the blend of the orders, which shrinks the
box (a 50/50 blend of a box and its 180-degree twin collapses two axes to zero).

This module lists, for every rotation of the cube's 24-element rotation group, the corner
permutation it induces and which box axes it exchanges; :func:`valid_symmetries` keeps those
that map a given box onto itself (its sizes along exchanged axes agree to ``rel_tol``). Every
box admits the four of the D2 group (identity and the 180-degree turns about its three
axes); a box with a square footprint (a cylinder's box, e.g. a bottle's) also admits the
quarter turns about its up axis; a cube all 24. :func:`symmetric_l1` is the corner L1 with
the best admissible order, shared by the Hungarian matcher and :class:`~.losses.SetCriterion`,
so every method that uses them trains symmetry-invariantly. The IoU terms need nothing: the
aligned GIoU of :mod:`.losses` depends on the ground-truth box as a point set.
"""

from __future__ import annotations

import itertools

import numpy as np
import torch

from ..geometry.boxes import UNIT_BOX_KEYPOINTS

#: (8, 3) corner signs in Objectron order (of the geometry's unit box).
SIGNS = np.rint(2 * UNIT_BOX_KEYPOINTS[1:]).astype(np.int64)

#: (4, 3, 3) the half turns that map every box onto itself with its sizes on the same axes:
#: identity and 180 degrees about the local x, y and z axes (``R @ D`` and ``R`` describe the
#: same box, only the corner order differs); among :data:`CUBE_PERMS` they are the rotations
#: that exchange no axes.
HALF_TURNS = np.array([np.diag(d) for d in ((1.0, 1, 1), (1.0, -1, -1), (-1.0, 1, -1),
                                            (-1.0, -1, 1))])


def _rotation_group() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(24, 8) corner permutations, (24, 3) axis maps and (24, 3, 3) matrices of the cube's
    proper rotations.

    For rotation R (a signed permutation matrix, det +1), the box relabelled by R has its
    corner k at the old corner whose signs are ``R^T s_k``; its axis i runs along old axis
    ``axes[i]`` (so the relabelled box's size along i is the old size along ``axes[i]``).
    Row 0 is the identity.
    """
    perms, axes, mats = [], [], []
    for order in itertools.permutations(range(3)):
        for flips in itertools.product((1, -1), repeat=3):
            r = np.zeros((3, 3), np.int64)
            for i, (j, f) in enumerate(zip(order, flips)):
                r[i, j] = f
            if round(np.linalg.det(r)) != 1:
                continue
            old = SIGNS @ r                      # row k: R^T s_k
            idx = [int(np.flatnonzero((SIGNS == o).all(1))[0]) for o in old]
            perms.append(idx)
            axes.append(list(order))
            mats.append(r)
    perms, axes, mats = np.array(perms), np.array(axes), np.array(mats)
    first = int(np.flatnonzero((perms == np.arange(8)).all(1))[0])
    keep = [first] + [i for i in range(len(perms)) if i != first]
    return perms[keep], axes[keep], mats[keep]


CUBE_PERMS, CUBE_AXES, CUBE_ROTATIONS = _rotation_group()

#: (24,) bool: the four turns about the box's own +y axis (0, 90, 180, 270 degrees). A box and
#: its quarter-turned relabelling are the same point set (its x and z sizes exchanged), so
#: the IoU cannot tell them apart; see ``orders="quarter_turns"``.
Y_TURNS = CUBE_ROTATIONS[:, 1, 1] == 1

#: Which corner orders of a ground-truth box the losses may compare a prediction with.
ORDERS = ("symmetries", "quarter_turns", "rotations")


def half_sizes(corners: torch.Tensor) -> torch.Tensor:
    """(..., 8, 3) corners in Objectron order -> (..., 3) half edge lengths along the box's
    x, y, z (same units)."""
    signs = torch.as_tensor(SIGNS, dtype=corners.dtype, device=corners.device)
    e = signs.transpose(0, 1) @ corners / 8.0                    # (..., 3, 3) half-edge vectors
    return e.norm(dim=-1)


def valid_symmetries(corners: torch.Tensor, rel_tol: float = 0.02) -> torch.Tensor:
    """(G, 8, 3) true boxes -> (G, 24) bool: the rotations of :data:`CUBE_PERMS` that map each
    box onto itself (sizes along exchanged axes equal to ``rel_tol`` of the largest).
    The identity and the three 180-degree turns are always admissible."""
    h = half_sizes(corners.float())                               # (G, 3)
    axes = torch.as_tensor(CUBE_AXES, device=corners.device)      # (24, 3)
    moved = h[:, axes]                                            # (G, 24, 3)
    tol = rel_tol * h.amax(-1, keepdim=True).clamp_min(1e-12)     # (G, 1)
    return ((moved - h[:, None, :]).abs() <= tol[..., None]).all(-1)


def admissible_orders(gt: torch.Tensor, orders: str = "symmetries",
                      rel_tol: float = 0.02) -> torch.Tensor:
    """(G, 8, 3) true boxes -> (G, 24) bool: the orders of :data:`CUBE_PERMS` a prediction may
    be compared with.

    ``symmetries``: the rotations that map each box onto itself with its sizes
    (:func:`valid_symmetries`): the labelled box stays the same. ``quarter_turns``: those and
    the turns about the box's +y axis by 90 degrees, which relabel the same eight points with
    the x and z sizes exchanged. An upright box whose footprint is turned by 90 degrees with
    its x and z sizes swapped is the same box (the same IoU with every box); with
    ``symmetries`` the loss still tells the two apart, and a network that cannot tell which
    horizontal side is the long one hedges with a square footprint. ``rotations``: all 24,
    every labelling of the same eight points (the box as the IoU sees it): an object lying on
    a side (a quarter turn about a horizontal axis: its box's y axis horizontal) is then the
    upright box with its sizes exchanged, which an upright box head can predict.
    """
    if orders not in ORDERS:
        raise ValueError(f"orders must be one of {', '.join(ORDERS)}, got {orders!r}")
    if orders == "rotations":
        return torch.ones(gt.shape[0], len(CUBE_PERMS), dtype=torch.bool, device=gt.device)
    ok = valid_symmetries(gt, rel_tol)
    if orders == "quarter_turns":
        ok = ok | torch.as_tensor(Y_TURNS, device=gt.device)[None, :]
    return ok


def symmetric_l1(pred: torch.Tensor, gt: torch.Tensor, rel_tol: float = 0.02,
                 orders: str = "symmetries") -> tuple[torch.Tensor, torch.Tensor]:
    """Pairwise corner L1 with each ground-truth box in its best admissible order.

    Args:
        pred: (J, 8, 3) predicted corners; gt: (G, 8, 3) true boxes (same frame).
        orders: which orders are admissible (:func:`admissible_orders`).

    Returns:
        cost (J, G): ``min over admissible orders pi of mean |pred_j - gt_g[pi]|``, and
        best (J, G) int64: the index into :data:`CUBE_PERMS` attaining it (ties: the lowest).
    """
    return _order_l1(pred[:, None, None], gt, rel_tol, orders).min(dim=-1)  # over (J, G, 24)


def nearest_orders(pred: torch.Tensor, gt: torch.Tensor, rel_tol: float = 0.02,
                   orders: str = "symmetries") -> torch.Tensor:
    """Matched pairs (M, 8, 3) each -> (M, 8, 3): every ground-truth box relabelled into its
    admissible corner order nearest (L1) its prediction. No gradient flows into the choice."""
    with torch.no_grad():
        best = _order_l1(pred[:, None], gt, rel_tol, orders).argmin(-1)   # (M, 24) -> (M,)
    return reorder(gt, best)


def _order_l1(pred: torch.Tensor, gt: torch.Tensor, rel_tol: float,
              orders: str = "symmetries") -> torch.Tensor:
    """Mean corner L1 of ``pred`` (..., 8, 3), broadcast against (G, 24, 8, 3), with every
    order of :data:`CUBE_PERMS` of each gt box (G, 8, 3) -> (..., G, 24); inf where the
    order is not admissible (:func:`admissible_orders`)."""
    perms = torch.as_tensor(CUBE_PERMS, device=gt.device)         # (24, 8)
    l1 = (pred - gt[:, perms]).abs().mean(dim=(-1, -2))
    return l1.masked_fill(~admissible_orders(gt, orders, rel_tol), float("inf"))


def reorder(gt: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """(M, 8, 3) boxes, (M,) indices into :data:`CUBE_PERMS` -> (M, 8, 3) relabelled boxes."""
    perms = torch.as_tensor(CUBE_PERMS, device=gt.device)[index]  # (M, 8)
    return torch.gather(gt, 1, perms[..., None].expand(-1, -1, 3))
