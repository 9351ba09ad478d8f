"""Oriented 3D boxes in the Objectron keypoint convention.

A box has 9 keypoints: index 0 is the centre, 1..8 are the corners of the unit cube
(coordinates +-0.5) with the signs of (x, y, z)::

    1 (-,-,-)  2 (-,-,+)  3 (-,+,-)  4 (-,+,+)  5 (+,-,-)  6 (+,-,+)  7 (+,+,-)  8 (+,+,+)

(index - 1 is a 3-bit number, x the high bit, z the low bit). A world box is
``keypoints = rotation @ (scale * UNIT_BOX_KEYPOINTS) + translation`` with ``rotation`` the
object-to-world rotation (3, 3), ``translation`` the centre (3,) in metres and ``scale`` the
FULL edge lengths (3,) in metres.

Every function accepts numpy arrays or torch tensors, batched over leading dimensions, and
returns the same kind (torch: same device; float dtypes kept, integers promoted to float64).
"""

from __future__ import annotations

import numpy as np
import torch

from .cameras import is_torch

#: (9, 3) keypoints of the unit box: the centre then the 8 corners (+-0.5), Objectron order.
UNIT_BOX_KEYPOINTS = np.array(
    [[0.0, 0.0, 0.0]]
    + [[(k >> 2 & 1) - 0.5, (k >> 1 & 1) - 0.5, (k & 1) - 0.5] for k in range(8)])
UNIT_BOX_KEYPOINTS.setflags(write=False)

#: (12, 2) keypoint indices (into the 9 keypoints) of the box edges: 4 along x, 4 along y,
#: 4 along z, in that order; each pair goes from the - end to the + end of its axis.
BOX_EDGES = np.array([[1, 5], [2, 6], [3, 7], [4, 8],
                      [1, 3], [5, 7], [2, 4], [6, 8],
                      [1, 2], [3, 4], [5, 6], [7, 8]])
BOX_EDGES.setflags(write=False)

#: (6, 4) keypoint indices of the faces, ordered -x, +x, -y, +y, -z, +z. Each face is wound
#: counter-clockwise seen from outside the box, so ``cross(p1 - p0, p2 - p1)`` is the outward
#: normal (right-hand rule). (OBJECTRON_FORMAT.md lists the top face as 3,7,8,4 and the front
#: as 2,4,8,6: the same faces wound the other way.)
BOX_FACES = np.array([[1, 2, 4, 3],   # -x
                      [5, 7, 8, 6],   # +x
                      [1, 5, 6, 2],   # -y
                      [3, 4, 8, 7],   # +y
                      [1, 3, 7, 5],   # -z
                      [2, 6, 8, 4]])  # +z
BOX_FACES.setflags(write=False)

def as_float_tensor(x, dtype=None):
    """``x`` as a torch tensor (numpy: zero-copy where possible); floats kept, others -> float64."""
    if is_torch(x):
        t = x
    else:
        a = np.asarray(x)
        if not (a.dtype in (np.float16, np.float32, np.float64) and a.dtype.isnative
                and a.flags.writeable):
            a = a.astype(np.float64)
        t = torch.from_numpy(a)
    if dtype is not None:
        return t.to(dtype)
    return t if t.is_floating_point() else t.to(torch.float64)


def restore_array_type(result, like, dtype=None):
    """Return torch ``result`` as the array type of ``like`` (numpy in -> numpy out).

    ``dtype``: the torch dtype to return (default: ``result``'s own dtype).
    """
    if dtype is not None:
        result = result.to(dtype)
    if is_torch(like):
        return result
    return result.detach().cpu().numpy()


def promoted_float_dtype(*xs):
    """The torch float dtype the inputs promote to (float64 for non-float inputs)."""
    dt = None
    for x in xs:
        t = x.dtype if is_torch(x) else as_float_tensor(x).dtype
        if not t.is_floating_point:
            t = torch.float64
        dt = t if dt is None else torch.promote_types(dt, t)
    return dt


def corners8(corners):
    """(..., 8|9, 3) -> (..., 8, 3): drop the centre keypoint if present."""
    n = corners.shape[-2]
    if n == 9:
        return corners[..., 1:, :]
    if n == 8:
        return corners
    raise ValueError(f"box corners must have shape (..., 8, 3) or (..., 9, 3), got "
                     f"{tuple(corners.shape)}")


def corners_from_box(rotation, translation, scale):
    """Keypoints of oriented boxes.

    Args:
        rotation: (..., 3, 3) object-to-world rotations.
        translation: (..., 3) box centres, metres.
        scale: (..., 3) FULL edge lengths along the box's local x, y, z, metres.

    Returns:
        (..., 9, 3) keypoints (centre first, then the 8 corners in Objectron order), metres;
        torch if any input is torch, else numpy.
    """
    like = next((x for x in (rotation, translation, scale) if is_torch(x)), rotation)
    dtype = promoted_float_dtype(rotation, translation, scale)
    device = like.device if is_torch(like) else torch.device("cpu")
    r = as_float_tensor(rotation, dtype).to(device)
    t = as_float_tensor(translation, dtype).to(device)
    s = as_float_tensor(scale, dtype).to(device)
    unit = torch.tensor(UNIT_BOX_KEYPOINTS, dtype=dtype, device=r.device)
    local = s[..., None, :] * unit                               # (..., 9, 3)
    world = local @ r.transpose(-1, -2) + t[..., None, :]        # (..., 9, 3)
    return restore_array_type(world, like)


def box_from_corners(corners):
    """Nearest true box to a set of 8 corners (Objectron order).

    The centre is the mean of the 8 corners; the rotation is the orthonormal Procrustes fit
    of the centred corners against the unit box pattern (polar factor of
    ``sum_k (p_k - c) u_k^T`` by SVD, det forced to +1); each size is the mean length of the 4
    edges along that local axis. Exact (to rounding) on true boxes; on degenerate input it
    never returns NaN (all corners equal -> zero scale and some rotation).

    Args:
        corners: (..., 8, 3) or (..., 9, 3) keypoints, metres (with 9, index 0 is ignored).

    Returns:
        ``(rotation (..., 3, 3), translation (..., 3), scale (..., 3))``, the array type and
        float dtype of the input (computed in float64).
    """
    in_dtype = promoted_float_dtype(corners)
    p = corners8(as_float_tensor(corners, torch.float64))
    centre = p.mean(dim=-2)
    q = p - centre[..., None, :]
    unit = torch.tensor(UNIT_BOX_KEYPOINTS[1:], dtype=p.dtype, device=p.device)
    m = q.transpose(-1, -2) @ unit                               # (..., 3, 3)
    if m.numel() == 0:
        rot = torch.zeros_like(m)
    else:
        w, _, vh = torch.linalg.svd(m)
        d = torch.linalg.det(w @ vh)
        fix = torch.ones(m.shape[:-1], dtype=p.dtype, device=p.device)
        fix[..., 2] = torch.where(d < 0, -1.0, 1.0).to(p.dtype)
        rot = (w * fix[..., None, :]) @ vh
    edges = torch.tensor(BOX_EDGES - 1, device=p.device)      # indices into the 8 corners
    lengths = torch.linalg.vector_norm(p[..., edges[:, 1], :] - p[..., edges[:, 0], :], dim=-1)
    scale = lengths.reshape(*lengths.shape[:-1], 3, 4).mean(dim=-1)
    return (restore_array_type(rot, corners, in_dtype),
            restore_array_type(centre, corners, in_dtype),
            restore_array_type(scale, corners, in_dtype))


def fit_box_corners(corners):
    """Keypoints (..., 9, 3) of the nearest true box to ``corners`` (..., 8|9, 3).

    See :func:`box_from_corners`; the centre keypoint is recomputed (mean of the corners).
    """
    return corners_from_box(*box_from_corners(corners))


def box_axes(corners):
    """Centre, orthonormal axes and half sizes of (true) boxes given by their corners.

    The half-edge vector along local axis i is ``e_i = sum_k sign_ki p_k / 8``; the axes are
    Gram-Schmidt orthonormalised (x, then y, then z = x cross y) so the result is an exact
    right-handed box even for rounded input.

    Args:
        corners: torch (..., 8, 3) corners in Objectron order, metres.

    Returns:
        centre (..., 3), axes (..., 3, 3) with ``axes[..., i, :]`` the unit local axis i, and
        half sizes (..., 3) >= 0 (half the full edge lengths), metres.
    """
    nd = corners.dim()
    centre, axes, half = box_axes_batch_last(corners.permute(nd - 2, nd - 1, *range(nd - 2)))
    return (centre.permute(*range(1, nd - 1), 0), axes.permute(*range(2, nd), 0, 1),
            half.permute(*range(1, nd - 1), 0))


def corners_from_axes(centre, axes, half):
    """Inverse of :func:`box_axes`: centre (..., 3), axes (..., 3, 3) (``axes[..., i, :]`` the
    unit local axis i) and half sizes (..., 3) -> corners (..., 8, 3), Objectron order, in the
    units of ``centre`` and ``half``; differentiable (torch in, torch out)."""
    return corners_from_box(axes.transpose(-1, -2), centre, 2.0 * half)[..., 1:, :]


def box_axes_batch_last(c):
    """:func:`box_axes` with the batch dimensions last: corners (8, 3, ...) -> centre (3, ...),
    axes (3, 3, ...) (``axes[i]`` = local axis i) and half sizes (3, ...)."""
    centre = c.mean(dim=0)
    g = c.reshape(2, 2, 2, *c.shape[1:])                       # corner k = (x bit, y bit, z bit)
    ex = (g[1].sum((0, 1)) - g[0].sum((0, 1))) / 8.0
    ey = (g[:, 1].sum((0, 1)) - g[:, 0].sum((0, 1))) / 8.0
    ez = (g[:, :, 1].sum((0, 1)) - g[:, :, 0].sum((0, 1))) / 8.0
    tiny = torch.finfo(c.dtype).tiny
    hx = (ex * ex).sum(0).sqrt()
    ux = ex / hx.clamp_min(tiny)
    ey = ey - (ey * ux).sum(0) * ux
    hy = (ey * ey).sum(0).sqrt()
    uy = ey / hy.clamp_min(tiny)
    uz = torch.linalg.cross(ux, uy, dim=0)
    hz = (ez * uz).sum(0).abs()
    return centre, torch.stack([ux, uy, uz]), torch.stack([hx, hy, hz])


def box_volume(corners):
    """Volume of true boxes given as corners (..., 8|9, 3) in metres -> (...) cubic metres.

    Returns the input's array type and float dtype (computed in float64).
    """
    in_dtype = promoted_float_dtype(corners)
    p = corners8(as_float_tensor(corners, torch.float64))
    _, _, half = box_axes(p)
    return restore_array_type(8.0 * half.prod(dim=-1), corners, in_dtype)
