"""Fuse an aligned depth image into the predicted SDF grid at test time (no training).

Projective truncated SDF, as in KinectFusion, against the predicted field. Every grid point x is
projected into the depth image; with D the reading there and d = D - z(x) (positive in front of
the observed surface):
- d > band: the ray passed x and hit something farther: free space, sdf = max(sdf, band);
- |d| <= band and the reading is the object's: sdf = d (the observed surface is the zero level);
- band < -d < 2 band behind the object's reading: a linear blend from d back to the prediction;
- otherwise (no reading, behind the band, or behind the hand): the prediction.
Which readings are the object's (`object_readings`): those whose back-projected point lies in
the grid's box, on the fingers' side of the wrist (the forearm is not in the hand mesh), and
- farther than `near_hand_m` from the fitted hand mesh: the object's;
- nearer (the fingers touch the object, and the fit is some millimetres off): by colour. The
  readings within `sure_hand_m` of the mesh show the skin's colour, the far ones the object's;
  each near reading goes to the nearer of the two Gaussians (chromaticity and brightness).
  Without the colour image, or with too few of either, the near readings farther than
  `hand_margin_m` are the object's.
The unseen side stays the network's. Readings of other surfaces inside the box (a table top)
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
    arm_plane_m: float = 0.0  # readings at wrist-frame x below this are the forearm's
    near_hand_m: float = 0.025  # readings nearer the fitted hand mesh than this: by colour
    sure_hand_m: float = 0.004  # readings this near the mesh show the skin's colour
    hand_margin_m: float = 0.01  # without colour: readings this near the mesh are the hand's
    min_colour_samples: int = 30  # fewer skin or object readings: no colour model


def _box_corners_c(c_T_w: np.ndarray, mirrored: bool) -> np.ndarray:
    """(8, 3) camera-frame corners of the grid's box."""
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing='ij')).reshape(3, -1).T
    w_corners = signs * NORM_HALF_SIZE_M + NORM_CENTER_W
    if mirrored:
        w_corners = w_corners @ MIRROR_WRIST
    return w_corners @ c_T_w[:3, :3].T + c_T_w[:3, 3]


def _box_pixels(c_T_w: np.ndarray, mirrored: bool, intrinsics: CameraIntrinsics
                ) -> tuple[slice, slice]:
    """The image rows and columns that the box can cover (all of them if it reaches behind
    the camera)."""
    c_corners = _box_corners_c(c_T_w, mirrored)
    if (c_corners[:, 2] <= 1e-3).any():
        return slice(0, intrinsics.height), slice(0, intrinsics.width)
    uv = intrinsics.project(c_corners)
    u0, v0 = np.clip(np.floor(uv.min(0)).astype(int), 0, [intrinsics.width, intrinsics.height])
    u1, v1 = np.clip(np.ceil(uv.max(0)).astype(int) + 1, 0, [intrinsics.width, intrinsics.height])
    return slice(v0, v1), slice(u0, u1)


def _colour_features(rgb: np.ndarray) -> np.ndarray:
    """(N, 3) chromaticity (r, g) and a down-weighted brightness of RGB colours (N, 3)."""
    rgb = rgb.astype(np.float64)
    total = np.maximum(rgb.sum(1, keepdims=True), 1.0)
    return np.concatenate([rgb[:, :2] / total, 0.3 * rgb.mean(1, keepdims=True) / 255.0], 1)


def _nearer_to_first(x: np.ndarray, first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """(N,) bool: x (N, D) is more likely under a Gaussian fitted to `first` than to `second`."""
    def nll(samples):
        mean = samples.mean(0)
        cov = np.cov(samples.T) + 1e-4 * np.eye(x.shape[1])
        dx = x - mean
        return 0.5 * np.einsum('ni,ij,nj->n', dx, np.linalg.inv(cov), dx) \
            + 0.5 * np.linalg.slogdet(cov)[1]
    return nll(first) < nll(second)


def object_readings(depth_m: np.ndarray, intrinsics: CameraIntrinsics, c_T_w: np.ndarray,
                    mirrored: bool, c_hand_vertices: np.ndarray,
                    image_rgb: np.ndarray | None, config: DepthFusionConfig) -> np.ndarray:
    """(H, W) bool: the readings that are the object's (module doc). c_T_w: the hand's
    camera-from-wrist (of the mirrored frame for a left hand)."""
    rows, cols = _box_pixels(c_T_w, mirrored, intrinsics)
    v, u = np.nonzero(depth_m[rows, cols] > 0)
    v, u = v + rows.start, u + cols.start
    z = depth_m[v, u].astype(np.float64)
    c_points = intrinsics.back_project(u, v, z)
    w_T_c = np.linalg.inv(c_T_w)
    w_points = c_points @ w_T_c[:3, :3].T + w_T_c[:3, 3]
    if mirrored:
        w_points = w_points @ MIRROR_WRIST
    keep = ((np.abs((w_points - NORM_CENTER_W) / NORM_HALF_SIZE_M) <= 1.0).all(1)
            & (w_points[:, 0] > config.arm_plane_m))
    v, u, c_points = v[keep], u[keep], c_points[keep]
    distance, _ = cKDTree(c_hand_vertices).query(c_points,
                                                 distance_upper_bound=config.near_hand_m)
    near = distance <= config.near_hand_m
    is_object = distance > config.hand_margin_m
    skin, far = distance < config.sure_hand_m, ~near
    if (image_rgb is not None and skin.sum() >= config.min_colour_samples
            and far.sum() >= config.min_colour_samples and near.any()):
        colours = _colour_features(image_rgb[v, u])
        is_object[near] = _nearer_to_first(colours[near], colours[far], colours[skin])
    mask = np.zeros(depth_m.shape, bool)
    mask[v[is_object], u[is_object]] = True
    return mask


def fuse_depth(c_x: np.ndarray, c_y: np.ndarray, c_z: np.ndarray, sdf_m: np.ndarray,
               depth_m: np.ndarray, is_object: np.ndarray, intrinsics: CameraIntrinsics,
               config: DepthFusionConfig) -> np.ndarray:
    """Fused SDF (metres, float32, the shape of sdf_m) at camera points whose coordinates are
    c_x, c_y, c_z (each broadcastable to sdf_m's shape) and whose predicted SDF is sdf_m."""
    z = np.broadcast_to(c_z, sdf_m.shape)
    with np.errstate(divide='ignore', invalid='ignore'):
        u = np.rint(intrinsics.fx * c_x / c_z + intrinsics.cx)
        v = np.rint(intrinsics.fy * c_y / c_z + intrinsics.cy)
    h, w = depth_m.shape
    seen = (z > 1e-6) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    flat = np.broadcast_to(v, sdf_m.shape)[seen].astype(np.int64) * w \
        + np.broadcast_to(u, sdf_m.shape)[seen].astype(np.int64)
    reading = depth_m.reshape(-1)[flat]
    obj = is_object.reshape(-1)[flat]
    d = reading - z[seen]
    band = np.float32(config.band_m)
    out = np.array(sdf_m, np.float32)
    fused = out[seen]
    has = reading > 0
    free = has & (d > band)
    fused[free] = np.maximum(fused[free], band)
    surface = has & obj & (np.abs(d) <= band)
    fused[surface] = d[surface]
    blend = has & obj & (d < -band) & (d > -2.0 * band)
    weight = (d[blend] + 2.0 * band) / band  # 1 at -band, 0 at -2 band
    fused[blend] = weight * d[blend] + (1.0 - weight) * fused[blend]
    out[seen] = fused
    return out


def fuse_depth_into_grid(grid: np.ndarray, c_T_w: np.ndarray, mirrored: bool,
                         depth_m: np.ndarray, intrinsics: CameraIntrinsics,
                         c_hand_vertices: np.ndarray, image_rgb: np.ndarray | None = None,
                         config: DepthFusionConfig = DepthFusionConfig()) -> np.ndarray:
    """The meshing grid (normalized frame, indexed [x, y, z], normalized units) with the depth
    fused in. c_T_w: the hand's camera-from-wrist (of the mirrored frame for a left hand);
    image_rgb: the colour image, which tells skin from object next to the fingers."""
    is_object = object_readings(depth_m, intrinsics, c_T_w, mirrored, c_hand_vertices,
                                image_rgb, config)
    # the grid's camera coordinates, one axis at a time: c = sum_k c_R_w[:, k] w_k + c_t_w
    w_axes = [grid_axis(grid.shape[k]).astype(np.float64) * NORM_HALF_SIZE_M + NORM_CENTER_W[k]
              for k in range(3)]
    if mirrored:  # the grid is the right-hand view of a left hand
        w_axes[2] = -w_axes[2]
    shapes = [(-1, 1, 1), (1, -1, 1), (1, 1, -1)]
    c_xyz = [sum((c_T_w[row, k] * w_axes[k]).astype(np.float32).reshape(shapes[k])
                 for k in range(3)) + np.float32(c_T_w[row, 3]) for row in range(3)]
    fused = fuse_depth(*c_xyz, grid * np.float32(NORM_HALF_SIZE_M), depth_m.astype(np.float32),
                       is_object, intrinsics, config)
    return fused / np.float32(NORM_HALF_SIZE_M)
