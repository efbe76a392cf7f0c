"""Fit the hand model to detected keypoints: articulation, scale and camera-from-wrist pose.

1. Left hands are mirrored (camera x negated) so that the right-hand model fits them.
2. Scale: ratio of the detected metric palm spans (wrist to knuckles) to the model's.
3. Wrist rotation: Kabsch between the model's and the detected palm keypoints.
4. Articulation: analytic inverse kinematics, joint by joint from the wrist to the tips: each
   joint rotates its bone onto the detected bone direction (the shortest rotation for knuckles,
   flexion only for the hinges), clipped to the plausible ranges. Twist is not observable: zero.
5. Translation: linear least squares on the 2D keypoints with the camera intrinsics, then
   OpenCV's iterative PnP refines rotation and translation on all 21 reprojections.
The detected 3D keypoints fix the hand's shape; the 2D keypoints and intrinsics place it.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ihoi_core.geometry import axis_angle_to_matrix_np, kabsch, make_transform
from ihoi_core.hand_model import (HAND_LENGTH_M, PARENTS, articulation_limits,
                                  default_skeleton, forward_kinematics_np)
from ihoi_core.types import CameraIntrinsics

PALM_KEYPOINTS = (0, 5, 9, 13, 17)  # wrist and the four knuckles (MediaPipe order)
# For each articulated joint (MANO order): (keypoint at the joint, keypoint at its child, DOF).
_JOINT_KEYPOINTS = {1: (5, 6, 2), 2: (6, 7, 1), 3: (7, 8, 1), 4: (9, 10, 2), 5: (10, 11, 1),
                    6: (11, 12, 1), 7: (17, 18, 2), 8: (18, 19, 1), 9: (19, 20, 1),
                    10: (13, 14, 2), 11: (14, 15, 1), 12: (15, 16, 1), 13: (1, 2, 2),
                    14: (2, 3, 2), 15: (3, 4, 1)}
MIRROR_CAMERA = np.diag([-1.0, 1.0, 1.0])  # camera-frame reflection between left and right hands
MIRROR_WRIST = np.diag([1.0, 1.0, -1.0])  # wrist-frame reflection (hand_model.mirror_wrist_points)


@dataclass(frozen=True)
class HandFitConfig:
    """Settings of the keypoint fit."""

    pnp_refine: bool = True  # refine rotation and translation by iterative PnP on the 2D keypoints
    min_scale: float = 0.6  # smallest hand scale accepted (0.6 = 11 cm hand, a child's)
    max_scale: float = 1.5  # largest hand scale accepted
    # The operator's hand length (wrist crease to middle fingertip, metres), if known: the fit
    # uses it instead of the size estimated from MediaPipe's metric keypoints. It gives the
    # object network the right hand size; the fitted depth does not improve, as its error comes
    # from the 2D keypoints (docs/evaluation.md). None: estimate the size.
    hand_length_m: float | None = None

    def __post_init__(self):
        if self.hand_length_m is not None and not 0.0 < self.hand_length_m <= 0.4:
            raise ValueError('hand_length_m is the hand length in metres (wrist to middle '
                             f'fingertip, about 0.19 for an adult), got {self.hand_length_m}')


@dataclass
class HandFit:
    """A fitted hand, in the frames of the hand that was seen (left hands un-mirrored)."""

    articulation: np.ndarray  # (15, 3) radians, right-hand model (mirrored for a left hand)
    scale: float
    c_T_w: np.ndarray  # (4, 4) camera-from-wrist; for a left hand its wrist frame is mirrored
    c_keypoints: np.ndarray  # (21, 3) camera frame, metres
    reprojection_error_px: float


_SKELETON = default_skeleton()
_OFFSETS = _SKELETON.offsets.numpy().astype(np.float64)
_REST_ROT = _SKELETON.rest_rot.numpy().astype(np.float64)
_LOWER, _UPPER = articulation_limits()
_, _REST_KEYPOINTS = forward_kinematics_np(np.zeros((15, 3)))
# Palm spans measure the hand's size: long and rigid, so keypoint noise barely biases them
# (short finger bones lengthen under keypoint noise).
_PALM_SPANS = ((0, 5), (0, 9), (0, 13), (0, 17), (5, 17))
_REST_PALM_LENGTH = sum(np.linalg.norm(_REST_KEYPOINTS[b] - _REST_KEYPOINTS[a])
                        for a, b in _PALM_SPANS)


def hand_scale(world_keypoints: np.ndarray) -> float:
    """Hand scale from metric keypoints (21, 3): summed palm spans over the model's."""
    length = sum(np.linalg.norm(world_keypoints[b] - world_keypoints[a]) for a, b in _PALM_SPANS)
    return float(length / _REST_PALM_LENGTH)


def inverse_kinematics(w_keypoints: np.ndarray) -> np.ndarray:
    """Articulation (15, 3) whose bones point along the keypoints (21, 3), wrist frame, scale 1."""
    articulation = np.zeros((15, 3))
    w_R = [np.eye(3)] + [None] * 15
    w_t = [np.zeros(3)] + [None] * 15
    for j in range(1, 16):
        p = PARENTS[j]
        w_t[j] = w_t[p] + w_R[p] @ _OFFSETS[j]
        frame = w_R[p] @ _REST_ROT[j]  # the joint's frame at zero articulation
        kp_joint, kp_child, dof = _JOINT_KEYPOINTS[j]
        bone = w_keypoints[kp_child] - w_keypoints[kp_joint]
        d = frame.T @ bone / max(np.linalg.norm(bone), 1e-9)
        lo, hi = _LOWER[j - 1], _UPPER[j - 1]
        if dof == 2:  # the shortest rotation taking the bone (+x) onto d: axis in the y-z plane
            axis = np.array([0.0, -d[2], d[1]])
            sin = np.linalg.norm(axis)
            angle = np.arctan2(sin, d[0])
            aa = axis / sin * angle if sin > 1e-9 else np.zeros(3)
        else:  # a hinge: flexion about y only
            aa = np.array([0.0, np.arctan2(-d[2], d[0]), 0.0])
        articulation[j - 1] = np.clip(aa, lo, hi)
        w_R[j] = frame @ axis_angle_to_matrix_np(articulation[j - 1])
    return articulation


def posed_keypoints(articulation: np.ndarray, scale: float, c_T_w: np.ndarray,
                    left: bool) -> np.ndarray:
    """(21, 3) camera-frame keypoints of a fitted hand (c_T_w maps a left hand's mirrored frame)."""
    _, w_keypoints = forward_kinematics_np(articulation, scale)
    if left:
        w_keypoints = w_keypoints @ MIRROR_WRIST
    return w_keypoints @ c_T_w[:3, :3].T + c_T_w[:3, 3]


def reprojection_error(intr: CameraIntrinsics, c_keypoints: np.ndarray, uv: np.ndarray) -> float:
    """Mean pixel distance between projected keypoints (21, 3) and detected ones (21, 2)."""
    return float(np.linalg.norm(intr.project(c_keypoints) - uv, axis=1).mean())




def _solve_translation(intr: CameraIntrinsics, c_offsets: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Translation t minimizing the (linearized) reprojection of c_offsets + t onto uv."""
    du, dv = uv[:, 0] - intr.cx, uv[:, 1] - intr.cy
    n = len(uv)
    a = np.zeros((2 * n, 3))
    b = np.zeros(2 * n)
    a[:n, 0], a[:n, 2] = intr.fx, -du
    b[:n] = du * c_offsets[:, 2] - intr.fx * c_offsets[:, 0]
    a[n:, 1], a[n:, 2] = intr.fy, -dv
    b[n:] = dv * c_offsets[:, 2] - intr.fy * c_offsets[:, 1]
    t, *_ = np.linalg.lstsq(a, b, rcond=None)
    return t


def fit_hand(keypoints_2d: np.ndarray, world_keypoints: np.ndarray, handedness: str,
             intrinsics: CameraIntrinsics, config: HandFitConfig = HandFitConfig()) -> HandFit:
    """Fit the model to one detection.

    keypoints_2d: (21, 2) pixels; world_keypoints: (21, 3) metres in camera-aligned axes (any
    origin), MediaPipe order; handedness: 'right' or 'left' (non-mirrored camera).
    """
    left = handedness == 'left'
    uv = np.asarray(keypoints_2d, np.float64).copy()
    c_shape = np.asarray(world_keypoints, np.float64).copy()
    if left:  # mirror the observation so the right-hand model fits it
        uv[:, 0] = 2.0 * intrinsics.cx - uv[:, 0]
        c_shape = c_shape @ MIRROR_CAMERA
    if config.hand_length_m:
        scale = float(config.hand_length_m) / HAND_LENGTH_M
    else:
        scale = float(np.clip(hand_scale(c_shape), config.min_scale, config.max_scale))
    c_R_w, _ = kabsch(_REST_KEYPOINTS[list(PALM_KEYPOINTS)] * scale, c_shape[list(PALM_KEYPOINTS)])
    w_observed = (c_shape - c_shape[0]) @ c_R_w / scale  # wrist frame, scale 1
    articulation = inverse_kinematics(w_observed)
    _, w_keypoints = forward_kinematics_np(articulation, scale)
    c_t_w = _solve_translation(intrinsics, w_keypoints @ c_R_w.T, uv)
    if config.pnp_refine and c_t_w[2] > 0:
        rvec, _ = cv2.Rodrigues(c_R_w)
        tvec = c_t_w.reshape(3, 1).copy()
        ok, rvec, tvec = cv2.solvePnP(w_keypoints, uv, intrinsics.K, None, rvec, tvec,
                                      useExtrinsicGuess=True, flags=cv2.SOLVEPNP_ITERATIVE)
        tvec = np.asarray(tvec, np.float64).reshape(3)
        if ok and tvec[2] > 0:
            c_R_w, c_t_w = cv2.Rodrigues(rvec)[0], tvec
    c_keypoints = w_keypoints @ c_R_w.T + c_t_w
    error = reprojection_error(intrinsics, c_keypoints, uv)
    c_T_w = make_transform(c_R_w, c_t_w)
    if left:  # back to the hand that was seen: reflect the camera, keep a proper rotation
        c_T_w = make_transform(MIRROR_CAMERA @ c_R_w @ MIRROR_WRIST, MIRROR_CAMERA @ c_t_w)
        c_keypoints = c_keypoints @ MIRROR_CAMERA
    return HandFit(articulation, scale, c_T_w, c_keypoints, error)
