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
A wall or table top behind the hand is found first (`background_plane`, RANSAC) and its readings
are not the object's; they still carve the free space in front of them. The unseen side stays
the network's. Other surfaces inside the box count as object too: a known limitation.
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
    background_planes: bool = True  # drop the readings of walls or table tops behind the hand
    max_planes: int = 2  # a table and the wall behind it
    plane_tolerance_m: float = 0.004  # a reading this near the plane is the plane's (plus:)
    plane_tolerance_per_m2: float = 0.018  # x z^2: 3 sigma of a D435's noise at depth z
    plane_min_share: float = 0.2  # a plane holds this share of the box's readings left
    plane_min_cover_each: float = 0.1  # and reads on this share of the pixels around the box
    plane_min_cover: float = 0.5  # the planes together on this share of them
    plane_hand_clearance_m: float = 0.015  # the hand's median height above a plane, camera side
    plane_hypotheses: int = 64  # RANSAC's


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


def background_readings(depth_m: np.ndarray, intrinsics: CameraIntrinsics, c_T_w: np.ndarray,
                        mirrored: bool, c_hand_vertices: np.ndarray,
                        config: DepthFusionConfig = DepthFusionConfig()) -> np.ndarray | None:
    """(H, W) bool: the readings on up to config.max_planes walls or table tops behind the hand
    (background_plane, one after the other), in the box's pixels and a frame around them half
    the box's size wide (the network's crop reaches there too), or None when there is none,
    when together they read on less than plane_min_cover of the pixels around the box (a held
    object's own face ends, the room goes on), or when config.background_planes is off."""
    if not config.background_planes:
        return None
    rows, cols = _box_pixels(c_T_w, mirrored, intrinsics)
    box = depth_m[rows, cols].astype(np.float64)
    outer_rows, outer_cols = _around(rows, cols, depth_m.shape)
    c_around, around_pixels = _readings_around(depth_m, intrinsics, rows, cols, outer_rows,
                                               outer_cols)
    outer = depth_m[outer_rows, outer_cols].astype(np.float64)
    ray_x = (np.arange(outer_cols.start, outer_cols.stop) - intrinsics.cx) / intrinsics.fx
    ray_y = (np.arange(outer_rows.start, outer_rows.stop) - intrinsics.cy) / intrinsics.fy
    in_box = (slice(rows.start - outer_rows.start, rows.stop - outer_rows.start),
              slice(cols.start - outer_cols.start, cols.stop - outer_cols.start))
    on_planes = np.zeros(outer.shape, bool)
    covered = 0  # pixels around the box on the planes found
    rng = np.random.default_rng(0)
    for _ in range(config.max_planes):
        readings = np.flatnonzero((box > 0) & ~on_planes[in_box])
        if len(readings) < 100:
            break
        pick = readings[rng.integers(len(readings), size=1000)]
        v, u = np.divmod(pick, box.shape[1])
        c_sample = intrinsics.back_project(u + cols.start, v + rows.start, box.flat[pick])
        plane = background_plane(c_sample, c_around, around_pixels, c_hand_vertices, config)
        if plane is None:
            break
        normal, offset = plane
        height = outer * (normal[0] * ray_x[None, :] + normal[1] * ray_y[:, None] + normal[2]) \
            + offset
        on_planes |= (outer > 0) & (np.abs(height) < _plane_tolerance(outer, config))
        off_plane = np.abs(c_around @ normal + offset) >= _plane_tolerance(c_around[:, 2], config)
        covered += int((~off_plane).sum())
        c_around = c_around[off_plane]
    if not on_planes.any() or covered < config.plane_min_cover * around_pixels:
        return None
    mask = np.zeros(depth_m.shape, bool)
    mask[outer_rows, outer_cols] = on_planes
    return mask


def _box_readings(depth_m: np.ndarray, intrinsics: CameraIntrinsics, rows: slice, cols: slice
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pixel rows and columns of the readings in the box's pixels, and their (N, 3)
    camera-frame points."""
    v, u = np.nonzero(depth_m[rows, cols] > 0)
    v, u = v + rows.start, u + cols.start
    return v, u, intrinsics.back_project(u, v, depth_m[v, u].astype(np.float64))


def object_readings(depth_m: np.ndarray, intrinsics: CameraIntrinsics, c_T_w: np.ndarray,
                    mirrored: bool, c_hand_vertices: np.ndarray,
                    image_rgb: np.ndarray | None, config: DepthFusionConfig,
                    background: np.ndarray | None = None) -> np.ndarray:
    """(H, W) bool: the readings that are the object's (module doc). c_T_w: the hand's
    camera-from-wrist (of the mirrored frame for a left hand); background: the
    background_readings mask, which are not the object's."""
    rows, cols = _box_pixels(c_T_w, mirrored, intrinsics)
    v, u, c_points = _box_readings(depth_m, intrinsics, rows, cols)
    w_T_c = np.linalg.inv(c_T_w)
    w_points = c_points @ w_T_c[:3, :3].T + w_T_c[:3, 3]
    if mirrored:
        w_points = w_points @ MIRROR_WRIST
    keep = ((np.abs((w_points - NORM_CENTER_W) / NORM_HALF_SIZE_M) <= 1.0).all(1)
            & (w_points[:, 0] > config.arm_plane_m))
    if background is not None:
        keep &= ~background[v, u]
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


def background_plane(c_points: np.ndarray, c_around: np.ndarray, around_pixels: int,
                     c_hand_vertices: np.ndarray, config: DepthFusionConfig
                     ) -> tuple[np.ndarray, float] | None:
    """The plane (unit normal, offset: n . x + offset = 0, the camera on its positive side) of a
    wall or table top behind the hand, or None. c_points (N, 3): a sample of the box's readings.
    It is the RANSAC plane with the most of them, if it holds plane_min_share of them, reads
    on plane_min_cover_each of the around_pixels pixels around the box (c_around: their
    readings), and has the hand clear of it on the camera's side."""
    if len(c_points) < 100 or around_pixels == 0 or len(c_hand_vertices) == 0 or \
            len(c_around) < config.plane_min_cover_each * around_pixels:
        return None  # around_pixels 0: the box fills the image, nothing tells a wall
    rng = np.random.default_rng(0)
    a, b, c = (c_points[rng.integers(len(c_points), size=config.plane_hypotheses)]
               for _ in range(3))
    normals = np.cross(b - a, c - a)
    length = np.linalg.norm(normals, axis=1)
    normals, a = normals[length > 1e-9] / length[length > 1e-9, None], a[length > 1e-9]
    if len(normals) == 0:
        return None
    offsets = -(normals * a).sum(1)
    hits = np.abs(c_points @ normals.T + offsets) < _plane_tolerance(c_points[:, 2:], config)
    best = int(hits.sum(0).argmax())
    if hits[:, best].sum() < config.plane_min_share * len(c_points):
        return None
    inliers = c_points[hits[:, best]]
    centroid = inliers.mean(0)  # least squares on the inliers: the covariance's least axis
    normal = np.linalg.eigh(np.cov((inliers - centroid).T))[1][:, 0]
    offset = -float(normal @ centroid)
    if offset < 0:
        normal, offset = -normal, -offset
    around = np.abs(c_around @ normal + offset) < _plane_tolerance(c_around[:, 2], config)
    if around.sum() < config.plane_min_cover_each * around_pixels or \
            np.median(c_hand_vertices @ normal + offset) < config.plane_hand_clearance_m:
        return None
    return normal, offset


def _plane_tolerance(z_m: np.ndarray, config: DepthFusionConfig) -> np.ndarray:
    """Metres, the shape of z_m: how far from a plane its readings at depths z_m may lie."""
    return config.plane_tolerance_m + config.plane_tolerance_per_m2 * z_m ** 2


def _around(rows: slice, cols: slice, shape: tuple[int, int]) -> tuple[slice, slice]:
    """The box's pixels grown by half their size on every side, clipped to the image."""
    dv, du = (rows.stop - rows.start) // 2, (cols.stop - cols.start) // 2
    return (slice(max(rows.start - dv, 0), min(rows.stop + dv, shape[0])),
            slice(max(cols.start - du, 0), min(cols.stop + du, shape[1])))


def _readings_around(depth_m: np.ndarray, intrinsics: CameraIntrinsics, rows: slice,
                     cols: slice, outer_rows: slice, outer_cols: slice, stride: int = 4
                     ) -> tuple[np.ndarray, int]:
    """The (N, 3) camera-frame readings on every stride-th pixel of the outer rectangle (_around)
    outside the box's pixels, and the number of those pixels."""
    v, u = np.mgrid[outer_rows.start:outer_rows.stop:stride,
                    outer_cols.start:outer_cols.stop:stride]
    around = ~((v >= rows.start) & (v < rows.stop) & (u >= cols.start) & (u < cols.stop))
    v, u = v[around], u[around]
    z = depth_m[v, u].astype(np.float64)
    return intrinsics.back_project(u[z > 0], v[z > 0], z[z > 0]), len(z)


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
                         config: DepthFusionConfig = DepthFusionConfig(),
                         background: np.ndarray | None = None) -> np.ndarray:
    """The meshing grid (normalized frame, indexed [x, y, z], normalized units) with the depth
    fused in. c_T_w: the hand's camera-from-wrist (of the mirrored frame for a left hand);
    image_rgb: the colour image, which tells skin from object next to the fingers;
    background: the background_readings mask (not the object's; they still carve)."""
    is_object = object_readings(depth_m, intrinsics, c_T_w, mirrored, c_hand_vertices,
                                image_rgb, config, background)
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
