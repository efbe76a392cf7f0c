"""Metric hand placement from an aligned depth image, on top of the RGB keypoint fit.

The keypoint fit (hand_fit.py) leaves one ambiguity: scaling the whole posed hand about the
camera centre by k (scale k s, translation k t) keeps every projection, so the 2D keypoints
cannot tell a small near hand from a large far one. The depth fixes k:
1. Each keypoint's reading is the median of the valid depths in a small window around its
   pixel (holes and single flying pixels drop out).
2. The model predicts what the camera sees there: the skin in front of the joint, at the
   keypoint's depth minus the finger's radius (measured on the hand mesh at rest), all times k.
3. k is the median of the per-keypoint ratios observed / predicted, then the least-squares k of
   the inliers (readings within `inlier_m` of the model's depth ordering), iterated: keypoints
   hidden behind the object, on another surface or on the background are outliers.
The articulation stays the keypoint fit's; the reprojection error does not change.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ihoi_core.hand_fit import HandFit
from ihoi_core.hand_model import forward_kinematics_np


@dataclass(frozen=True)
class DepthFitConfig:
    """Settings of the depth placement."""

    window_px: int = 5  # side of the window whose median valid depth is a keypoint's reading
    inlier_m: float = 0.012  # readings farther than this from the model's are outliers
    min_inliers: int = 6  # fewer inlier keypoints: keep the RGB fit
    iterations: int = 3  # inlier / least-squares rounds
    max_change: float = 0.5  # keep the RGB fit if depth moves the hand by more than this share


@dataclass
class DepthPlacement:
    """What the depth did to one fit."""

    fit: HandFit  # the placed fit (the input fit if depth was not used)
    used: bool
    factor: float  # k, the scale of the hand about the camera centre (1 if not used)
    inliers: int  # keypoints that agreed with the model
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


def robust_factor(predicted: np.ndarray, observed: np.ndarray, config: DepthFitConfig
                  ) -> tuple[float, np.ndarray] | None:
    """k minimizing |observed - k predicted| over the inliers, and the inlier mask; None when
    too few readings agree. predicted, observed: (N,) metres (observed NaN = no reading)."""
    ok = np.isfinite(observed) & (predicted > 0)
    if ok.sum() < config.min_inliers:
        return None
    k = float(np.median(observed[ok] / predicted[ok]))
    inliers = ok
    for _ in range(config.iterations):
        inliers = ok & (np.abs(observed - k * predicted) < config.inlier_m)
        if inliers.sum() < config.min_inliers:
            return None
        p, o = predicted[inliers], observed[inliers]
        k = float(p @ o / (p @ p))
    return k, inliers


def place_with_depth(fit: HandFit, depth_m: np.ndarray, keypoints_2d: np.ndarray,
                     config: DepthFitConfig = DepthFitConfig()) -> DepthPlacement:
    """The fit scaled about the camera centre so that its skin meets the depth readings at the
    detected keypoints (21, 2) pixels; depth_m: (H, W) metres, 0 = no reading."""
    observed = keypoint_readings(depth_m, np.asarray(keypoints_2d, np.float64), config.window_px)
    predicted = fit.c_keypoints[:, 2] - fit.scale * skin_radii()
    solved = robust_factor(predicted, observed, config)
    if solved is None:
        valid = int(np.isfinite(observed).sum())
        return DepthPlacement(fit, False, 1.0, 0, f'{valid} of 21 keypoints have a depth '
                              'reading that agrees with the hand')
    k, inliers = solved
    if not abs(k - 1.0) <= config.max_change:
        return DepthPlacement(fit, False, 1.0, int(inliers.sum()),
                              f'depth would scale the hand by {k:.2f}')
    c_T_w = fit.c_T_w.copy()
    c_T_w[:3, 3] *= k
    placed = HandFit(fit.articulation, fit.scale * k, c_T_w, fit.c_keypoints * k,
                     fit.reprojection_error_px)
    return DepthPlacement(placed, True, k, int(inliers.sum()), '')
