"""Evaluation samples: what `ihoi eval` keeps of each GraspSample, and the HandResult that the
object stage sees for a given conditioning pose."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ihoi_core.data.format import read_shard
from ihoi_core.hand_mesh import hand_mesh
from ihoi_core.hand_model import forward_kinematics
from ihoi_core.sdf.crop import project
from ihoi_core.training.dataset import split_shards
from ihoi_core.sdf.hand_view import Pose
from ihoi_core.types import CameraIntrinsics, HandResult


@dataclass
class EvalSample:
    """One test grasp."""

    image: np.ndarray  # (H, W, 3) uint8
    K: np.ndarray  # (3, 3)
    true_pose: Pose
    mp_pose: Pose | None  # the MediaPipe fit, if MediaPipe found the hand
    c_surface: np.ndarray  # (S, 3) true object surface points, camera frame, metres
    object_id: str
    family: str

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """The render's camera (K and image size)."""
        h, w = self.image.shape[:2]
        K = self.K
        return CameraIntrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], w, h)


def load_eval_samples(data_dir: Path, split: str, max_samples: int | None = None,
                      rng: np.random.Generator | None = None) -> list[EvalSample]:
    """The samples of a split; with max_samples, at most that many (a random subset drawn
    with rng if there are more)."""
    samples = []
    for path in split_shards(data_dir, split):
        for s in read_shard(path):
            c_T_w = s.c_T_w.astype(np.float64)
            mp = (Pose(s.mp_articulation.astype(np.float32), float(s.mp_hand_scale),
                       s.mp_c_T_w.astype(np.float64)) if bool(s.mp_detected) else None)
            c_surface = s.w_surface.astype(np.float64) @ c_T_w[:3, :3].T + c_T_w[:3, 3]
            samples.append(EvalSample(s.image, s.K.astype(np.float64),
                                      Pose(s.articulation.astype(np.float32),
                                           float(s.hand_scale), c_T_w),
                                      mp, c_surface, str(s.object_id), str(s.family)))
    return samples if max_samples is None else random_subset(samples, max_samples, rng)


def random_subset(samples: list, max_samples: int, rng: np.random.Generator) -> list:
    """Up to max_samples of samples, a random subset (in their order) if there are more."""
    if len(samples) > max_samples:
        keep = np.sort(rng.choice(len(samples), max_samples, replace=False))
        samples = [samples[i] for i in keep]
    return samples


def hand_result(pose: Pose, K: np.ndarray) -> HandResult:
    """A right HandResult for a pose: model keypoints, their projection and the posed mesh."""
    art = torch.as_tensor(pose.articulation, dtype=torch.float64)[None]
    _, w_kp = forward_kinematics(art, pose.scale)
    R, t = pose.c_T_w[:3, :3], pose.c_T_w[:3, 3]
    c_kp = w_kp[0].numpy() @ R.T + t
    mesh = hand_mesh()
    c_verts = (mesh.pose_np(pose.articulation, pose.scale) @ R.T + t).astype(np.float32)
    return HandResult('right', 1.0, np.asarray(pose.articulation), float(pose.scale),
                      np.asarray(pose.c_T_w), project(K, c_kp), c_kp, 0.0, c_verts, mesh.faces)
