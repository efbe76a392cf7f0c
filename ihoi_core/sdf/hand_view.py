"""The hand's view for the object network: its pose, its image crop, and the right-hand view.

The network knows right hands only. A left hand is seen in a mirrored camera
(c' = M c, M = diag(-1, 1, 1); the image flipped left-right, cx' = W - cx), where it is a right
hand with c'_T_w = [M R Z | M t] (Z = diag(1, 1, -1), as hand_fit.py); the predicted mesh is
mapped back with Z and the real c_T_w, and its faces are reversed.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ihoi_core.hand_model import forward_kinematics
from ihoi_core.sdf.crop import box_around, crop_image, crop_intrinsics, project
from ihoi_core.types import HandResult

MIRROR_CAMERA = np.diag([-1.0, 1.0, 1.0])
MIRROR_WRIST = np.diag([1.0, 1.0, -1.0])


@dataclass
class Pose:
    """A hand pose to condition on (numpy)."""

    articulation: np.ndarray  # (15, 3) radians
    scale: float
    c_T_w: np.ndarray  # (4, 4)

    def scaled_about_camera(self, k: float) -> 'Pose':
        """The hand k times as large and as far from the camera centre: every projection of
        its keypoints stays."""
        c_T_w = np.array(self.c_T_w, np.float64)
        c_T_w[:3, 3] *= k
        return Pose(self.articulation, float(self.scale) * k, c_T_w)


def model_keypoints_c(poses: list[Pose]) -> list[np.ndarray]:
    """(21, 3) camera-frame metres per pose: the hand model's keypoints (one FK call)."""
    art = torch.as_tensor(np.stack([p.articulation for p in poses]), dtype=torch.float64)
    scale = torch.as_tensor([p.scale for p in poses], dtype=torch.float64)
    _, w_keypoints = forward_kinematics(art, scale)
    return [w_kp @ p.c_T_w[:3, :3].T + p.c_T_w[:3, 3]
            for p, w_kp in zip(poses, w_keypoints.numpy())]


def model_keypoints_uv(poses: list[Pose], Ks: list[np.ndarray]) -> list[np.ndarray]:
    """(21, 2) pixels per pose: the hand model's keypoints projected with its K."""
    return [project(K, c_kp) for K, c_kp in zip(Ks, model_keypoints_c(poses))]


def hand_crop(image: np.ndarray, K: np.ndarray, pose: Pose, crop_size: int, crop_scale: float,
              scale_factor: float = 1.0, shift: tuple[float, float] = (0.0, 0.0),
              uv: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The encoder's input for one hand: (S, S, 3) uint8 crop and its (3, 3) intrinsics. The box
    is around the pose's projected model keypoints uv (computed if not given)."""
    if uv is None:
        uv = model_keypoints_uv([pose], [K])[0]
    box = box_around(uv, crop_scale, scale_factor=scale_factor, shift=shift)
    return crop_image(image, box, crop_size), crop_intrinsics(K, box, crop_size)


def right_hand_pose(hand: HandResult) -> tuple[Pose, bool]:
    """The hand's pose in the view where it is a right hand (see module doc), and whether that
    view is mirrored (a left hand)."""
    pose = Pose(np.asarray(hand.articulation, np.float32), float(hand.scale),
                np.asarray(hand.c_T_w, np.float64))
    if hand.handedness != 'left':
        return pose, False
    c_T_w = np.eye(4)
    c_T_w[:3, :3] = MIRROR_CAMERA @ pose.c_T_w[:3, :3] @ MIRROR_WRIST
    c_T_w[:3, 3] = MIRROR_CAMERA @ pose.c_T_w[:3, 3]
    return Pose(pose.articulation, pose.scale, c_T_w), True


def right_hand_view(image_rgb: np.ndarray, K: np.ndarray, hand: HandResult
                    ) -> tuple[np.ndarray, np.ndarray, Pose, bool]:
    """The image, intrinsics and pose in which the hand is a right hand (see module doc)."""
    pose, mirrored = right_hand_pose(hand)
    if not mirrored:
        return image_rgb, np.asarray(K, np.float64), pose, False
    flipped = np.ascontiguousarray(image_rgb[:, ::-1])
    K_flip = np.array(K, np.float64, copy=True)
    K_flip[0, 2] = image_rgb.shape[1] - K_flip[0, 2]
    return flipped, K_flip, pose, True
