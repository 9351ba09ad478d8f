"""Exact volume IoU of oriented 3D boxes.

Method. The intersection P of two convex boxes A and B is a convex polytope whose boundary is
made of the faces of A clipped by the 6 half-spaces of B and the faces of B clipped by the 6
half-spaces of A. Each face is clipped in its own 2D frame (face centre, two unit
in-plane axes) with a vectorised Sutherland-Hodgman pass per half-space (fixed-size vertex
buffers padded with repeated vertices, no Python loop per pair), and the volume follows from the
divergence theorem, ``V = 1/3 sum_f d_f area_f``, with ``d_f`` the signed distance of face
f's plane from the origin along its outward normal. The origin is the (-,-,-) corner of the
smaller box A (so the large world coordinates cancel first, and A's three faces through it
contribute nothing and are not clipped).

Robustness:

- a vertex within ``tol`` (1e-10 of the boxes' size, plus rounding of the world
  coordinates) of a clipping plane counts as on it: it is kept and no crossing is made next
  to it, so a face lying in a plane of the other box is kept whole, never split by noise;
- a face of B lying in a face plane of A with the same outward normal (identical boxes,
  flush faces) is dropped: A's clipped face already covers that patch, so it is not
  counted twice; opposite normals (touching boxes) cancel exactly;
- boxes that only touch give 0 (up to rounding, ~1e-16), a gap of any size above ``tol``
  gives exactly 0 (no leak), degenerate boxes (an edge of zero length, or under 1e-12 of the
  longest) give 0, the IoU is clamped to [0, 1];
- everything is computed in float64 and returned in the input's float dtype and array type.

The inputs are taken to be true boxes (fit predictions with
:func:`~nerflocbench.geometry.boxes.box_from_corners` first); their axes are re-orthonormalised
so that rounded input still describes one consistent box.

Threads (issue 28): every public function here runs under the toolkit's thread policy
(:func:`nerflocbench.threads.one_thread_kernels`: one torch intra-op thread and one BLAS thread
for the call, whatever torch was set to, restored after), because torch's spin-waiting OpenMP
threads made the batched IoU several times slower as soon as another process held one of the
CPUs. The chunks of ``chunk`` pairs go to ``threads`` Python threads instead
(:func:`nerflocbench.threads.kernel_threads`: the ``threads`` argument, else the count a
command applied, ``OMP_NUM_THREADS`` or the toolkit's default; each chunk computed by one
thread), so the results are the same bit for bit whatever the count.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from .boxes import (BOX_FACES, as_float_tensor, box_axes, box_axes_batch_last, box_volume,
                    corners8, promoted_float_dtype, restore_array_type)
from ..threads import kernel, kernel_threads, map_threads
from .cameras import is_torch

__all__ = ["intersection_volume_3d", "iou_3d", "iou_3d_matrix", "symmetric_iou_3d",
           "upright_labelling", "box_volume", "reference_iou_3d"]

#: Pairs per chunk of the vectorised computation (bounds memory: a few kB per pair).
CHUNK_PAIRS = 1024

_REL_TOL = 1e-10          # snapping distance, relative to the sum of the 6 half sizes
_WORLD_TOL = 1e-15        # plus this much of the largest world coordinate (rounding of input)
_DEGENERATE = 1e-12       # shortest edge under this fraction of the longest: degenerate (IoU 0)

# Faces (and planes) in the order -x, +x, -y, +y, -z, +z (as boxes.BOX_FACES): local axis,
# sign of the outward normal, and the in-plane axes (U, V) with U x V = outward normal.
_FACE_AXIS = [0, 0, 1, 1, 2, 2]
_FACE_SIGN = [-1.0, 1.0, -1.0, 1.0, -1.0, 1.0]
_FACE_U = [2, 1, 0, 2, 1, 0]
_FACE_V = [1, 2, 2, 0, 0, 1]


# Faces clipped: A is always the smaller box and the origin of the divergence sum is A's
# (-,-,-) corner, so A's -x, -y, -z faces pass through the origin and add nothing: only A's
# +x, +y, +z faces and B's 6 faces are clipped (9 rows).
_A_FACES = [1, 3, 5]
_ROWS = 3 + 6


def _line_tables():
    """Index and sign tables that turn per-pair quantities into the 9 x 6 clipping lines.

    Per pair the feature vector X (24,) is [R (9, row-major, R_ij = a_i . b_j with a_i, b_j
    the unit axes of A and B), dA (3, a_i . (cB - cA)), dB (3, b_j . (cB - cA)), hA (3),
    hB (3), w (3, b_j . (cB - o) = dB_j + sum_i hA_i R_ij with o = A's (-,-,-) corner)].
    Rows 0..2 are A's +x, +y, +z faces clipped by the planes of B, rows 3..8 the faces of B
    clipped by the planes of A; columns are the 6 planes. For a face with centre f and unit
    in-plane axes U, V, the plane n . x <= off becomes ``beta u + gamma v - c <= 0`` with
    beta = n . U, gamma = n . V and c = off - n . f (see _intersection_active). The face's
    offset from the origin o is n_f . (f - o) = o1s X[o1] + o2s X[o2].
    """
    R = lambda i, j: 3 * i + j                                          # noqa: E731
    DA, DB, HA, HB, W = 9, 12, 15, 18, 21
    t = {k: np.zeros((_ROWS, 6), dtype=np.int64) for k in ("b", "g", "c1", "c2", "c3", "c4")}
    sg = {k: np.zeros((_ROWS, 6)) for k in ("b", "g", "c1", "c4", "same")}
    hu, hv, o1, o2 = (np.zeros(_ROWS, dtype=np.int64) for _ in range(4))
    o1s, o2s = np.zeros(_ROWS), np.zeros(_ROWS)
    for row, f in enumerate(_A_FACES):
        # A's face f (axis i, sign sf = +1) against plane g of B (axis j, sign sp): n = sp b_j
        i, sf, fu, fv = _FACE_AXIS[f], _FACE_SIGN[f], _FACE_U[f], _FACE_V[f]
        hu[row], hv[row], o1[row], o1s[row] = HA + fu, HA + fv, HA + i, 2.0   # offset 2 hA_i
        for g in range(6):
            j, sp = _FACE_AXIS[g], _FACE_SIGN[g]
            t["b"][row, g], sg["b"][row, g] = R(fu, j), sp
            t["g"][row, g], sg["g"][row, g] = R(fv, j), sp
            t["c1"][row, g], sg["c1"][row, g] = DB + j, sp
            t["c2"][row, g] = HB + j
            t["c3"][row, g], t["c4"][row, g], sg["c4"][row, g] = HA + i, R(i, j), sp * sf
    for f in range(6):
        # B's face f (axis i, sign sf) against plane g of A (axis j, sign sp): n = sp a_j
        row = 3 + f
        i, sf, fu, fv = _FACE_AXIS[f], _FACE_SIGN[f], _FACE_U[f], _FACE_V[f]
        hu[row], hv[row] = HB + fu, HB + fv
        o1[row], o1s[row], o2[row], o2s[row] = HB + i, 1.0, W + i, sf   # hB_i + sf w_i
        for g in range(6):
            j, sp = _FACE_AXIS[g], _FACE_SIGN[g]
            t["b"][row, g], sg["b"][row, g] = R(j, fu), sp
            t["g"][row, g], sg["g"][row, g] = R(j, fv), sp
            t["c1"][row, g], sg["c1"][row, g] = DA + j, -sp
            t["c2"][row, g] = HA + j
            t["c3"][row, g], t["c4"][row, g], sg["c4"][row, g] = HB + i, R(j, i), sp * sf
            sg["same"][row, g] = sp * sf
    return t, sg, (hu, hv, o1, o2), (o1s, o2s)


_TABLES = _line_tables()


def _tables(device, dtype):
    t, sg, faces, (o1s, o2s) = _TABLES
    idx = {k: torch.tensor(v.reshape(-1), device=device) for k, v in t.items()}
    sgn = {k: torch.tensor(v.reshape(_ROWS, 6, 1), device=device, dtype=dtype)
           for k, v in sg.items()}
    face = [torch.tensor(v, device=device) for v in faces]
    scale = [torch.tensor(v[:, None], device=device, dtype=dtype) for v in (o1s, o2s)]
    return idx, sgn, face, scale


# The vectorised code below keeps the batch (pairs, polygons) as the LAST, contiguous
# dimension ("structure of arrays"): every elementwise op then runs over long contiguous rows.


def _ranks(keep):
    """Inclusive running count over dim 0 of a (R, Q) float 0/1 tensor, as a small matrix
    product (far faster on CPU than ``torch.cumsum`` over dim 0)."""
    r = keep.shape[0]
    return torch.ones(r, r, dtype=keep.dtype, device=keep.device).tril_() @ keep


def _clip(poly, a, b, c, tol):
    """One Sutherland-Hodgman step on Q convex polygons in 2D (batch last).

    A polygon is a closed sequence of K slots that may repeat a vertex (zero-length edges
    change neither the area nor later clipping), so no vertex counts are kept: clipping a
    convex K-slot sequence by a half-plane keeps at most K + 1 candidates (the inside slots,
    at most K - 1 of them when the line crosses, plus at most 2 crossings), and the unused
    output slots repeat the first output vertex.

    Args:
        poly: (K, 2, Q) vertices (u, v), counter-clockwise.
        a, b, c: (Q,) the half-plane ``a u + b v - c <= 0`` ((a, b) a unit normal).
        tol: (Q,) a vertex within ``tol`` of the line counts as on it: it is kept and no
            crossing is made next to it.

    Returns:
        (K + 1, 2, Q) clipped polygons.
    """
    k, _, q = poly.shape
    s = torch.addcmul(poly[:, 0] * a - c, poly[:, 1], b)              # (K, Q) signed distance
    out_ = s > tol
    in_ = s < -tol
    cross = (out_ & torch.roll(in_, -1, 0)) | (in_ & torch.roll(out_, -1, 0))
    t = s / (s - torch.roll(s, -1, 0))       # only used where cross (then in (0, 1))
    point = torch.addcmul(poly, t[:, None], torch.roll(poly, -1, 0) - poly)
    cand = torch.stack([poly, point], 1).reshape(2 * k, 2, q)
    keep = torch.stack([~out_, cross], 1).reshape(2 * k, q).to(poly.dtype)
    kout = k + 1
    # Output slot of each kept candidate (its rank - 1); the others go to the dump slot kout.
    rank = _ranks(keep)
    index = torch.addcmul(torch.full_like(rank, kout), keep, rank - 1 - kout)
    index = index.clamp_max_(kout).long()[:, None, :].expand(2 * k, 2, q)
    out = poly.new_zeros(kout + 1, 2, q).scatter_(0, index, cand)[:kout]
    pad = torch.arange(kout, device=poly.device, dtype=poly.dtype)[:, None] >= rank[-1]
    return torch.addcmul(out, pad.to(poly.dtype)[:, None], out[:1] - out)


def _polygon_area(poly):
    """Signed area (Q,) of polygons (K, 2, Q) padded with copies of vertex 0 (shoelace)."""
    u, v = poly[:, 0], poly[:, 1]
    return 0.5 * (u * torch.roll(v, -1, 0) - torch.roll(u, -1, 0) * v).sum(dim=0)


def _intersection_active(x, tol):
    """Exact intersection volume (P,) of P pairs of boxes, A the smaller, float64.

    Args:
        x: (24, P) per-pair features (see :func:`_line_tables`), metres.
        tol: (P,) snapping distance in metres.
    """
    p = x.shape[1]
    idx, sgn, (hu_i, hv_i, o1_i, o2_i), (o1s, o2s) = _tables(x.device, x.dtype)
    rows_of = lambda key: x.index_select(0, idx[key]).view(_ROWS, 6, p)  # noqa: E731
    beta = rows_of("b") * sgn["b"]                                      # (9, 6, P)
    gamma = rows_of("g") * sgn["g"]
    rij = rows_of("c4")
    cc = rows_of("c1") * sgn["c1"] + rows_of("c2") - rows_of("c3") * rij * sgn["c4"]
    hu, hv = x.index_select(0, hu_i), x.index_select(0, hv_i)           # (9, P)
    # Offsets of the face planes from the origin (A's (-,-,-) corner).
    offset = o1s * x.index_select(0, o1_i) + o2s * x.index_select(0, o2_i)
    # A face of B lying in a face plane of A with the same outward normal is already covered
    # by A's clipped face: drop it (otherwise identical / flush boxes count that patch twice).
    reach = hu[:, None] * beta.abs() + hv[:, None] * gamma.abs()       # (9, 6, P)
    flush = (cc[3:].abs() + reach[3:] <= tol) & (rij[3:] * sgn["same"][3:] > 0)
    # Classify each (face, plane) on the face's rectangle: a plane with every corner outside
    # empties the face; one with every corner inside leaves it (and any part of it) alone.
    # Only the planes that cut a face are clipped, faces with the most cuts first, so each
    # step works on a shrinking prefix of the polygons.
    empty = ((-reach - cc) > tol).any(dim=1)                            # (9, P)
    empty[3:] |= flush.any(dim=1)
    cut = ((reach - cc) > tol) & ~empty[:, None]
    qn = _ROWS * p
    hu, hv, empty = hu.reshape(qn), hv.reshape(qn), empty.reshape(qn)
    cut = cut.transpose(0, 1).reshape(6, qn)
    ncut = cut.sum(dim=0)
    area = torch.where(empty, torch.zeros_like(hu), 4.0 * hu * hv)
    # Faces with 6, 5, ..., 1 cuts, in that order (a counting sort: cheaper than torch.sort).
    groups = [torch.nonzero(ncut == n).flatten() for n in range(6, 0, -1)]
    rows = torch.cat(groups)
    if rows.numel():
        sizes = [g.numel() for g in groups]
        # Cutting planes of each face first: plane g goes to slot (number of cuts up to g) - 1.
        cut_r = cut.index_select(1, rows).to(x.dtype)
        slot = torch.addcmul(torch.full_like(cut_r, 6.0), cut_r, _ranks(cut_r) - 7.0).long()

        def pick(y):
            out = y.new_zeros(7, rows.numel())
            return out.scatter_(0, slot, y.transpose(0, 1).reshape(6, qn).index_select(1, rows))[:6]

        beta, gamma, cc = pick(beta), pick(gamma), pick(cc)
        hu_r, hv_r = hu.index_select(0, rows), hv.index_select(0, rows)
        tol_r = tol.expand(_ROWS, p).reshape(qn).index_select(0, rows)
        poly = torch.stack([torch.stack([-hu_r, -hv_r]), torch.stack([hu_r, -hv_r]),
                            torch.stack([hu_r, hv_r]), torch.stack([-hu_r, hv_r])])  # (4, 2, Q)
        # live[g] = number of rows with more than g cuts (a prefix, rows sorted by ncut).
        live = [sum(sizes[:6 - g]) for g in range(6)]
        clipped = torch.empty_like(hu_r)
        for g in range(6):
            n_g = live[g]
            poly = _clip(poly[..., :n_g], beta[g, :n_g], gamma[g, :n_g], cc[g, :n_g],
                         tol_r[:n_g])
            n_next = live[g + 1] if g < 5 else 0
            if n_next < n_g:
                clipped[n_next:n_g] = _polygon_area(poly[..., n_next:])
            if n_next == 0:
                break
            poly = poly[..., :n_next]
        area.index_copy_(0, rows, clipped)
    return (offset * area.view(_ROWS, p)).sum(dim=0) / 3.0


def _pair_volumes(a8, b8):
    """Intersection volumes and box volumes of pairs (P, 8, 3) float64 -> three (P,) arrays."""
    ta, tb = a8.permute(1, 2, 0).contiguous(), b8.permute(1, 2, 0).contiguous()
    ca, axa, ha = box_axes_batch_last(ta)
    cb, axb, hb = box_axes_batch_last(tb)
    vol_a, vol_b = 8.0 * ha.prod(0), 8.0 * hb.prod(0)
    inter = torch.zeros_like(vol_a)
    degenerate = ((ha.amin(0) <= _DEGENERATE * ha.amax(0)) |
                  (hb.amin(0) <= _DEGENERATE * hb.amax(0)))
    # Circumscribed spheres apart (or non-finite input): nothing to clip.
    d = cb - ca
    reach = (ha * ha).sum(0).sqrt() + (hb * hb).sum(0).sqrt()
    near = (d * d).sum(0).sqrt() <= reach * (1 + 1e-9)
    active = torch.nonzero(near & ~degenerate).flatten()
    if active.numel():
        axa_, axb_ = axa.index_select(2, active), axb.index_select(2, active)
        d_, ha_, hb_ = (y.index_select(1, active) for y in (d, ha, hb))
        va_, vb_ = vol_a.index_select(0, active), vol_b.index_select(0, active)
        # The intersection is symmetric: make A the smaller box of each pair.
        swap = vb_ < va_
        axa_, axb_ = torch.where(swap, axb_, axa_), torch.where(swap, axa_, axb_)
        ha_, hb_ = torch.where(swap, hb_, ha_), torch.where(swap, ha_, hb_)
        d_ = torch.where(swap, -d_, d_)
        rot = (axa_[:, None] * axb_[None, :]).sum(2)                    # R_ij = a_i . b_j
        d_b = (axb_ * d_).sum(1)
        w = d_b + (ha_[:, None] * rot).sum(0)                           # b_j . (cB - corner)
        x = torch.cat([rot.reshape(9, -1), (axa_ * d_).sum(1), d_b, ha_, hb_, w])
        world = torch.maximum(ta.abs().amax((0, 1)), tb.abs().amax((0, 1))).index_select(0, active)
        tol = _REL_TOL * (ha_.sum(0) + hb_.sum(0)) + _WORLD_TOL * world
        v = _intersection_active(x, tol)
        inter.index_copy_(0, active, torch.minimum(v.clamp_min(0.0), torch.minimum(va_, vb_)))
    bad = ~(torch.isfinite(a8).all((-1, -2)) & torch.isfinite(b8).all((-1, -2)))
    nan = torch.full_like(inter, float("nan"))
    return torch.where(bad, nan, inter), vol_a, vol_b


def _convert_pair(a, b):
    """Two corner sets as float64 torch tensors (..., 8, 3) on one device, the input array
    type to return and the float dtype to return."""
    like = b if is_torch(b) and not is_torch(a) else a
    out_dtype = promoted_float_dtype(a, b)
    device = next((x.device for x in (a, b) if is_torch(x)), torch.device("cpu"))
    ta = corners8(as_float_tensor(a, torch.float64).to(device))
    tb = corners8(as_float_tensor(b, torch.float64).to(device))
    if ta.shape[-1] != 3 or tb.shape[-1] != 3:
        raise ValueError(f"box corners must end in (8|9, 3), got {tuple(ta.shape)} and "
                         f"{tuple(tb.shape)}")
    return ta, tb, like, out_dtype


def _broadcast_pairs(a, b):
    """:func:`_convert_pair`, the tensors as views (*batch, 8, 3) broadcast to their common
    batch shape (not copied): (ta, tb, batch, like, out_dtype)."""
    ta, tb, like, out_dtype = _convert_pair(a, b)
    batch = torch.broadcast_shapes(ta.shape[:-2], tb.shape[:-2])
    return ta.expand(*batch, 8, 3), tb.expand(*batch, 8, 3), batch, like, out_dtype


def _pair_blocks(ta, tb, chunk):
    """Contiguous (P_i, 8, 3) blocks of the broadcast views (*batch, 8, 3), in flat order, each
    about ``chunk`` pairs (whole rows of the first batch dim), so a broadcast (N, M) batch is
    never materialised at once."""
    batch = ta.shape[:-2]
    if len(batch) == 0:
        yield ta.reshape(1, 8, 3), tb.reshape(1, 8, 3)
        return
    rest = math.prod(batch[1:])
    rows = max(1, chunk // max(rest, 1))
    for i in range(0, batch[0], rows):
        yield ta[i:i + rows].reshape(-1, 8, 3), tb[i:i + rows].reshape(-1, 8, 3)


def _chunked(ta, tb, chunk, threads=1):
    """(inter, vol_a, vol_b), flat (P,), over the broadcast pairs of ``ta``, ``tb``
    (*batch, 8, 3), computed ``chunk`` pairs at a time, the chunks spread over ``threads``
    Python threads (the same chunks, so the same values, for any count)."""
    blocks = ((xa[i:i + chunk], xb[i:i + chunk]) for xa, xb in _pair_blocks(ta, tb, chunk)
              for i in range(0, xa.shape[0], chunk))
    parts = list(map_threads(lambda ab: _pair_volumes(*ab), blocks, threads))
    if not parts:
        empty = ta.new_zeros(0)
        return empty, empty, empty
    return tuple(torch.cat(x) for x in zip(*parts))


def _iou_from_volumes(inter, vol_a, vol_b):
    """IoU (P,) in [0, 1] from intersection and box volumes (P,); NaN stays NaN."""
    union = vol_a + vol_b - inter
    ok = union > 0
    iou = torch.where(ok, inter / torch.where(ok, union, torch.ones_like(union)),
                      torch.zeros_like(union)).clamp(0.0, 1.0)
    return torch.where(torch.isnan(inter), inter, iou)


@kernel
def intersection_volume_3d(a, b, chunk: int = CHUNK_PAIRS, threads: int | None = None):
    """Exact volume of the intersection of oriented boxes, elementwise.

    Args:
        a, b: box corners (..., 8|9, 3) in Objectron order, metres (with 9 keypoints the
            centre, index 0, is dropped); leading dimensions broadcast.
        chunk: pairs computed at a time (bounds memory: a few kB per pair).
        threads: Python threads the chunks are spread over (None: the thread policy, see
            the module's docstring); the result does not depend on it.

    Returns:
        (broadcast leading dims) intersection volumes in cubic metres (0 for disjoint,
        touching or degenerate boxes; NaN where an input is not finite), torch if either
        input is torch, else numpy, in the inputs' float dtype.
    """
    ta, tb, batch, like, out_dtype = _broadcast_pairs(a, b)
    inter, _, _ = _chunked(ta, tb, chunk, kernel_threads(threads))
    return restore_array_type(inter.reshape(batch), like, out_dtype)


@kernel
def iou_3d(a, b, chunk: int = CHUNK_PAIRS, threads: int | None = None):
    """Exact volume IoU of oriented boxes, elementwise over broadcast leading dimensions.

    Args:
        a, b: box corners (..., 8|9, 3) in Objectron order, metres (with 9 keypoints the
            centre, index 0, is dropped); taken to be true boxes.
        chunk: pairs computed at a time (bounds memory: a few kB per pair).
        threads: Python threads the chunks are spread over (None: the thread policy, see
            the module's docstring); the result does not depend on it.

    Returns:
        (broadcast leading dims) IoU in [0, 1]: 0 for disjoint, touching or degenerate
        (zero-volume) boxes, NaN where an input is not finite; torch if either input is
        torch, else numpy; the inputs' float dtype (computed in float64).
    """
    ta, tb, batch, like, out_dtype = _broadcast_pairs(a, b)
    iou = _iou_from_volumes(*_chunked(ta, tb, chunk, kernel_threads(threads)))
    return restore_array_type(iou.reshape(batch), like, out_dtype)


@kernel
def iou_3d_matrix(a, b, chunk: int = CHUNK_PAIRS, threads: int | None = None):
    """IoU of every box of ``a`` (N, 8|9, 3) with every box of ``b`` (M, 8|9, 3) -> (N, M).

    Only the pairs whose circumscribed spheres meet are clipped (the test is done on the
    N x M centre distances first), so sparse scenes cost little. Same conventions (and
    ``threads``) as :func:`iou_3d`.
    """
    if a.shape[-1:] != (3,) or b.shape[-1:] != (3,) or len(a.shape) != 3 or len(b.shape) != 3:
        raise ValueError(f"iou_3d_matrix takes (N, 8|9, 3) and (M, 8|9, 3), got "
                         f"{tuple(a.shape)} and {tuple(b.shape)}")
    ta, tb, like, out_dtype = _convert_pair(a, b)
    ca, _, ha = box_axes(ta)
    cb, _, hb = box_axes(tb)
    ra, rb = torch.linalg.vector_norm(ha, dim=-1), torch.linalg.vector_norm(hb, dim=-1)
    near = torch.cdist(ca, cb) <= (ra[:, None] + rb[None, :]) * (1 + 1e-6)   # (N, M)
    i, j = torch.nonzero(near, as_tuple=True)
    out = ta.new_zeros(near.shape)
    if i.numel():
        out[i, j] = _iou_from_volumes(*_chunked(ta[i], tb[j], chunk, kernel_threads(threads)))
    bad_a = ~torch.isfinite(ta).all(dim=(1, 2))
    bad_b = ~torch.isfinite(tb).all(dim=(1, 2))
    out[bad_a[:, None] | bad_b[None, :]] = float("nan")
    return restore_array_type(out, like, out_dtype)


#: The fixed direction that picks a box's canonical x among its two axes across the symmetry
#: axis (any fixed direction works; a generic one makes exact ties unlikely).
_SECOND_AXIS = (3.0 / math.sqrt(83.0), 5.0 / math.sqrt(83.0), 7.0 / math.sqrt(83.0))
_BITS = (4, 2, 1)          # corner index = 4 [x +] + 2 [y +] + [z +] (Objectron order)


def _edge_vectors(c):
    """(P, 3, 3) sums of the 4 edges along each labelled axis of boxes (P, 8, 3), Objectron
    order: row i points from the corners with sign - to those with sign + along axis i."""
    g = c.reshape(c.shape[0], 2, 2, 2, 3)
    return torch.stack([g[:, 1].sum((1, 2)) - g[:, 0].sum((1, 2)),
                        g[:, :, 1].sum((1, 2)) - g[:, :, 0].sum((1, 2)),
                        g[:, :, :, 1].sum((1, 2)) - g[:, :, :, 0].sum((1, 2))], 1)


def upright_labelling(corners, ref):
    """The same corners in the one labelling whose +y is the box's axis closest to ``ref``.

    Of a box's three edge directions, the one with the largest ``|cos|`` to ``ref`` becomes
    +y (pointing along ``ref``); of the other two, the signed direction closest to a fixed
    generic direction becomes +x; +z makes the frame right-handed. Every labelling of the same
    8 corners (a permutation mapping the box onto itself and keeping Objectron order) gives
    the same array, bit for bit (up to exact ties of those cosines), because only the order of
    the given corners changes.

    Args:
        corners: torch (P, 8, 3) corners in Objectron order, metres.
        ref: torch (P, 3) directions (any length).

    Returns:
        torch (P, 8, 3), the corners of ``corners`` reordered.
    """
    p = corners.shape[0]
    e = _edge_vectors(corners)
    u = e / torch.linalg.vector_norm(e, dim=-1, keepdim=True).clamp_min(
        torch.finfo(e.dtype).tiny)
    rows = torch.arange(p, device=corners.device)
    cos_up = (u @ ref[:, :, None])[..., 0]                               # (P, 3)
    jy = cos_up.abs().argmax(dim=1)
    cos_x = u @ torch.tensor(_SECOND_AXIS, dtype=u.dtype, device=u.device)  # (P, 3)
    jx = cos_x.abs().masked_fill(torch.nn.functional.one_hot(jy, 3).bool(), -1.0).argmax(dim=1)
    jz = 3 - jx - jy
    sign = lambda x: torch.where(x < 0, -1.0, 1.0).to(u.dtype)           # noqa: E731
    sy, sx = sign(cos_up[rows, jy]), sign(cos_x[rows, jx])
    xy = torch.linalg.cross(sx[:, None] * u[rows, jx], sy[:, None] * u[rows, jy], dim=-1)
    sz = sign((xy * u[rows, jz]).sum(-1))
    # Canonical corner k has signs sig[k] (x, y, z); it is the given corner whose sign along
    # the given axis j[i] is s[i] * sig[k, i].
    bits = torch.tensor(_BITS, device=corners.device)
    sig = ((torch.arange(8, device=corners.device)[:, None] // bits) % 2) * 2 - 1  # (8, 3)
    j = torch.stack([jx, jy, jz], 1)                                      # (P, 3)
    s = torch.stack([sx, sy, sz], 1)
    given = torch.zeros(p, 8, 3, dtype=u.dtype, device=u.device)
    given.scatter_(2, j[:, None, :].expand(p, 8, 3), s[:, None, :] * sig.to(u.dtype))
    index = ((given > 0).long() * bits).sum(-1)                           # (P, 8)
    return corners.gather(1, index[:, :, None].expand(p, 8, 3))


@kernel
def symmetric_iou_3d(pred, gt, num_angles: int = 100, chunk: int = CHUNK_PAIRS, up=None,
                     threads: int | None = None):
    """Best IoU over turns of the prediction about its upright axis (symmetric classes).

    A cup or a bottle looks the same turned about its vertical axis, so its yaw is not
    scored. The symmetry axis is the capture's up: the reference direction is ``up`` where
    given (the view's up vector, e.g. a shard's ``views/up``, in the boxes' frame), else the
    ground-truth box's labelled +y (the dataset labels gt boxes with +y up: Objectron's are
    gravity aligned). The prediction turns about the line through its centre along ITS OWN
    axis closest to that direction (largest ``|cos|``), by ``2 pi k / num_angles``,
    k = 0 .. num_angles - 1, and the best IoU is kept. Both boxes are first put in one
    labelling (:func:`upright_labelling`, the axis closest to the reference as +y), so the
    result does not depend on how the prediction's corners are labelled: any relabelling of
    the same 8 corners (axis swaps and sign flips that keep a right-handed box in Objectron
    order) gives the same IoU, bit for bit (up to exact ties). Without ``up``, relabelling the
    ground truth changes its +y and so the axis: the gt's labels are the reference.

    The turns include k = 0 (the prediction itself), so the result is never below
    :func:`iou_3d` up to rounding, and the angle set is its own mirror (k and
    num_angles - k), so the sign of the axis does not matter.

    Args:
        pred, gt: box corners (..., 8|9, 3) in Objectron order, metres; leading dims broadcast.
        num_angles: number of evenly spaced angles in [0, 2 pi).
        up: optional (..., 3) up directions (any length), broadcast with the boxes' leading
            dims; a row that is not finite falls back to the gt's +y.
        threads: as :func:`iou_3d` (the result does not depend on it).

    Returns:
        (broadcast leading dims) best IoU in [0, 1], the array type and float dtype of the
        inputs.
    """
    if num_angles < 1:
        raise ValueError(f"num_angles must be >= 1, got {num_angles}")
    n_threads = kernel_threads(threads)
    tp, tg, batch, like, out_dtype = _broadcast_pairs(pred, gt)
    tp, tg = tp.reshape(-1, 8, 3), tg.reshape(-1, 8, 3)
    if up is not None:
        tu = as_float_tensor(up, torch.float64).to(tp.device)
        if tu.shape[-1:] != (3,):
            raise ValueError(f"up must end in 3, got {tuple(tu.shape)}")
        tu = tu.expand(*batch, 3).reshape(-1, 3)
    theta = torch.arange(num_angles, dtype=tp.dtype, device=tp.device) * (2 * math.pi / num_angles)
    cos, sin = torch.cos(theta)[None, :, None, None], torch.sin(theta)[None, :, None, None]
    eye = torch.eye(3, dtype=tp.dtype, device=tp.device)
    best = []
    step = max(1, 65536 // num_angles)                  # bounds the (pairs, angles) batch
    for i in range(0, tp.shape[0], step):
        pb, gb = tp[i:i + step], tg[i:i + step]
        ref = _edge_vectors(gb)[:, 1]                                   # gt's labelled +y
        if up is not None:
            ub = tu[i:i + step]
            ref = torch.where(torch.isfinite(ub).all(-1, keepdim=True), ub, ref)
        pb, gb = upright_labelling(pb, ref), upright_labelling(gb, ref)
        centre, axes, _ = box_axes(pb)
        axis = axes[:, 1, :]                                            # (P, 3) upright axis
        x, y, z = axis.unbind(-1)
        zero = torch.zeros_like(x)
        cross = torch.stack([torch.stack([zero, -z, y], -1), torch.stack([z, zero, -x], -1),
                             torch.stack([-y, x, zero], -1)], -2)[:, None]   # (P, 1, 3, 3)
        outer = (axis[:, :, None] * axis[:, None, :])[:, None]
        rot = cos * eye + sin * cross + (1 - cos) * outer               # (P, A, 3, 3) Rodrigues
        local = (pb - centre[:, None, :])[:, None]                      # (P, 1, 8, 3)
        turned = local @ rot.transpose(-1, -2) + centre[:, None, None, :]   # (P, A, 8, 3)
        iou = _iou_from_volumes(*_chunked(turned, gb[:, None].expand_as(turned), chunk,
                                          n_threads))
        best.append(iou.reshape(pb.shape[0], num_angles).amax(dim=1))
    best = torch.cat(best) if best else tp.new_zeros(0)
    return restore_array_type(best.reshape(batch), like, out_dtype)


def reference_iou_3d(a, b) -> float:
    """Slow exact IoU of ONE pair of boxes with scipy, for tests and benchmarks.

    An independent route: each box's 6 face planes (outward normals from the wound faces of
    ``BOX_FACES``) as half-spaces, a strictly interior point of the intersection from a
    Chebyshev-centre linear programme, ``scipy.spatial.HalfspaceIntersection`` for the
    intersection's vertices and ``ConvexHull`` for its volume (and for each box's volume).

    Args:
        a, b: numpy (8|9, 3) corners in Objectron order, metres.

    Returns:
        the IoU as a float (0 when the intersection has no interior).
    """
    from scipy.optimize import linprog
    from scipy.spatial import ConvexHull, HalfspaceIntersection

    def halfspaces(corners):
        kp = np.asarray(corners, dtype=np.float64)
        kp = kp if kp.shape[0] == 9 else np.vstack([kp.mean(0), kp])
        rows = []
        for face in BOX_FACES:
            q = kp[face]
            normal = np.cross(q[1] - q[0], q[2] - q[1])
            normal /= np.linalg.norm(normal)
            rows.append(np.r_[normal, -normal @ q[0]])               # n . x - n . q0 <= 0
        return np.array(rows), kp[1:]

    ha, ca = halfspaces(a)
    hb, cb = halfspaces(b)
    h = np.vstack([ha, hb])
    # Chebyshev centre: maximise r subject to n_i . x + r <= -offset_i.
    res = linprog(np.r_[0.0, 0.0, 0.0, -1.0], A_ub=np.hstack([h[:, :3], np.ones((12, 1))]),
                  b_ub=-h[:, 3], bounds=[(None, None)] * 3 + [(0, None)], method="highs")
    if res.status != 0 or res.x[3] <= 1e-12 * np.ptp(np.vstack([ca, cb]), axis=0).max():
        return 0.0
    inter = ConvexHull(HalfspaceIntersection(h, res.x[:3]).intersections).volume
    union = ConvexHull(ca).volume + ConvexHull(cb).volume - inter
    return float(min(max(inter / union, 0.0), 1.0))
