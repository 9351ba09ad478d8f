"""Rotation matrices: about the x, y (yaw, world up) and z axes, and the nearest rotation.

Numpy only, float64, right-handed: ``rot_y(a) @ [1, 0, 0] = [cos a, 0, -sin a]``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["rot_x", "rot_y", "rot_z", "nearest_rotation"]


def rot_x(angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about +x."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about +y (a yaw: +y is up in the toolkit's worlds)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about +z."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def nearest_rotation(m: np.ndarray) -> np.ndarray:
    """The rotation (3, 3), det +1, nearest (Frobenius) to ``m`` (3, 3), via SVD."""
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt)) or 1.0
    return u @ np.diag([1.0, 1.0, d]) @ vt
