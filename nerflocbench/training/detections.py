"""The shared detection format, decoding, and ``predict``.

Every method's network returns, for a batch of B views (see :mod:`.trainer`)::

    {"logits": (B, J, C + 1)  class scores, index C = no object,
     "corners": (B, J, 8, 3)  corners in the NORMALISED camera frame of each view}

The normalised frame is :mod:`nerflocbench.detection.frame`'s (``reference_frame``): metres
minus (0, 0, the middle of ``t``), divided by the sampled depth range ``t[-1] - t[0]``.

Each view of :func:`predict` is an entry of ``predictions.json`` (read and written by the
scorer, ``nerflocbench.evaluation.predictions``)::

    {"views": [{"shard": clip id, "view": index along the shard's V axis,
                "boxes": [{"corners": 8 x 3 raw (metres, camera frame, Objectron order),
                           "fitted_corners": 8 x 3 of the nearest true box,
                           "category": class name, "score": float}, ...]}, ...]}

``score`` = the largest class probability other than no-object; the top-K boxes of a view by
score are kept (K = ``top_k``, default 10).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from ..dataset.schema import OBJECTRON_CLASSES
from ..detection.frame import denormalise


def gt_ignore(batch: dict) -> torch.Tensor:
    """(B, O) bool: gt boxes the ranked protocols ignore.

    With the fine stream loaded: the centre is behind the camera (z <= 0) or projects outside
    the fine image (K and H x W of ``fine_*``). Without it (coarse-only runs do not read the
    fine camera): boxes with ``gt_visibility == 0`` (no corner inside the fine image).
    Padding (``gt_mask`` False) is not covered here; callers drop it. A batch from
    :class:`~nerflocbench.dataset.torch_dataset.NeRFLocDataset` carries ``gt_ignore``
    (computed there on the fine camera for every stream choice), which is used as is.
    """
    if "gt_ignore" in batch:
        return batch["gt_ignore"].bool()
    centre = batch["gt_corners"][..., 0, :].float()             # (B, O, 3)
    hw = None
    for key in ("fine_samples", "fine_rgb", "fine_depth"):
        if key in batch:
            hw = batch[key].shape[1:3]
            break
    if "fine_K" in batch and hw is not None:
        from ..geometry.cameras import outside_image
        return outside_image(centre, batch["fine_K"].float()[:, None], hw[0], hw[1])
    return batch["gt_visibility"] <= 0


def _fit(corners: np.ndarray) -> np.ndarray:
    """(P, 8, 3) -> (P, 8, 3) corners of the nearest true boxes (geometry.boxes)."""
    from ..geometry.boxes import box_from_corners, corners_from_box
    if len(corners) == 0:
        return corners.reshape(0, 8, 3)
    rot, centre, scale = box_from_corners(corners.astype(np.float64))
    return np.asarray(corners_from_box(rot, centre, scale))[:, 1:]


def suppress_duplicates(corners: torch.Tensor, labels: torch.Tensor, order: torch.Tensor,
                        keep_at_most: int, radius: float = 0.5) -> list[int]:
    """Greedy non-maximum suppression for dense outputs, by centre distance.

    Walks ``order`` (indices, best score first) and keeps a box unless a kept box of the same
    class has its centre within ``radius`` times the kept box's mean edge length (metres or
    normalised alike: the rule is scale-free). Returns at most ``keep_at_most`` indices, in
    score order.

    Args:
        corners: (J, 8, 3) corners (any frame).
        labels: (J,) int class of each box.
        order: (M,) int64 candidate indices sorted by decreasing score.
    """
    from ..geometry.boxes import box_axes
    centre, _, half = box_axes(corners)                         # (J, 3), _, (J, 3)
    size = 2.0 * half.mean(-1)                                   # (J,) mean edge length
    kept: list[int] = []
    for j in order.tolist():
        if len(kept) >= keep_at_most:
            break
        ok = True
        for i in kept:
            if labels[i] == labels[j] and \
                    float((centre[i] - centre[j]).norm()) < radius * float(size[i]):
                ok = False
                break
        if ok:
            kept.append(j)
    return kept


def decode(outputs: dict, t: torch.Tensor, top_k: int = 10,
           classes: Sequence[str] = OBJECTRON_CLASSES) -> list[list[dict]]:
    """Network outputs of a batch -> per view, up to ``top_k`` boxes sorted by score.

    Dense outputs (``anchors`` present: one prediction per token, trained one-to-many) pass
    through :func:`suppress_duplicates` first; set predictions (Hungarian-trained queries) are
    taken as they are, as DETR does.

    Args:
        outputs: ``logits`` (B, J, C + 1), ``corners`` (B, J, 8, 3) normalised.
        t: (B, N) sample depths, metres.
    """
    prob = outputs["logits"].detach().float().softmax(-1)[..., :-1]  # (B, J, C)
    score, label = prob.max(-1)
    corners = denormalise(outputs["corners"].detach().float(), t)  # (B, J, 8, 3) metres
    dense = "anchors" in outputs
    views = []
    for b in range(prob.shape[0]):
        if dense:
            order = torch.topk(score[b], min(score.shape[1], 20 * top_k)).indices
            top = torch.tensor(suppress_duplicates(corners[b], label[b], order, top_k),
                               dtype=torch.int64)
        else:
            k = min(top_k, score.shape[1])
            top = torch.topk(score[b], k).indices  # sorted, ties by index (deterministic on CPU)
        raw = corners[b, top].detach().cpu().double().numpy().reshape(-1, 8, 3)
        fitted = _fit(raw)
        views.append([{"corners": raw[i].tolist(), "fitted_corners": fitted[i].tolist(),
                       "category": classes[int(label[b, j])], "score": float(score[b, j])}
                      for i, j in enumerate(top.tolist())])
    return views


def gt_record(batch: dict, b: int, ignore: torch.Tensor,
              classes: Sequence[str] = OBJECTRON_CLASSES) -> dict:
    """Ground truth of view ``b`` of a batch for scoring: ``gt_corners`` (G, 9, 3) metres,
    ``gt_categories`` (G,) names (ids beyond ``classes`` as their number), ``gt_ignore`` (G,)
    bool; padding removed. ``ignore``: (B, O) from :func:`gt_ignore`."""
    m = batch["gt_mask"][b]
    return {"gt_corners": batch["gt_corners"][b][m].double().cpu().numpy(),
            "gt_categories": [classes[int(c)] if 0 <= int(c) < len(classes) else str(int(c))
                              for c in batch["gt_category_id"][b][m]],
            "gt_ignore": ignore[b][m].cpu().numpy()}


@torch.no_grad()
def predict(model: torch.nn.Module, loader, device: str | torch.device = "cpu",
            top_k: int = 10, classes: Sequence[str] = OBJECTRON_CLASSES,
            include_gt: bool = False, batch_size: int = 8) -> list[dict]:
    """Run ``model`` (in eval mode) over ``loader``: batches of ``collate_views``, or a
    ``NeRFLocDataset`` (then batched by ``batch_size`` in dataset order).

    Returns one dict per view: ``shard``, ``view``, ``boxes`` (see the module docstring); with
    ``include_gt`` also ``gt_corners`` (G, 9, 3) metres, ``gt_categories`` (G,) names and
    ``gt_ignore`` (G,) bool (padding removed), for the scorer's ``score_views``. A view's
    boxes do not depend on the other views of its batch (eval mode, per-view attention, no
    batch norm). The model's previous train/eval mode is restored.
    """
    if isinstance(loader, torch.utils.data.Dataset):
        from ..dataset.torch_dataset import collate_views
        loader = torch.utils.data.DataLoader(loader, batch_size=batch_size, shuffle=False,
                                             collate_fn=collate_views)
    was_training = model.training
    model.eval()
    out: list[dict] = []
    try:
        for batch in loader:
            dev_batch = to_device(batch, device)
            outputs = model(model_inputs(dev_batch))
            per_view = decode(outputs, dev_batch["t"], top_k, classes)
            ign = gt_ignore(batch) if include_gt else None
            for b, boxes in enumerate(per_view):
                rec = {"shard": batch["shard"][b], "view": int(batch["view"][b]), "boxes": boxes}
                if include_gt:
                    rec.update(gt_record(batch, b, ign, classes))
                out.append(rec)
    finally:
        model.train(was_training)
    return out


#: The keys of a batch that hold the answer (ground truth): a method's ``forward`` never sees
#: them (:func:`model_inputs`); only the losses and the scorer read them.
TARGET_PREFIX = "gt_"


def model_inputs(batch: dict) -> dict:
    """The batch a network's ``forward`` gets: every key but the ground truth (those starting
    with :data:`TARGET_PREFIX`), so no method can read the answer, in training or scoring."""
    return {k: v for k, v in batch.items() if not str(k).startswith(TARGET_PREFIX)}


def to_device(batch: dict, device) -> dict:
    """Tensors of a batch on ``device``; float16 samples become float32 there."""
    out = {}
    for k, v in batch.items():
        if isinstance(v, torch.Tensor):
            v = v.to(device, non_blocking=True)
            if v.dtype == torch.float16:
                v = v.float()
        out[k] = v
    return out
