"""The refinement of one view's boxes: :func:`refine_boxes` (the steps of
:mod:`nerflocbench.evaluation.refine` in order, with the safeguards)."""

from __future__ import annotations

import copy
import math

import numpy as np

from ...errors import NerfLocBenchError
from ...geometry.boxes import fit_box_corners
from ...geometry.iou import iou_3d
from .bisection import bisect_faces, bisect_floor, yaw_from_faces
from .box import Box, Criterion, density, field_device, grid
from .config import RefineConfig
from .profiles import profile_faces, profile_floor
from .search import search_pass
from .unseen import hidden_faces, keep_unseen_faces

__all__ = ["refine_boxes"]


def refine_boxes(field, corners_cam, cam_to_world, config: RefineConfig | None = None, *,
                 return_info: bool = False, cameras=None):
    """Refine the boxes of one view against the field's density (see
    :mod:`nerflocbench.evaluation.refine`).

    Args:
        field: a :class:`~nerflocbench.nerf.field.RadianceField` in the clip's world frame
            (only ``field.density`` is used).
        corners_cam: (K, 8, 3) or (K, 9, 3) box corners in the view's OpenCV camera frame,
            metres (any 8 points; they are fitted to true boxes first).
        cam_to_world: (4, 4) OpenCV camera -> world of the view.
        config: the options (:class:`~.config.RefineConfig`; None: the defaults).
        return_info: also return a dict ``accepted`` (K,) bool, ``on_floor`` (K,) bool,
            ``sigma_threshold`` (K,) per metre, ``unseen_faces`` (K,) int (faces moved out
            by step 8), ``hidden_faces`` (K,) int (horizontal faces of the returned box no
            camera sees, :func:`~.unseen.hidden_faces`; 0 without ``cameras``).
        cameras: (C, 4, 4) camera -> world poses of the capture's views (the observed
            ones), or None. Given, with ``config.unseen_faces == "floor"``, a face none of
            them sees may not shrink the box below ``config.unseen_min`` of the start's
            size along its axis (:func:`~.unseen.keep_unseen_faces`).

    Returns:
        (K, 8, 3) refined corners in the camera frame, metres, float64 numpy (and the info dict
        with ``return_info``). A box the safeguards reject (no occupied points, IoU below
        ``min_iou`` with its start, sizes grown by more than ``max_growth``) is returned as
        given, fitted to a true box.
    """
    cfg = RefineConfig() if config is None else config
    c = np.asarray(corners_cam, dtype=np.float64)
    if c.ndim != 3 or c.shape[-1] != 3 or c.shape[1] not in (8, 9):
        raise NerfLocBenchError(f"corners_cam must be (K, 8, 3), got {c.shape}")
    c = c[:, -8:]
    k = len(c)
    pose = np.asarray(cam_to_world, dtype=np.float64)
    info = {"accepted": np.zeros(k, bool), "on_floor": np.zeros(k, bool),
            "sigma_threshold": np.zeros(k), "unseen_faces": np.zeros(k, int),
            "hidden_faces": np.zeros(k, int)}
    if k == 0:
        return (c.copy(), info) if return_info else c.copy()
    up_v = np.asarray(cfg.up, dtype=np.float64)
    up_v = up_v / np.linalg.norm(up_v)
    world = c @ pose[:3, :3].T + pose[:3, 3]
    boxes = [Box(w, up_v, cfg.upright) for w in world]
    starts = copy.deepcopy(boxes)
    start = np.stack([b.corners() for b in boxes])
    start_sizes = np.sort(np.stack([2 * b.half for b in boxes]), axis=1)
    sigma_occ = -math.log(1 - cfg.occ_threshold) / cfg.occ_step
    crits = [Criterion(cfg.criterion, sigma_occ, -math.log(1 - cfg.occ_threshold))
             for _ in range(k)]
    device = field_device(field)
    if cfg.ground and cfg.iters > 0 and cfg.faces == "profile":
        profile_floor(field, boxes, device, move=False)
    alive = [True] * k
    last_cells = [np.zeros(3)] * k
    schedule = [(p, None) for p in range(int(cfg.iters))]   # (pass parameters, boxes or all)
    regrown = 0
    while schedule:
        p, only = schedule.pop(0)
        pi = min(p, len(cfg.res) - 1)
        idx = [i for i in range(k) if alive[i] and (only is None or i in only)]
        if not idx:
            if only is None:
                break
            continue
        grids = {i: grid(boxes[i], cfg.margins[min(p, len(cfg.margins) - 1)], int(cfg.res[pi]))
                 for i in idx}
        sig = density(field, np.concatenate([grids[i][1] for i in idx]), device)
        n3 = int(cfg.res[pi]) ** 3
        for j, i in enumerate(idx):
            local, _, cells = grids[i]
            s_i = sig[j * n3:(j + 1) * n3]
            if p == 0 and cfg.criterion == "density" and cfg.relative_threshold is not None:
                crits[i].thr = max(cfg.min_sigma,
                                   cfg.relative_threshold * float(np.percentile(s_i, 99)))
            ok = search_pass(boxes[i], s_i, local, cells, crits[i], cfg.ground,
                             cfg.yaw_range[min(p, len(cfg.yaw_range) - 1)],
                             cfg.yaw_step[min(p, len(cfg.yaw_step) - 1)], cfg.keep_fraction,
                             cfg.keep_inside, yaw_tolerance=cfg.yaw_tolerance)
            last_cells[i] = cells
            if not ok:
                alive[i] = False
        if p == 0 and regrown < cfg.grow:
            touched = {i for i in idx if alive[i] and boxes[i].touched}
            if touched:          # search again around the grown boxes before the fine passes
                schedule.insert(0, (0, touched))
                regrown += 1
    if cfg.bisect_steps > 0 and cfg.iters > 0:
        sel = [i for i in range(k) if alive[i]]
        if sel:
            bx, cl, cr = ([boxes[i] for i in sel], [last_cells[i] for i in sel],
                          [crits[i] for i in sel])
            if cfg.face_yaw:
                yaw_from_faces(field, bx, cl, cr, cfg.face_samples, cfg.bisect_steps, device)
            if cfg.faces == "profile":
                for _ in range(cfg.profile_iters):
                    profile_faces(field, bx, device, quantile=cfg.profile_quantile)
                    if cfg.ground:
                        profile_floor(field, bx, device)
            else:
                bisect_faces(field, bx, cl, cr, cfg.face_samples, cfg.bisect_steps, device)
                bisect_floor(field, bx, cl, cr, cfg.face_samples, cfg.bisect_steps, device)
    # (C, 3) camera centres, world (steps 8 and 9)
    centres = (None if cameras is None else
               np.asarray(cameras, dtype=np.float64).reshape(-1, 4, 4)[:, :3, 3])
    if centres is not None and cfg.unseen_faces == "floor" and cfg.iters > 0:
        sel = [i for i in range(k) if alive[i]]
        moved = keep_unseen_faces([boxes[i] for i in sel], [starts[i] for i in sel], centres,
                                  cfg.unseen_min, cfg.seen_elevation)
        info["unseen_faces"][sel] = moved
    out = np.stack([b.corners() for b in boxes])
    if cfg.iters > 0:
        ious = np.asarray(iou_3d(out, start), dtype=np.float64)
        # sorted sizes, refined over given: a box that grew this much took in a neighbour
        sizes = np.sort(np.stack([2 * b.half for b in boxes]), axis=1)
        grew = (sizes / np.maximum(start_sizes, 1e-9)).max(axis=1)
        accept = np.asarray(alive) & (ious >= cfg.min_iou) & (grew <= cfg.max_growth)
        rejected = ~accept
        if rejected.any():   # returned as given (fitted to a true box, not re-oriented)
            out[rejected] = np.asarray(fit_box_corners(world[rejected]))[:, 1:]
        info["accepted"] = accept
        info["on_floor"] = np.array([b.on_floor for b in boxes]) & accept
        info["sigma_threshold"] = np.array([cr.thr for cr in crits])
    else:
        out = np.asarray(fit_box_corners(world))[:, 1:]
    if centres is not None:
        info["hidden_faces"] = np.array([hidden_faces(Box(o, up_v, cfg.upright), centres,
                                                      cfg.seen_elevation) for o in out])
    inv_r = pose[:3, :3].T
    cam = (out - pose[:3, 3]) @ inv_r.T
    return (cam, info) if return_info else cam
