"""Metric hand placement from an aligned depth image, on top of the RGB keypoint fit.

The keypoint fit (hand_fit.py) cannot tell a small near hand from a large far one, and
MediaPipe's metric keypoints tell the size only to some 10-20%. The depth at the palm's
keypoints (wrist, thumb base and the four knuckles: rigid, and seldom bent away from the
camera) fixes the hand's translation and scale, and corrects its rotation:
1. Each keypoint's reading is the median of the valid depths in a small window around its
   pixel (holes and single flying pixels drop out).
2. The camera sees the skin in front of the joint: the joint lies the finger's radius (measured
   on the hand mesh at rest, times the hand's scale) behind the reading, on the pixel's ray.
3. Robust start: the scale k about the camera centre (which keeps every projection) that is
   the median of the ratios observed / predicted over all keypoints; palm readings farther
   than `inlier_m` from the scaled model are outliers (a keypoint hidden by the object, on
   the background, a hole).
4. A similarity (rotation, translation, scale; Umeyama) takes the model's palm keypoints onto
   the back-projected inliers, iterated with the inliers and the radii at the new scale. With
   fewer than `min_inliers` palm keypoints seen, the least-squares k of the agreeing keypoints
   (any of the 21) alone; the same when the similarity would move the reprojected keypoints
   by more than `max_reprojection_px` (the depth then disagrees with the 2D keypoints).
The articulation stays the keypoint fit's.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ihoi_core.hand_fit import HandFit, reprojection_error
from ihoi_core.hand_model import forward_kinematics_np
from ihoi_core.types import CameraIntrinsics


PALM = (0, 1, 5, 9, 13, 17)  # wrist, thumb CMC, the four knuckles (MediaPipe order)


@dataclass(frozen=True)
class DepthFitConfig:
    """Settings of the depth placement."""

    window_px: int = 5  # side of the window whose median valid depth is a keypoint's reading
    inlier_m: float = 0.025  # readings farther than this from the model's are outliers
    min_inliers: int = 3  # fewer palm keypoints agreeing: keep the RGB fit
    iterations: int = 4  # inlier / similarity rounds
    max_change: float = 0.5  # keep the RGB fit if depth changes the hand's size by more
    # the palm's rotation from depth is dropped (scale about the camera only) if it moves the
    # reprojected keypoints by more than this on average: the 2D keypoints disagree with it
    max_reprojection_px: float = 15.0


@dataclass
class DepthPlacement:
    """What the depth did to one fit."""

    fit: HandFit  # the placed fit (the input fit if depth was not used)
    used: bool
    factor: float  # the hand's new scale over the RGB fit's (1 if not used)
    inliers: int  # palm keypoints that agreed with the model
    note: str  # why depth was not used, or ''


@lru_cache(maxsize=1)
def skin_radii() -> np.ndarray:
    """(21,) metres at scale 1: distance from each keypoint to the nearest skin of the hand
    mesh at rest (the finger's radius; what the camera sees is that much in front)."""
    from ihoi_core.hand_mesh import hand_mesh
    w_vertices = hand_mesh().pose_np(np.zeros((15, 3)), 1.0)
    _, w_keypoints = forward_kinematics_np(np.zeros((15, 3)))
    distances = np.linalg.norm(w_vertices[None] - w_keypoints[:, None], axis=2)
    return distances.min(1)


def keypoint_readings(depth_m: np.ndarray, uv: np.ndarray, window_px: int) -> np.ndarray:
    """(N,) median valid depth (metres) in a window_px square around each pixel uv (N, 2);
    NaN where the window has no reading or lies outside the image."""
    h, w = depth_m.shape
    half = window_px // 2
    out = np.full(len(uv), np.nan)
    for i, (u, v) in enumerate(np.round(uv).astype(np.int64)):
        if not (0 <= u < w and 0 <= v < h):
            continue
        patch = depth_m[max(v - half, 0):v + half + 1, max(u - half, 0):u + half + 1]
        patch = patch[patch > 0]
        if len(patch):
            out[i] = float(np.median(patch))
    return out


def similarity(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(s, R, t) minimizing |s R src + t - dst| over the points (N, 3) (Umeyama)."""
    src_c, dst_c = src.mean(0), dst.mean(0)
    a, b = src - src_c, dst - dst_c
    u, sigma, vt = np.linalg.svd(b.T @ a)
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    R = u @ d @ vt
    s = float(np.trace(np.diag(sigma) @ d) / (a * a).sum())
    return s, R, dst_c - s * R @ src_c


def place_with_depth(fit: HandFit, depth_m: np.ndarray, keypoints_2d: np.ndarray,
                     intrinsics: CameraIntrinsics,
                     config: DepthFitConfig = DepthFitConfig()) -> DepthPlacement:
    """The fit moved and scaled so that its palm meets the depth readings at the detected
    keypoints (21, 2) pixels; depth_m: (H, W) metres, 0 = no reading."""
    uv = np.asarray(keypoints_2d, np.float64)
    observed = keypoint_readings(depth_m, uv, config.window_px)
    palm = np.zeros(21, bool)
    palm[list(PALM)] = True
    ok = palm & np.isfinite(observed)
    radii = skin_radii()
    predicted = fit.c_keypoints[:, 2] - fit.scale * radii
    if ok.sum() < config.min_inliers or not (predicted[ok] > 0).all():
        return DepthPlacement(fit, False, 1.0, 0, f'{int(ok.sum())} of {len(PALM)} palm '
                              'keypoints have a depth reading')
    seen = np.isfinite(observed) & (predicted > 0)  # all keypoints: a robust start
    k = float(np.median(observed[seen] / predicted[seen]))
    inliers = ok & (np.abs(observed - k * predicted) < config.inlier_m)
    rays = np.stack([(uv[:, 0] - intrinsics.cx) / intrinsics.fx,
                     (uv[:, 1] - intrinsics.cy) / intrinsics.fy, np.ones(len(uv))], 1)
    scale, c_R, c_t = k, np.eye(3), np.zeros(3)  # the similarity taking the fit's hand on
    for _ in range(config.iterations):
        if inliers.sum() < config.min_inliers:  # the palm is hidden: the scale k alone
            return _scaled_about_camera(fit, predicted, observed, seen, k, intrinsics, uv,
                                        config)
        c_observed = rays * (observed + fit.scale * scale * radii)[:, None]  # joints
        scale, c_R, c_t = similarity(fit.c_keypoints[inliers], c_observed[inliers])
        c_moved = scale * fit.c_keypoints @ c_R.T + c_t
        inliers = ok & (np.linalg.norm(np.nan_to_num(c_observed) - c_moved, axis=1)
                        < config.inlier_m)
    if not abs(scale - 1.0) <= config.max_change:
        return DepthPlacement(fit, False, 1.0, int(inliers.sum()),
                              f'depth would scale the hand by {scale:.2f}')
    c_T_w = np.eye(4)
    c_T_w[:3, :3] = c_R @ fit.c_T_w[:3, :3]
    c_T_w[:3, 3] = scale * c_R @ fit.c_T_w[:3, 3] + c_t
    c_keypoints = scale * fit.c_keypoints @ c_R.T + c_t
    moved_px = float(np.linalg.norm(intrinsics.project(c_keypoints)
                                    - intrinsics.project(fit.c_keypoints), axis=1).mean())
    if moved_px > config.max_reprojection_px:
        return _scaled_about_camera(fit, predicted, observed, seen, k, intrinsics, uv, config)
    placed = HandFit(fit.articulation, fit.scale * scale, c_T_w, c_keypoints,
                     reprojection_error(intrinsics, c_keypoints, uv))
    return DepthPlacement(placed, True, scale, int(inliers.sum()), '')


def _scaled_about_camera(fit: HandFit, predicted: np.ndarray, observed: np.ndarray,
                         seen: np.ndarray, k: float, intrinsics: CameraIntrinsics,
                         uv: np.ndarray, config: DepthFitConfig) -> DepthPlacement:
    """The fit scaled about the camera centre by the least-squares k of the keypoints (any of
    the 21) that agree with it: the placement when too few palm keypoints are seen."""
    inliers = seen
    for _ in range(config.iterations):
        inliers = seen & (np.abs(observed - k * predicted) < config.inlier_m)
        if inliers.sum() < 2 * config.min_inliers:
            return DepthPlacement(fit, False, 1.0, int(inliers.sum()),
                                  f'{int(inliers.sum())} keypoints agree with the hand')
        p, o = predicted[inliers], observed[inliers]
        k = float(p @ o / (p @ p))
    if not abs(k - 1.0) <= config.max_change:
        return DepthPlacement(fit, False, 1.0, int(inliers.sum()),
                              f'depth would scale the hand by {k:.2f}')
    c_T_w = fit.c_T_w.copy()
    c_T_w[:3, 3] *= k
    placed = HandFit(fit.articulation, fit.scale * k, c_T_w, fit.c_keypoints * k,
                     fit.reprojection_error_px)
    return DepthPlacement(placed, True, k, int(inliers.sum()), '')
