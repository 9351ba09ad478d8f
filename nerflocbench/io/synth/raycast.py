"""Ray casting against the primitives (float32, primitive-local rays): entry distances and normals."""

from __future__ import annotations

import numpy as np

from .primitives import Primitive

_BIG = np.float32(1e30)
_EPS = np.float32(1e-6)


def _safe_inv(d: np.ndarray) -> np.ndarray:
    """1 / d with |d| floored at 1e-12 (sign kept), float32."""
    return np.float32(1.0) / np.where(np.abs(d) < 1e-12, np.float32(1e-12), d)


def _intersect_box(o, dx, dy, dz, half) -> np.ndarray:
    """Entry parameter t (N,) of rays o + t d with a box at the origin (local); _BIG on miss.

    ``o`` (3,) float32, ``dx, dy, dz`` (N,) float32 direction planes, ``half`` (3,) half extents.
    """
    tn = tf = None
    for oc, dc, hc in zip(o, (dx, dy, dz), half):
        inv = _safe_inv(dc)
        t1 = (np.float32(-hc - oc)) * inv
        t2 = (np.float32(hc - oc)) * inv
        lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
        tn = lo if tn is None else np.maximum(tn, lo)
        tf = hi if tf is None else np.minimum(tf, hi)
    return np.where((tf >= tn) & (tn > _EPS), tn, _BIG)


def _intersect_tube(o, dx, dy, dz, r_out: float, r_in: float, h: float) -> np.ndarray:
    """First entry t (N,) of rays with a hollow cylinder about local y; _BIG on miss."""
    ox, oy, oz = (np.float32(v) for v in o)
    a = dx * dx + dz * dz
    b = np.float32(2.0) * (ox * dx + oz * dz)
    c_xz = ox * ox + oz * oz
    best = np.full(len(dx), _BIG, dtype=np.float32)
    inv2a = np.float32(0.5) / np.maximum(a, np.float32(1e-20))
    for r in ((r_out, r_in) if r_in > 0 else (r_out,)):
        disc = b * b - np.float32(4.0) * a * np.float32(c_xz - r * r)
        ok = disc >= 0
        sq = np.sqrt(np.maximum(disc, 0))
        for t in ((-b - sq) * inv2a, (sq - b) * inv2a):
            y = oy + t * dy
            valid = ok & (t > _EPS) & (np.abs(y) <= np.float32(h)) & (t < best)
            best = np.where(valid, t, best)
    inv_dy = _safe_inv(dy)
    for ycap in (-h, h):
        t = (np.float32(ycap) - oy) * inv_dy
        x = ox + t * dx
        z = oz + t * dz
        rho = x * x + z * z
        valid = (t > _EPS) & (rho <= np.float32(r_out * r_out)) & (t < best)
        if r_in > 0:
            valid &= rho >= np.float32(r_in * r_in)
        best = np.where(valid, t, best)
    return best


def _intersect_ellipsoid(o, dx, dy, dz, radii) -> np.ndarray:
    """Entry t (N,) of rays with an axis-aligned ellipsoid at the origin; _BIG on miss."""
    inv_r = [np.float32(1.0 / r) for r in radii]
    os_ = [np.float32(oc * ir) for oc, ir in zip(o, inv_r)]
    sx, sy, sz = dx * inv_r[0], dy * inv_r[1], dz * inv_r[2]
    a = sx * sx + sy * sy + sz * sz
    b = np.float32(2.0) * (sx * os_[0] + sy * os_[1] + sz * os_[2])
    c = np.float32(os_[0] ** 2 + os_[1] ** 2 + os_[2] ** 2 - 1.0)
    disc = b * b - np.float32(4.0) * a * c
    t = (-b - np.sqrt(np.maximum(disc, 0))) * (np.float32(0.5) / a)
    return np.where((disc >= 0) & (t > _EPS), t, _BIG)


def surface_normals(prim: Primitive, p: np.ndarray) -> np.ndarray:
    """Outward unit normals (N, 3), primitive-local, at local surface points ``p`` (N, 3)."""
    par = np.asarray(prim.params, dtype=np.float32)
    if prim.kind == "box":
        rel = np.abs(p) / par
        ax = rel.argmax(axis=1)
        n = np.zeros_like(p)
        n[np.arange(len(p)), ax] = np.sign(p[np.arange(len(p)), ax])
        return n
    if prim.kind == "ellipsoid":
        n = p / (par * par)
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    r_out, r_in, h = (float(v) for v in par)
    rho = np.sqrt(p[:, 0] ** 2 + p[:, 2] ** 2)
    d_cap = h - np.abs(p[:, 1])
    d_out = np.abs(rho - r_out)
    d_in = np.abs(rho - r_in) if r_in > 0 else np.full_like(rho, np.inf)
    cap = (d_cap <= d_out) & (d_cap <= d_in)
    inner = ~cap & (d_in < d_out)
    radial = np.stack([p[:, 0], np.zeros_like(rho), p[:, 2]], axis=1) / np.maximum(rho, 1e-9)[:, None]
    n = np.where(inner[:, None], -radial, radial)
    n[cap] = 0.0
    n[cap, 1] = np.sign(p[cap, 1])
    return n


def intersect_local(prim: Primitive, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Entry t (N,) of rays o + t d (o (3,), d (N, 3), primitive-local); 1e30 on miss."""
    d = np.asarray(d, dtype=np.float32)
    return intersect_planes(prim, np.asarray(o, np.float32), d[:, 0].copy(), d[:, 1].copy(),
                             d[:, 2].copy())


def intersect_planes(prim: Primitive, o, dx, dy, dz) -> np.ndarray:
    par = [float(v) for v in prim.params]
    if prim.kind == "box":
        return _intersect_box(o, dx, dy, dz, par)
    if prim.kind == "tube":
        return _intersect_tube(o, dx, dy, dz, par[0], par[1], par[2])
    if prim.kind == "ellipsoid":
        return _intersect_ellipsoid(o, dx, dy, dz, par)
    raise ValueError(prim.kind)  # pragma: no cover
