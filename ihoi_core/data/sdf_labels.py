"""Exact signed distance to a triangle mesh, and the SDF training samples of one grasp.

Magnitude: exact point-to-triangle distance (libigl's AABB tree). Sign: the generalized winding
number (libigl's fast winding number), inside where it exceeds 0.5. Unlike ray parity or
pseudonormals, the winding number degrades gracefully on meshes with holes, flipped or duplicated
seam triangles (it stays near 1 inside and near 0 outside a mostly closed surface), so scanned,
non-watertight meshes get correct signs away from their holes.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ihoi_core.frames import NORM_HALF_SIZE_M, normalized_to_wrist, wrist_to_normalized
from ihoi_core.geometry import invert_transform, transform_points


class MeshSDF:
    """Signed distance (metres, negative inside) to one mesh; the AABB tree is built once.

    watertight=True (closed, consistently wound meshes such as the procedural ones) takes the
    sign from angle-weighted pseudonormals, exact and a little faster; otherwise from the
    generalized winding number.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, watertight: bool = False):
        import igl
        self.vertices = np.ascontiguousarray(vertices, np.float64)
        self.faces = np.ascontiguousarray(faces, np.int64)
        self.watertight = watertight
        self._tree = igl.AABB()
        self._tree.init(self.vertices, self.faces)

    def unsigned(self, points: np.ndarray) -> np.ndarray:
        """Distance (N,) from points (N, 3) to the surface."""
        d2, _, _ = self._tree.squared_distance(self.vertices, self.faces,
                                               np.ascontiguousarray(points, np.float64))
        return np.sqrt(np.maximum(d2, 0.0))

    def winding_number(self, points: np.ndarray) -> np.ndarray:
        """Generalized winding number (N,): ~1 inside, ~0 outside."""
        import igl
        return igl.fast_winding_number(self.vertices, self.faces,
                                       np.ascontiguousarray(points, np.float64))

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (N,) at points (N, 3), same frame and units as the mesh."""
        if len(points) == 0:
            return np.zeros(0)
        if self.watertight:
            import igl
            d, _, _, _ = igl.signed_distance(np.ascontiguousarray(points, np.float64),
                                             self.vertices, self.faces,
                                             igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL)
            return d
        inside = self.winding_number(points) > 0.5
        return np.where(inside, -1.0, 1.0) * self.unsigned(points)


def sample_surface(rng: np.random.Generator, vertices: np.ndarray, faces: np.ndarray,
                   count: int) -> tuple[np.ndarray, np.ndarray]:
    """Area-uniform surface points (count, 3) and their face normals (count, 3)."""
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = np.linalg.norm(cross, axis=1)
    face = rng.choice(len(faces), size=count, p=area / area.sum())
    u, v = rng.uniform(size=(2, count))
    flip = u + v > 1.0
    u, v = np.where(flip, 1.0 - u, u), np.where(flip, 1.0 - v, v)
    t = tri[face]
    points = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    normals = cross[face] / np.maximum(area[face, None], 1e-20)
    return points, normals


@dataclass(frozen=True)
class SdfSampleConfig:
    """How the SDF query points of one grasp are drawn (ihoi / DeepSDF style)."""

    num_points: int = 4096  # query points per sample
    near_fraction: float = 0.95  # share of points near the surface; the rest uniform in the box
    near_sigmas_m: tuple[float, float] = (0.0025, 0.01)  # Gaussian offsets, half the points each
    num_surface: int = 2048  # object surface points kept for evaluation metrics


@dataclass
class SdfSamples:
    """SDF samples of one grasp."""

    n_points: np.ndarray  # (N, 3) float32, normalized hand frame (frames.py)
    sdf: np.ndarray  # (N,) float32, metres, negative inside the object
    w_surface: np.ndarray  # (S, 3) float32, object surface, wrist frame, metres


def sample_sdf(rng: np.random.Generator, sdf: MeshSDF, w_T_o: np.ndarray,
               config: SdfSampleConfig = SdfSampleConfig()) -> SdfSamples:
    """Query points around the object surface (in the normalized box) and their exact SDF.

    sdf: the object's SDF in its own frame o; w_T_o (4, 4): object to wrist frame.
    Near points are surface points jittered by isotropic Gaussians; surface points outside the
    normalized box are not used as centres (the network never queries there).
    """
    n_near = int(round(config.num_points * config.near_fraction))
    pool, _ = sample_surface(rng, sdf.vertices, sdf.faces, 4 * n_near)
    w_pool = transform_points(w_T_o, pool)
    in_box = np.all(np.abs(wrist_to_normalized(w_pool)) <= 1.0, axis=1)
    centres = w_pool[in_box] if in_box.sum() >= 16 else w_pool
    centres = centres[rng.integers(0, len(centres), size=n_near)]
    sigma = np.where(np.arange(n_near) < n_near // 2, *config.near_sigmas_m)[:, None]
    w_near = centres + rng.normal(size=(n_near, 3)) * sigma
    n_uniform = rng.uniform(-1.0, 1.0, size=(config.num_points - n_near, 3))
    w_query = np.concatenate([w_near, normalized_to_wrist(n_uniform)])
    o_query = transform_points(invert_transform(w_T_o), w_query)
    values = sdf(o_query)
    surface, _ = sample_surface(rng, sdf.vertices, sdf.faces, config.num_surface)
    return SdfSamples(wrist_to_normalized(w_query).astype(np.float32),
                      values.astype(np.float32),
                      transform_points(w_T_o, surface).astype(np.float32))


def normalized_sdf(sdf_m: np.ndarray) -> np.ndarray:
    """Signed distances in metres -> in normalized-frame units."""
    return sdf_m / NORM_HALF_SIZE_M
