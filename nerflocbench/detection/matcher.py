"""Hungarian matching of J predictions to the G ground-truth boxes of each view.

Cost of assigning query j to gt box g (all in the normalised frame of :mod:`.frame`)::

    C[j, g] = w_cls * (-p_j(class_g)) + w_l1 * L1_jg + w_iou * (-GIoU_jg)

with p_j the softmax class probabilities, L1_jg the mean absolute corner difference with box
g in its best admissible corner order (:func:`.symmetry.symmetric_l1`: a box and its
180-degree twin cost the same) and GIoU the differentiable aligned GIoU of :mod:`.losses`. Solved per view with ``scipy.optimize.linear_sum_assignment``; every gt box gets
one query when G <= J (otherwise the J cheapest are matched).
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from ..geometry.giou import pairwise_giou
from .symmetry import symmetric_l1


@torch.no_grad()
def cost_matrix(logits: torch.Tensor, corners: torch.Tensor, labels: torch.Tensor,
                gt_corners: torch.Tensor, weight_class: float = 1.0, weight_l1: float = 5.0,
                weight_iou: float = 2.0, orders: str = "symmetries") -> torch.Tensor:
    """(J, C+1) logits, (J, 8, 3) corners, (G,) labels, (G, 8, 3) gt corners -> (J, G) cost.
    ``orders``: the gt corner orders the L1 may use (:func:`.symmetry.admissible_orders`)."""
    prob = logits.float().softmax(-1)
    cost_cls = -prob[:, labels]
    p, g = corners.float(), gt_corners.float()
    cost_l1 = symmetric_l1(p, g, orders=orders)[0]
    cost_iou = -pairwise_giou(p, g)
    cost = weight_class * cost_cls + weight_l1 * cost_l1 + weight_iou * cost_iou
    return torch.nan_to_num(cost, nan=1e6, posinf=1e6, neginf=-1e6)


@torch.no_grad()
def hungarian_match(logits: torch.Tensor, corners: torch.Tensor, targets: list[dict],
                    weight_class: float = 1.0, weight_l1: float = 5.0,
                    weight_iou: float = 2.0, orders: str = "symmetries"
                    ) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Per view b, (query indices, gt indices) int64 tensors of equal length, sorted by query.

    Args:
        logits: (B, J, C+1); corners: (B, J, 8, 3) normalised;
        targets: B dicts with ``labels`` (G,) and ``corners`` (G, 8, 3) normalised.
    """
    out = []
    for b, tgt in enumerate(targets):
        labels = tgt["labels"].to(logits.device)
        if labels.numel() == 0:
            empty = torch.zeros(0, dtype=torch.long, device=logits.device)
            out.append((empty, empty))
            continue
        cost = cost_matrix(logits[b], corners[b], labels, tgt["corners"].to(corners.device),
                           weight_class, weight_l1, weight_iou, orders)
        rows, cols = linear_sum_assignment(cost.cpu().numpy())
        order = np.argsort(rows)
        out.append((torch.as_tensor(rows[order], dtype=torch.long, device=logits.device),
                    torch.as_tensor(cols[order], dtype=torch.long, device=logits.device)))
    return out


@torch.no_grad()
def anchor_match(anchors: torch.Tensor, targets: list[dict], k: int = 4
                 ) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """One-to-many assignment for dense predictions (one per token with a fixed anchor).

    Each gt box claims the ``k`` anchors nearest its centre (Euclidean, normalised frame); an
    anchor claimed by several boxes goes to the box whose centre is nearest. The result does not
    depend on the network's outputs, so every box gets the same, stable positives from the
    first step on (as CenterNet / FCOS assign by location instead of by cost).

    Args:
        anchors: (B, J, 3) normalised anchor positions (e.g. token cell centres).
        targets: per view, ``corners`` (G, 8, 3) normalised.
        k: positives per gt box (clamped to J).

    Returns:
        Per view b, (anchor indices, gt indices) int64 tensors of equal length, sorted by anchor.
    """
    out = []
    for b, tgt in enumerate(targets):
        g = tgt["corners"]
        if g.shape[0] == 0:
            empty = torch.zeros(0, dtype=torch.int64)
            out.append((empty, empty))
            continue
        a = anchors[b].float()
        dist = torch.cdist(a, g.to(a).mean(1))                     # (J, G)
        kk = min(int(k), a.shape[0])
        near = torch.topk(dist, kk, dim=0, largest=False).indices  # (kk, G)
        claim = torch.zeros_like(dist, dtype=torch.bool)
        claim.scatter_(0, near, True)
        masked = torch.where(claim, dist, torch.full_like(dist, float("inf")))
        best = masked.argmin(1)                                    # (J,)
        pos = torch.isfinite(masked.min(1).values).nonzero().squeeze(1)
        out.append((pos.cpu().to(torch.int64), best[pos].cpu().to(torch.int64)))
    return out
