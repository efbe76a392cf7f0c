"""Fuse an aligned depth image into the predicted SDF grid at test time (no training).

Projective truncated SDF, as in KinectFusion, against the predicted field. Every grid point x is
projected into the depth image; with D the reading there and d = D - z(x) (positive in front of
the observed surface):
- d > band: the ray passed x and hit something farther: free space, sdf = max(sdf, band);
- |d| <= band and the reading is the object's: sdf = d (the observed surface is the zero level);
- band < -d < 2 band behind the object's reading: a linear blend from d back to the prediction;
- otherwise (no reading, behind the band, or behind the hand): the prediction.
A reading is the object's when its back-projected point lies in the grid's box, on the
fingers' side of the wrist (the forearm is not in the hand mesh) and farther than
`hand_margin_m` from the fitted hand mesh (the pixels the hand does not explain). The
unseen side stays the network's. Readings of other surfaces inside the box (a table top)
count as object too: a known limitation.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ihoi_core.frames import NORM_CENTER_W, NORM_HALF_SIZE_M
from ihoi_core.sdf.meshing import grid_axis
from ihoi_core.types import CameraIntrinsics

MIRROR_WRIST = np.diag([1.0, 1.0, -1.0])


@dataclass(frozen=True)
class DepthFusionConfig:
    """Settings of the test-time depth fusion."""

    band_m: float = 0.01  # truncation band around the observed surface (a few sensor sigmas)
    hand_margin_m: float = 0.01  # readings this near the fitted hand mesh are the hand's
    arm_plane_m: float = 0.0  # readings at wrist-frame x below this are the forearm's


def object_readings(depth_m: np.ndarray, intrinsics: CameraIntrinsics,
                    c_hand_vertices: np.ndarray, candidate, config: DepthFusionConfig
                    ) -> np.ndarray:
    """(H, W) bool: readings that the hand mesh does not explain among the candidates
    (candidate: callable (N, 3) camera points -> (N,) bool)."""
    v, u = np.nonzero(depth_m > 0)
    z = depth_m[v, u].astype(np.float64)
    c_points = np.stack([(u - intrinsics.cx) * z / intrinsics.fx,
                         (v - intrinsics.cy) * z / intrinsics.fy, z], 1)
    keep = candidate(c_points)
    if keep.any():
        far, _ = cKDTree(c_hand_vertices).query(c_points[keep], distance_upper_bound=np.inf)
        keep[np.flatnonzero(keep)] = far > config.hand_margin_m
    mask = np.zeros(depth_m.shape, bool)
    mask[v[keep], u[keep]] = True
    return mask


def fuse_depth(c_points: np.ndarray, sdf_m: np.ndarray, depth_m: np.ndarray,
               is_object: np.ndarray, intrinsics: CameraIntrinsics,
               config: DepthFusionConfig) -> np.ndarray:
    """(N,) fused SDF in metres at camera points (N, 3) whose predicted SDF is sdf_m (N,)."""
    z = c_points[:, 2]
    front = z > 1e-6
    u = np.full(len(z), -1, np.int64)
    v = np.full(len(z), -1, np.int64)
    u[front] = np.round(intrinsics.fx * c_points[front, 0] / z[front] + intrinsics.cx)
    v[front] = np.round(intrinsics.fy * c_points[front, 1] / z[front] + intrinsics.cy)
    h, w = depth_m.shape
    seen = front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    reading = np.zeros(len(z))
    obj = np.zeros(len(z), bool)
    reading[seen] = depth_m[v[seen], u[seen]]
    obj[seen] = is_object[v[seen], u[seen]]
    seen &= reading > 0
    d = reading - z
    band = config.band_m
    out = sdf_m.astype(np.float64).copy()
    free = seen & (d > band)
    out[free] = np.maximum(out[free], band)
    surface = seen & obj & (np.abs(d) <= band)
    out[surface] = d[surface]
    blend = seen & obj & (d < -band) & (d > -2.0 * band)
    weight = (d[blend] + 2.0 * band) / band  # 1 at -band, 0 at -2 band
    out[blend] = weight * d[blend] + (1.0 - weight) * out[blend]
    return out


def fuse_depth_into_grid(grid: np.ndarray, c_T_w: np.ndarray, mirrored: bool,
                         depth_m: np.ndarray, intrinsics: CameraIntrinsics,
                         c_hand_vertices: np.ndarray,
                         config: DepthFusionConfig = DepthFusionConfig()) -> np.ndarray:
    """The meshing grid (normalized frame, indexed [x, y, z], normalized units) with the depth
    fused in. c_T_w: the hand's camera-from-wrist (of the mirrored frame for a left hand)."""
    axis = grid_axis(grid.shape[0]).astype(np.float64)
    n_points = np.stack(np.meshgrid(axis, axis, axis, indexing='ij'), -1).reshape(-1, 3)
    w_points = n_points * NORM_HALF_SIZE_M + NORM_CENTER_W
    if mirrored:  # the grid is the right-hand view of a left hand
        w_points = w_points @ MIRROR_WRIST
    c_points = w_points @ c_T_w[:3, :3].T + c_T_w[:3, 3]
    w_T_c = np.linalg.inv(c_T_w)

    def candidate(c_query: np.ndarray) -> np.ndarray:  # in the box, beyond the wrist
        w_query = c_query @ w_T_c[:3, :3].T + w_T_c[:3, 3]
        if mirrored:
            w_query = w_query @ MIRROR_WRIST
        in_box = (np.abs((w_query - NORM_CENTER_W) / NORM_HALF_SIZE_M) <= 1.0).all(1)
        return in_box & (w_query[:, 0] > config.arm_plane_m)

    is_object = object_readings(depth_m, intrinsics, c_hand_vertices, candidate, config)
    fused = fuse_depth(c_points, grid.reshape(-1).astype(np.float64) * NORM_HALF_SIZE_M,
                       depth_m, is_object, intrinsics, config)
    return (fused / NORM_HALF_SIZE_M).reshape(grid.shape).astype(np.float32)
