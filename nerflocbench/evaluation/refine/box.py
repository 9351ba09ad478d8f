"""The pieces every step of the refinement shares: a box in its upright frame (:class:`Box`),
sampling the field's density, the occupancy criterion, and point grids over a box."""

from __future__ import annotations

import math

import numpy as np
import torch

from ...geometry.boxes import box_from_corners, corners_from_box

__all__ = ["rodrigues", "Box", "density", "RAY_EDGES", "RAY_MID", "RAY_W", "Criterion",
           "field_device", "grid", "face_points", "ring_points"]


def rodrigues(axis: np.ndarray, angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about the unit ``axis`` (3,)."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)


class Box:
    """One box during refinement: centre (3,), frame F (3, 3) (columns = unit axes in the
    world; column ``v`` is the vertical one, pointing up), half sizes (3,), metres; ``sign_v``
    restores the original direction of axis v on output."""

    def __init__(self, corners_world: np.ndarray, up: np.ndarray, upright: bool):
        rot, centre, scale = box_from_corners(corners_world[None].astype(np.float64))
        rot, centre, half = rot[0], centre[0], np.maximum(scale[0], 1e-6) / 2
        dots = rot.T @ up
        v = int(np.argmax(np.abs(dots)))
        self.sign_v = 1.0 if dots[v] >= 0 else -1.0
        f = rot.copy()
        f[:, v] *= self.sign_v                      # vertical axis points up
        if upright:
            f[:, v] = up
            for i in range(3):
                if i != v:
                    a = f[:, i] - (f[:, i] @ up) * up
                    f[:, i] = a / max(np.linalg.norm(a), 1e-12)
            h = [i for i in range(3) if i != v]
            # re-orthonormalise the horizontal pair (they may not be exactly orthogonal)
            a0 = f[:, h[0]]
            a1 = np.cross(up, a0) if np.cross(up, a0) @ f[:, h[1]] > 0 else -np.cross(up, a0)
            f[:, h[1]] = a1 / np.linalg.norm(a1)
        self.v = v
        self.frame = f
        self.centre = centre
        self.half = half
        self.floor: float | None = None        # height of the floor's top (world, along up)
        self.floor_profiled: float | None = None   # ... as found by profile_floor
        self.touched = False                   # the object reached the search boundary
        self.on_floor = False
        self.up = f[:, v].copy()
        #: (bottom height, height) of the box as given, metres along up
        self.start_bottom = (self.bottom(), float(2 * half[v]))
        self.ground_ok = abs(float(self.up @ up)) > math.cos(math.radians(10))

    def bottom(self) -> float:
        """Height of the bottom face along ``up`` (world, metres)."""
        return float(self.centre @ self.up - self.half[self.v])

    def shift_face(self, axis: int, sign: float, delta: float) -> None:
        """Move only the face ``sign`` x ``axis`` outwards by ``delta`` metres (inwards when
        negative): the centre shifts by half the change along the face normal, so the two
        faces of an axis compose exactly."""
        self.centre = self.centre + self.frame[:, axis] * (sign * delta / 2)
        self.half = self.half.copy()
        self.half[axis] = max(self.half[axis] + delta / 2, 1e-6)

    def corners(self) -> np.ndarray:
        """(8, 3) world corners in Objectron order."""
        rot = self.frame.copy()
        rot[:, self.v] *= self.sign_v
        return np.asarray(corners_from_box(rot, self.centre, 2 * self.half))[1:]

    def rotate(self, angle: float) -> None:
        if angle:
            self.frame = rodrigues(self.up, angle) @ self.frame


def density(field, pts: np.ndarray, device, chunk: int = 1 << 18) -> np.ndarray:
    """sigma (P,) per metre of the field at world points (P, 3)."""
    out = np.empty(len(pts), np.float32)
    with torch.no_grad():
        for s in range(0, len(pts), chunk):
            x = torch.as_tensor(pts[s:s + chunk], dtype=torch.float32, device=device)
            out[s:s + chunk] = field.density(x).float().cpu().numpy()
    return out


#: Ray samples of the bisections (fractions of the ray from the tested point outwards) and
#: their weights: quadratic spacing, dense at the tested point, so that the optical depth
#: reaching it is resolved finely where it matters (midpoint rule per segment).
RAY_EDGES = (np.arange(9) / 8.0) ** 2
RAY_MID = (RAY_EDGES[:-1] + RAY_EDGES[1:]) / 2
RAY_W = np.diff(RAY_EDGES)


class Criterion:
    """What "occupied" means: ``mode`` "transmittance" (optical depth >= ``tau0`` reached
    from outside) or "density" (sigma > ``thr`` per metre)."""

    def __init__(self, mode: str, thr: float, tau0: float):
        self.mode, self.thr, self.tau0 = mode, float(thr), float(tau0)


def field_device(field):
    try:
        return next(field.parameters()).device
    except (StopIteration, AttributeError):
        return torch.device("cpu")


def grid(box: Box, margin: float, n: int):
    """Local (n, n, n, 3) coordinates in the box frame, world points (n^3, 3) and cell sizes."""
    rh = box.half * (1 + 2 * margin)
    cells = 2 * rh / n
    axes = [(np.arange(n) + 0.5) * cells[i] - rh[i] for i in range(3)]
    local = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    world = local.reshape(-1, 3) @ box.frame.T + box.centre
    return local, world, cells


def face_points(box: Box, axis: int, samples: int, extent: float) -> np.ndarray:
    """(samples^2, 3) local points over ``extent`` x the face's half sizes (normal coord 0)."""
    g = ((np.arange(samples) + 0.5) / samples * 2 - 1) * extent
    o = [i for i in range(3) if i != axis]
    u, w = np.meshgrid(g * box.half[o[0]], g * box.half[o[1]], indexing="ij")
    local = np.zeros((samples * samples, 3))
    local[:, o[0]], local[:, o[1]] = u.ravel(), w.ravel()
    return local


def ring_points(box: Box, samples: int, inner: float = 1.1, outer: float = 1.6) -> np.ndarray:
    """(P, 3) local points at height 0 (box frame) on a ring around the box's footprint, from
    ``inner`` to ``outer`` x its horizontal half sizes."""
    g = ((np.arange(samples) + 0.5) / samples * 2 - 1) * outer
    hx = [i for i in range(3) if i != box.v]
    u, w = np.meshgrid(g * box.half[hx[0]], g * box.half[hx[1]], indexing="ij")
    keep = (np.abs(u) > inner * box.half[hx[0]]) | (np.abs(w) > inner * box.half[hx[1]])
    local = np.zeros((int(keep.sum()), 3))
    local[:, hx[0]], local[:, hx[1]] = u[keep], w[keep]
    return local
