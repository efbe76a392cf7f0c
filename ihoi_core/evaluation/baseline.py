"""The no-learning floor: an ellipsoid fitted between the fingertips and the palm.

In the hand's wrist frame: the fingertips and a palm point (the centre of the wrist and the four
finger knuckles, 1 cm out of the palm) give a centre (their mean) and principal axes (their PCA);
the semi-axes are 1.2 x the standard deviation along each axis less a finger radius (8 mm),
clipped to [1 cm, 6 cm]. It uses the same hand pose as the learned models and nothing else.
"""
from __future__ import annotations

import numpy as np
import trimesh

from ihoi_core.sdf.hand_view import Pose
from ihoi_core.hand_model import forward_kinematics_np

_TIPS = (4, 8, 12, 16, 20)
_PALM = (0, 5, 9, 13, 17)
_FINGER_RADIUS_M = 0.008


def primitive_mesh(pose: Pose, subdivisions: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Closed ellipsoid mesh in the camera frame: (V, 3) float32 metres, (F, 3) int32."""
    _, w_kp = forward_kinematics_np(pose.articulation, pose.scale)
    palm = w_kp[list(_PALM)].mean(0) + np.array([0.0, 0.0, -0.01])  # the palm faces -z
    points = np.vstack([w_kp[list(_TIPS)], palm])
    centre = points.mean(0)
    _, sv, vt = np.linalg.svd(points - centre, full_matrices=False)
    std = sv / np.sqrt(len(points))
    semi = np.clip(1.2 * std - _FINGER_RADIUS_M, 0.01, 0.06)
    sphere = trimesh.creation.icosphere(subdivisions, 1.0)
    w_verts = (sphere.vertices * semi) @ vt + centre
    if np.linalg.det(vt) < 0:  # a reflection would turn the faces inside out
        faces = sphere.faces[:, ::-1]
    else:
        faces = sphere.faces
    c_verts = w_verts @ pose.c_T_w[:3, :3].T + pose.c_T_w[:3, 3]
    return c_verts.astype(np.float32), np.ascontiguousarray(faces, np.int32)
