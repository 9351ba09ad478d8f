"""The set loss: Hungarian matching, cross-entropy, corner L1 and a differentiable 3D GIoU.

The IoU term is the differentiable aligned 3D GIoU of
:func:`nerflocbench.geometry.giou.aligned_iou_giou` (its definition is stated there); it is NOT
the evaluation IoU (:func:`nerflocbench.geometry.iou.iou_3d`).

All losses work in the normalised frame of :mod:`.frame` (metres minus (0, 0, t_mid),
divided by the sampled depth range), so L1 is unitless and IoU is scale-free.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from ..geometry.boxes import box_axes
from ..geometry.giou import aligned_iou_giou
from .frame import normalise
from .matcher import anchor_match, hungarian_match
from .symmetry import nearest_orders

def targets_from_batch(batch: dict, min_visibility: float = 0.0,
                       num_classes: int = 9) -> list[dict]:
    """Per view, the gt boxes trained on: ``labels`` (G,) int64, ``corners`` (G, 8, 3)
    normalised. Kept: real (``gt_mask``), class in [0, num_classes), and
    ``gt_visibility > min_visibility`` (a box with no corner in the view is not in its rays)."""
    corners = normalise(batch["gt_corners"][..., 1:, :].float(), batch["t"])
    keep = batch["gt_mask"] & (batch["gt_visibility"] > min_visibility) & \
        (batch["gt_category_id"] >= 0) & (batch["gt_category_id"] < num_classes)
    return [{"labels": batch["gt_category_id"][b][keep[b]],
             "corners": corners[b][keep[b]]} for b in range(corners.shape[0])]


@dataclass
class SetCriterion:
    """L = w_cls CE + w_l1 L1 + w_iou (1 - GIoU), after Hungarian matching on the same terms.

    CE over all J queries (unmatched ones target the no-object class C, whose weight is
    ``no_object_weight``); L1 = mean absolute corner error (normalised units) over matched
    boxes, each ground-truth box taken in the corner order of its symmetries that is nearest
    the prediction (:mod:`.symmetry`, as the matcher does); the IoU term is averaged over
    matched boxes. Defaults follow DETR (1, 5, 2, 0.1).

    With ``weight_size`` > 0 a size term is added (and reported as ``loss_size``): the mean absolute difference of the log
    half sizes (:func:`~nerflocbench.geometry.boxes.box_axes`) of each matched prediction and its box, in the box's
    nearest corner order, so axis by axis. Unlike the corner L1 (flat in the size while the
    centre is off by more than the size error) and the IoU (which grows a box whose centre is
    uncertain), it pulls every box to its object's size whatever its centre error.

    Dense outputs (``outputs["anchors"]`` (B, J, 3) present: one prediction per token at a
    fixed anchor) are assigned by location instead (:func:`.matcher.anchor_match`, the
    ``anchor_k`` anchors nearest each box centre are its positives); the terms are the same.

    With ``weight_rot`` > 0 a rotation term is added (``loss_rot``): the mean absolute
    difference of the unit axes (:func:`~nerflocbench.geometry.boxes.box_axes`) of each matched prediction and its box in
    the nearest corner order. The corner L1 sees a wrong yaw only through the corners it
    moves, little for a box whose centre is still off; this term sees it directly.

    ``box_orders`` (:func:`.symmetry.admissible_orders`): ``symmetries`` compares a prediction
    with its box in the nearest of the box's own symmetric orders; ``quarter_turns`` also
    with the box turned by 90 degrees about its y axis and relabelled (x and z sizes
    exchanged), the same eight points and so the same IoU; ``rotations`` in every one of the
    24 labellings of its eight points (a box lying on a side is then an upright box with its
    sizes exchanged).

    With ``iou_class_target`` the class term is IoU-aware (as VarifocalNet's): a matched
    prediction's target puts the IoU of its (final) box with its object (the aligned IoU of
    :func:`~nerflocbench.geometry.giou.aligned_iou_giou`, no gradient) on its class and the rest
    on no-object, instead of all on its class, so that a class probability also says how well
    the box sits and the ranked protocols rank well-placed boxes first. The term stays
    normalised by the summed class weights of the targets, as the one-hot one is.

    Outputs of a refining network may carry ``aux_corners``, a list of (B, J, 8, 3) boxes of
    its earlier stages: each gets the L1 and IoU terms with the same matches.
    """

    num_classes: int = 9
    weight_class: float = 1.0
    weight_l1: float = 5.0
    weight_iou: float = 2.0
    no_object_weight: float = 0.1
    anchor_k: int = 4
    weight_size: float = 0.0
    weight_rot: float = 0.0
    box_orders: str = "symmetries"
    iou_class_target: bool = False

    def box_terms(self, p: torch.Tensor, g: torch.Tensor, anything: torch.Tensor) -> dict:
        """The box terms of matched pairs p, g (M, 8, 3): ``loss`` (weighted sum) and each
        term detached (``loss_l1``, ``loss_iou``, and ``loss_size`` / ``loss_rot`` when their
        weights are > 0). ``anything``: a tensor of the graph, used when M = 0 so that every
        parameter still takes part (DDP)."""
        if p.shape[0] == 0:
            zero = anything.sum() * 0.0
            out = {"loss": zero, "loss_l1": zero.detach(), "loss_iou": zero.detach()}
            out.update({k: zero.detach() for k, w in (("loss_size", self.weight_size),
                                                       ("loss_rot", self.weight_rot)) if w})
            return out
        g = nearest_orders(p, g.to(p), orders=self.box_orders)
        loss_l1 = (p - g).abs().mean()
        loss_iou = (1.0 - aligned_iou_giou(p, g)[1]).mean()
        loss = self.weight_l1 * loss_l1 + self.weight_iou * loss_iou
        out = {"loss_l1": loss_l1.detach(), "loss_iou": loss_iou.detach()}
        if self.weight_size or self.weight_rot:
            _, axes_p, half_p = box_axes(p)
            _, axes_g, half_g = box_axes(g)
        if self.weight_size:   # computed only when it is part of the loss
            loss_size = (torch.log(half_p.clamp_min(1e-6))
                         - torch.log(half_g.clamp_min(1e-6))).abs().mean()
            loss = loss + self.weight_size * loss_size
            out["loss_size"] = loss_size.detach()
        if self.weight_rot:
            loss_rot = (axes_p - axes_g).abs().mean()
            loss = loss + self.weight_rot * loss_rot
            out["loss_rot"] = loss_rot.detach()
        return {"loss": loss, **out}

    def __call__(self, outputs: dict, targets: list[dict]) -> dict:
        logits, corners = outputs["logits"], outputs["corners"]
        b, j, c1 = logits.shape
        if "anchors" in outputs:
            matches = anchor_match(outputs["anchors"], targets, self.anchor_k)
        else:
            matches = hungarian_match(logits, corners, targets, self.weight_class,
                                      self.weight_l1, self.weight_iou, self.box_orders)
        target_cls = torch.full((b, j), c1 - 1, dtype=torch.long, device=logits.device)
        pred_sel, gt_sel = [], []
        for i, (pi, gi) in enumerate(matches):
            target_cls[i, pi] = targets[i]["labels"][gi].to(logits.device)
            pred_sel.append(corners[i, pi])
            gt_sel.append(targets[i]["corners"][gi].to(corners))
        weight = torch.ones(c1, device=logits.device, dtype=logits.dtype)
        weight[-1] = self.no_object_weight
        p = torch.cat(pred_sel) if pred_sel else corners.new_zeros(0, 8, 3)
        g = torch.cat(gt_sel) if gt_sel else corners.new_zeros(0, 8, 3)
        n = p.shape[0]
        if self.iou_class_target:
            loss_ce = self._iou_aware_ce(logits, target_cls, matches, p, g, weight)
        else:
            loss_ce = F.cross_entropy(logits.transpose(1, 2), target_cls, weight=weight)
        terms = self.box_terms(p, g, corners)
        loss = self.weight_class * loss_ce + terms.pop("loss")
        for aux in outputs.get("aux_corners", ()):
            # earlier stages of a refining network: the same matches and box terms
            pa = torch.cat([aux[i, pi] for i, (pi, _) in enumerate(matches)]) if n else \
                aux.new_zeros(0, 8, 3)
            loss = loss + self.box_terms(pa, g, aux)["loss"]
        out = {"loss_ce": loss_ce.detach(), **terms, "num_boxes": n}
        return {"loss": loss, **out}

    @staticmethod
    def _iou_aware_ce(logits: torch.Tensor, target_cls: torch.Tensor, matches, p: torch.Tensor,
                      g: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
        """The class term with IoU targets (see the class docstring): ``logits`` (B, J, C + 1),
        ``target_cls`` (B, J) the one-hot labels, ``p``, ``g`` (M, 8, 3) the matched pairs in
        the order of ``matches``. Each prediction weighs what its one-hot target's class
        weighs (1 matched, ``no_object_weight`` unmatched) and its term is the cross-entropy
        with its soft target, so it is smallest at p = target; the sum is divided by the
        summed weights (the one-hot term's normalisation, which it equals at IoU 1)."""
        q = torch.ones(target_cls.shape, dtype=logits.dtype, device=logits.device)  # (B, J)
        if p.shape[0]:
            rows = torch.cat([torch.full((len(pi),), i, dtype=torch.long)
                              for i, (pi, _) in enumerate(matches)]).to(logits.device)
            cols = torch.cat([torch.as_tensor(pi, dtype=torch.long)
                              for pi, _ in matches]).to(logits.device)
            q[rows, cols] = aligned_iou_giou(p.detach(), g)[0].clamp(0.0, 1.0).to(q.dtype)
        # q on the target class, 1 - q on no-object (an unmatched prediction: q = 1, one-hot)
        target = F.one_hot(target_cls, logits.shape[-1]).to(logits.dtype) * q[..., None]
        target[..., -1] += 1.0 - q
        w = weight[target_cls]                                          # (B, J)
        nll = -(target * F.log_softmax(logits, -1)).sum(-1)             # (B, J)
        return (w * nll).sum() / w.sum().clamp_min(1e-12)
