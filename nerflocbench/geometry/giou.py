"""A differentiable 3D GIoU of a predicted corner set and a true box, for the set loss and the
Hungarian matcher (as DETR keeps its GIoU in ``box_ops``).

Stated exactly: for a predicted set of 8 corners P and a ground-truth box G (a true box: centre
c, orthonormal axes R, half sizes h, all computed differentiably from G's corners), let
``A(P)`` be the smallest box with G's axes that contains P, i.e. the axis-aligned bounding box
of ``(P - c) R^T`` in G's frame. The IoU and GIoU are those of the two boxes ``A(P)`` and
``G``, which share their axes, so

    IoU  = |A(P) ∩ G| / |A(P) ∪ G|,   GIoU = IoU - (|H| - |A(P) ∪ G|) / |H|

with H the smallest G-aligned box containing both (all volumes exact products of interval
lengths). The set loss's IoU term is ``1 - GIoU``. This equals the exact oriented 3D IoU (GIoU)
whenever P is a true box with G's orientation up to a permutation of its axes (in particular at
a perfect prediction); when P is rotated relative to G, A(P) contains P, so the value is an
approximation that charges the misrotation as extra volume. It is piecewise smooth
(min/max/clamp), with gradients for P and for G at generic configurations (checked with
``torch.autograd.gradcheck`` in tests/test_losses.py). It is NOT the evaluation IoU: that is
:func:`nerflocbench.geometry.iou.iou_3d` (exact for oriented boxes, not differentiable).
"""

from __future__ import annotations

import torch

from .boxes import box_axes


def aligned_iou_giou(pred: torch.Tensor, gt: torch.Tensor, eps: float = 1e-9):
    """IoU and GIoU of the G-aligned hull of ``pred`` with ``gt`` (see the module docstring).

    Args:
        pred: (..., 8, 3) predicted corners (any 8 points), normalised or metres.
        gt: (..., 8, 3) ground-truth corners of true boxes, same frame; broadcast with pred.

    Returns:
        (iou, giou), each (...) broadcast shape; iou in [0, 1], giou in (-1, 1].
    """
    centre, axes, half = box_axes(gt)
    q = (pred - centre[..., None, :]) @ axes.transpose(-1, -2)  # (..., 8, 3) in G's frame
    qmin, qmax = q.min(-2).values, q.max(-2).values
    inter = (torch.minimum(qmax, half) - torch.maximum(qmin, -half)).clamp(min=0).prod(-1)
    vol_p = (qmax - qmin).prod(-1)
    vol_g = (2.0 * half).prod(-1)
    union = vol_p + vol_g - inter
    iou = inter / (union + eps)
    hull = (torch.maximum(qmax, half) - torch.minimum(qmin, -half)).prod(-1)
    giou = iou - (hull - union) / (hull + eps)
    return iou, giou


def pairwise_giou(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """(J, 8, 3) x (G, 8, 3) -> (J, G) GIoU of :func:`aligned_iou_giou`."""
    return aligned_iou_giou(pred[:, None], gt[None, :])[1]
