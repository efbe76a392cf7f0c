"""Analytic signed distance functions of simple solids, and how to combine them.

Every function takes `points: (N, 3)` in the solid's own frame (metres) and returns `(N,)` signed
distances in metres, negative inside. Axisymmetric solids have their axis along +z. Most are exact
distances (box, cylinder, capsule, torus, capped cone); `ellipsoid` and `superquadric` are
first-order approximations that are exact on the surface and close near it, which is all that
marching cubes and the grasp closer need (the dataset's labels come from the mesh, not from these).
"""
from __future__ import annotations

import numpy as np


def _length(v: np.ndarray) -> np.ndarray:
    return np.sqrt((v * v).sum(-1))


def box(points: np.ndarray, half: np.ndarray, rounding: float = 0.0) -> np.ndarray:
    """Box of half extents `half` (3,) with edges rounded by `rounding` (inside the extents)."""
    q = np.abs(points) - (np.asarray(half) - rounding)
    return _length(np.maximum(q, 0.0)) + np.minimum(q.max(-1), 0.0) - rounding


def cylinder(points: np.ndarray, radius: float, half_height: float,
             rounding: float = 0.0) -> np.ndarray:
    """Cylinder about z from -half_height to +half_height with rounded rims."""
    d = np.stack([_length(points[:, :2]) - radius + rounding,
                  np.abs(points[:, 2]) - half_height + rounding], -1)
    return np.minimum(d.max(-1), 0.0) + _length(np.maximum(d, 0.0)) - rounding


def capsule(points: np.ndarray, radius: float, half_length: float) -> np.ndarray:
    """Capsule about z: segment from -half_length to +half_length, then inflated by radius."""
    z = np.clip(points[:, 2], -half_length, half_length)
    return _length(points - np.stack([np.zeros_like(z), np.zeros_like(z), z], -1)) - radius


def ellipsoid(points: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Ellipsoid with semi-axes radii (3,); the usual k0 (k0 - 1) / k1 approximation."""
    radii = np.asarray(radii, np.float64)
    k0 = _length(points / radii)
    k1 = np.maximum(_length(points / (radii * radii)), 1e-12)
    return k0 * (k0 - 1.0) / k1


def torus(points: np.ndarray, major: float, minor: float) -> np.ndarray:
    """Torus about z: tube of radius `minor` around a circle of radius `major` in the xy plane."""
    q = np.stack([_length(points[:, :2]) - major, points[:, 2]], -1)
    return _length(q) - minor


def capped_cone(points: np.ndarray, half_height: float, r_bottom: float,
                r_top: float) -> np.ndarray:
    """Truncated cone about z from -half_height (radius r_bottom) to +half_height (r_top)."""
    q = np.stack([_length(points[:, :2]), points[:, 2]], -1)
    k1 = np.array([r_top, half_height])
    k2 = np.array([r_top - r_bottom, 2.0 * half_height])
    ca = np.stack([q[:, 0] - np.minimum(q[:, 0], np.where(q[:, 1] < 0, r_bottom, r_top)),
                   np.abs(q[:, 1]) - half_height], -1)
    t = np.clip(((k1 - q) @ k2) / (k2 @ k2), 0.0, 1.0)
    cb = q - k1 + t[:, None] * k2
    sign = np.where((cb[:, 0] < 0) & (ca[:, 1] < 0), -1.0, 1.0)
    return sign * np.sqrt(np.minimum((ca * ca).sum(-1), (cb * cb).sum(-1)))


def superquadric(points: np.ndarray, radii: np.ndarray, e1: float, e2: float) -> np.ndarray:
    """Superquadric |x/a|^(2/e2) + |y/b|^(2/e2))^(e2/e1) + |z/c|^(2/e1) = 1.

    Radial approximation: g is the implicit function made homogeneous of degree 1, so the
    surface point on the ray through p is p / g(p) and the distance along it is |p| (1 - 1/g).
    """
    a = np.abs(points) / np.asarray(radii, np.float64) + 1e-12
    xy = (a[:, 0] ** (2.0 / e2) + a[:, 1] ** (2.0 / e2)) ** (e2 / e1)
    g = (xy + a[:, 2] ** (2.0 / e1)) ** (e1 / 2.0)
    r = _length(points)
    # Scale inside by the smallest radius so that depth stays bounded near the centre.
    return np.where(g >= 1.0, r * (1.0 - 1.0 / np.maximum(g, 1e-12)),
                    (g - 1.0) * np.min(radii))


def union(*ds: np.ndarray) -> np.ndarray:
    out = ds[0]
    for d in ds[1:]:
        out = np.minimum(out, d)
    return out


def smooth_union(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum with blend radius k (metres)."""
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b * (1.0 - h) + a * h - k * h * (1.0 - h)


def subtract(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a minus b."""
    return np.maximum(a, -b)


def intersect(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.maximum(a, b)


def translate(points: np.ndarray, offset) -> np.ndarray:
    """Points in a frame moved by offset (3,): evaluate a solid placed at `offset`."""
    return points - np.asarray(offset, np.float64)


def swap_axes(points: np.ndarray, order: tuple[int, int, int]) -> np.ndarray:
    """Reorder coordinates, e.g. (0, 2, 1) turns a z-axis solid into a y-axis one."""
    return points[:, list(order)]
