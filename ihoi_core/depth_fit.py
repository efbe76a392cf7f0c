"""Metric hand placement from an aligned depth image, on top of the RGB keypoint fit.

The keypoint fit (hand_fit.py) cannot tell a small near hand from a large far one, and
MediaPipe's metric keypoints tell the size only to some 10-20%. The depth of the whole visible
hand fixes that; the articulation stays the keypoint fit's:
1. The fitted hand mesh is rendered (its depth image, `raster.mesh_depth`): that is what the
   camera would see of the fit at every pixel, occlusions between fingers included.
2. Scale about the camera centre (which keeps every projection, so the 2D keypoints stay
   met): k is the trimmed least-squares ratio of the observed over the rendered depth on the
   silhouette's inner pixels (eroded: the sensor loses the edges), starting at their median
   and keeping readings within `inlier_m` of k times the rendered depth. Readings of an
   occluder in front, the background or holes drop out.
3. A rigid correction (rotation and translation; ICP): the fit's visible surface (mesh
   vertices that the z-buffer shows) moves onto the observed points around the silhouette,
   each observed point paired with its nearest visible vertex, pairs farther than `trim_m`
   dropped (the object, the table). It is kept only if it turns the hand by less than
   `max_rotation_rad` and moves the reprojected keypoints by less than
   `max_reprojection_px` (otherwise the 2D keypoints disagree with it).
4. The detector's wrist: MediaPipe puts its wrist landmark some millimetres from our model's
   wrist joint, which moves the whole fit; `wrist_offset_w` (wrist frame, metres at scale 1)
   is that bias, measured on rendered grasps (docs/rgbd.md), taken out at the end.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from ihoi_core.geometry import kabsch
from ihoi_core.hand_fit import HandFit, reprojection_error
from ihoi_core.raster import mesh_depth
from ihoi_core.types import CameraIntrinsics

MIN_DEPTH_M = 0.05  # a fit nearer the camera than this is broken: no placement

# MediaPipe's wrist against the model's, wrist frame, metres at scale 1 (docs/rgbd.md)
MEDIAPIPE_WRIST_OFFSET_W = (0.0062, -0.0024, 0.0031)


@dataclass(frozen=True)
class DepthFitConfig:
    """Settings of the depth placement."""

    stride_px: int = 2  # every stride-th pixel of the depth image, in each direction, is used
    mesh_voxel_m: float = 0.006  # the hand mesh's resolution here (hand_mesh.py)
    erode_px: int = 1  # silhouette pixels (at the stride) left out of the scale: edges
    inlier_m: float = 0.025  # readings farther than this from the scaled render are outliers
    iterations: int = 4  # trimmed least-squares rounds of the scale
    min_pixels: int = 20  # fewer rendered pixels with a reading: keep the RGB fit
    # keep the RGB fit if the depth scales it by more than this or less than its inverse: the
    # RGB fit trades size against distance, and MediaPipe's is off by up to ~2x
    max_factor: float = 2.5
    region_px: int = 5  # observed points this far (at the stride) around the silhouette: ICP
    trim_m: float = 0.01  # ICP pairs farther apart than this are not the hand's
    icp_iterations: int = 6
    min_pairs: int = 50  # fewer ICP pairs: the scale alone
    visible_m: float = 0.004  # a vertex within this of the z-buffer is visible
    max_rotation_rad: float = 0.35  # a larger ICP rotation is refused (the scale alone)
    max_reprojection_px: float = 15.0  # the same for a mean keypoint move beyond this
    wrist_offset_w: tuple[float, float, float] = MEDIAPIPE_WRIST_OFFSET_W  # the detector's


@dataclass
class DepthPlacement:
    """What the depth did to one fit."""

    fit: HandFit  # the placed fit (the input fit if depth was not used)
    used: bool
    factor: float  # the hand's new scale over the RGB fit's (1 if not used)
    inliers: int  # rendered hand pixels whose reading agreed with the scaled render
    note: str  # why depth was not used, or ''


@lru_cache(maxsize=2)
def _hand_mesh(voxel_m: float):
    from ihoi_core.hand_mesh import hand_mesh
    return hand_mesh(voxel_m)


def strided(intrinsics: CameraIntrinsics, stride: int) -> CameraIntrinsics:
    """The camera of image[::stride, ::stride] (pixel centres at integer coordinates)."""
    return CameraIntrinsics(intrinsics.fx / stride, intrinsics.fy / stride,
                            intrinsics.cx / stride, intrinsics.cy / stride,
                            len(range(0, intrinsics.width, stride)),
                            len(range(0, intrinsics.height, stride)))


def place_with_depth(fit: HandFit, depth_m: np.ndarray, keypoints_2d: np.ndarray,
                     intrinsics: CameraIntrinsics,
                     config: DepthFitConfig = DepthFitConfig()) -> DepthPlacement:
    """The fit scaled about the camera, turned and moved so that its visible surface meets the
    depth image; keypoints_2d (21, 2): the detections; depth_m: (H, W) metres, 0 = none."""
    if not fit.c_keypoints[:, 2].min() >= MIN_DEPTH_M:  # also NaN
        return DepthPlacement(fit, False, 1.0, 0, 'the fitted hand is at the camera')
    mesh = _hand_mesh(config.mesh_voxel_m)
    c_R_w, c_t_w = fit.c_T_w[:3, :3], fit.c_T_w[:3, 3]
    c_vertices = mesh.pose_np(fit.articulation, fit.scale) @ c_R_w.T + c_t_w
    small = strided(intrinsics, config.stride_px)
    depth_m = depth_m[::config.stride_px, ::config.stride_px]
    rendered = mesh_depth(c_vertices, mesh.faces, small)
    silhouette = rendered > 0
    inner = ndimage.binary_erosion(silhouette, iterations=config.erode_px) & (depth_m > 0)
    observed, predicted = depth_m[inner].astype(np.float64), rendered[inner]
    if len(observed) < config.min_pixels:
        return DepthPlacement(fit, False, 1.0, 0, f'{len(observed)} hand pixels have a depth '
                              'reading')
    k = float(np.median(observed / predicted))
    agree = np.zeros(len(observed), bool)
    for _ in range(config.iterations):
        agree = np.abs(observed - k * predicted) < config.inlier_m
        if agree.sum() < config.min_pixels:
            return DepthPlacement(fit, False, 1.0, int(agree.sum()),
                                  f'{int(agree.sum())} hand pixels agree with the hand')
        o, p = observed[agree], predicted[agree]
        k = float(o @ p / (p @ p))
    if not 1.0 / config.max_factor <= k <= config.max_factor:
        return DepthPlacement(fit, False, 1.0, int(agree.sum()),
                              f'depth would scale the hand by {k:.2f} (bound '
                              f'{config.max_factor:g}x)')
    c_R, c_t = _icp(c_vertices, k, rendered, silhouette, depth_m, small, config)
    c_keypoints = k * fit.c_keypoints @ c_R.T + c_t
    moved_px = float(np.linalg.norm(intrinsics.project(c_keypoints)
                                    - intrinsics.project(k * fit.c_keypoints), axis=1).mean())
    if moved_px > config.max_reprojection_px:
        c_R, c_t = np.eye(3), np.zeros(3)
        c_keypoints = k * fit.c_keypoints
    c_T_w = np.eye(4)
    c_T_w[:3, :3] = c_R @ c_R_w
    c_T_w[:3, 3] = k * c_R @ c_t_w + c_t
    w_offset = np.asarray(config.wrist_offset_w) * fit.scale * k
    c_T_w[:3, 3] -= c_T_w[:3, :3] @ w_offset
    c_keypoints = c_keypoints - c_T_w[:3, :3] @ w_offset
    placed = HandFit(fit.articulation, fit.scale * k, c_T_w, c_keypoints,
                     reprojection_error(intrinsics, c_keypoints, keypoints_2d))
    return DepthPlacement(placed, True, k, int(agree.sum()), '')


def _icp(c_vertices: np.ndarray, k: float, rendered: np.ndarray, silhouette: np.ndarray,
         depth_m: np.ndarray, intrinsics: CameraIntrinsics, config: DepthFitConfig
         ) -> tuple[np.ndarray, np.ndarray]:
    """(R, t): the rigid move of the fit's visible vertices (V, 3), scaled by k about the
    camera, onto the observed points around its silhouette (identity when there are too few
    pairs or the turn is too large). rendered: the unscaled fit's z-buffer."""
    uv = np.round(intrinsics.project(c_vertices)).astype(np.int64)
    on = ((uv[:, 0] >= 0) & (uv[:, 0] < intrinsics.width) & (uv[:, 1] >= 0)
          & (uv[:, 1] < intrinsics.height))
    visible = np.zeros(len(c_vertices), bool)
    z_buffer = rendered[uv[on, 1], uv[on, 0]]
    reading = depth_m[uv[on, 1], uv[on, 0]]
    # seen by the model, and not behind something nearer in the image (the object)
    visible[on] = ((np.abs(c_vertices[on, 2] - z_buffer) < config.visible_m)
                   & ~((reading > 0) & (reading < k * z_buffer - config.trim_m)))
    c_src = k * c_vertices[visible]
    region = ndimage.binary_dilation(silhouette, iterations=config.region_px) & (depth_m > 0)
    v, u = np.nonzero(region)
    c_obs = intrinsics.back_project(u, v, depth_m[v, u].astype(np.float64))
    R, t = np.eye(3), np.zeros(3)
    if len(c_src) < config.min_pairs:
        return R, t
    tree = cKDTree(c_obs)
    for _ in range(config.icp_iterations):
        distance, nearest = tree.query(c_src @ R.T + t, distance_upper_bound=config.trim_m)
        pair = distance < config.trim_m
        if pair.sum() < config.min_pairs:
            return np.eye(3), np.zeros(3)
        R, t = kabsch(c_src[pair], c_obs[nearest[pair]])
    angle = np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))
    if angle > config.max_rotation_rad:
        return np.eye(3), np.zeros(3)
    return R, t
