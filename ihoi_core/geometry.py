"""Rotations and rigid transforms, in numpy and torch.

Conventions: `a_T_b` is a (..., 4, 4) homogeneous transform mapping points in frame b to frame a;
`a_R_b` its rotation part. Axis-angle vectors are (..., 3), angle = norm, in radians.
"""
from __future__ import annotations

import numpy as np
import torch


def axis_angle_to_matrix(axis_angle: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula. axis_angle: (..., 3) radians -> (..., 3, 3).

    Uses a Taylor expansion near zero so gradients stay finite at the rest pose.
    """
    theta2 = (axis_angle * axis_angle).sum(-1, keepdim=True)  # (..., 1)
    theta = torch.sqrt(theta2.clamp_min(1e-12))
    small = theta2 < 1e-8
    sin_term = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    cos_term = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / theta2.clamp_min(1e-12))
    x, y, z = axis_angle.unbind(-1)
    zero = torch.zeros_like(x)
    skew = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1)
    skew = skew.reshape(axis_angle.shape[:-1] + (3, 3))
    eye = torch.eye(3, dtype=axis_angle.dtype, device=axis_angle.device).expand_as(skew)
    return eye + sin_term[..., None] * skew + cos_term[..., None] * (skew @ skew)


def matrix_to_axis_angle_np(rot: np.ndarray) -> np.ndarray:
    """Inverse of Rodrigues for (..., 3, 3) numpy rotations -> (..., 3) radians."""
    rot = np.asarray(rot, dtype=np.float64)
    cos = np.clip((np.trace(rot, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    vec = np.stack([rot[..., 2, 1] - rot[..., 1, 2],
                    rot[..., 0, 2] - rot[..., 2, 0],
                    rot[..., 1, 0] - rot[..., 0, 1]], axis=-1)
    sin = np.sin(angle)
    out = np.zeros(rot.shape[:-2] + (3,))
    regular = sin > 1e-6
    out[regular] = vec[regular] / (2.0 * sin[regular, None]) * angle[regular, None]
    near_pi = (~regular) & (angle > 1.0)
    if np.any(near_pi):  # angle ~ pi: axis from the symmetric part
        sym = (rot[near_pi] + np.eye(3)) / 2.0
        axis = np.sqrt(np.clip(np.diagonal(sym, axis1=-2, axis2=-1), 0.0, None))
        signs = np.sign(np.stack([np.ones(len(sym)), sym[:, 0, 1], sym[:, 0, 2]], -1))
        signs[signs == 0] = 1.0
        out[near_pi] = axis * signs * angle[near_pi, None]
    small = (~regular) & (~near_pi)
    out[small] = vec[small] / 2.0
    return out


def axis_angle_to_matrix_np(axis_angle: np.ndarray) -> np.ndarray:
    """Numpy Rodrigues: (..., 3) -> (..., 3, 3) float64, axis_angle_to_matrix's formula (the
    per-frame fit calls it per joint, where torch's per-call cost would dominate)."""
    axis_angle = np.asarray(axis_angle, np.float64)
    theta2 = (axis_angle * axis_angle).sum(-1)[..., None, None]
    theta = np.sqrt(np.maximum(theta2, 1e-12))
    small = theta2 < 1e-8
    sin_term = np.where(small, 1.0 - theta2 / 6.0, np.sin(theta) / theta)
    cos_term = np.where(small, 0.5 - theta2 / 24.0,
                        (1.0 - np.cos(theta)) / np.maximum(theta2, 1e-12))
    x, y, z = axis_angle[..., 0], axis_angle[..., 1], axis_angle[..., 2]
    skew = np.zeros(axis_angle.shape[:-1] + (3, 3))
    skew[..., 0, 1], skew[..., 0, 2], skew[..., 1, 2] = -z, y, -x
    skew[..., 1, 0], skew[..., 2, 0], skew[..., 2, 1] = z, -y, x
    return np.eye(3) + sin_term * skew + cos_term * (skew @ skew)


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def make_transform(rot: np.ndarray, trans: np.ndarray) -> np.ndarray:
    """(3, 3) rotation and (3,) translation -> (4, 4) transform."""
    out = np.eye(4)
    out[:3, :3] = rot
    out[:3, 3] = trans
    return out


def transform_points(a_T_b: np.ndarray, b_points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform to (N, 3) points in frame b; returns (N, 3) points in frame a."""
    return b_points @ a_T_b[:3, :3].T + a_T_b[:3, 3]


def invert_transform(a_T_b: np.ndarray) -> np.ndarray:
    """Inverse of a rigid (4, 4) transform: returns b_T_a."""
    out = np.eye(4)
    out[:3, :3] = a_T_b[:3, :3].T
    out[:3, 3] = -a_T_b[:3, :3].T @ a_T_b[:3, 3]
    return out


def kabsch(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Best rotation R and translation t with dst ~ src @ R.T + t. src, dst: (N, 3)."""
    src_mean, dst_mean = src.mean(0), dst.mean(0)
    cov = (dst - dst_mean).T @ (src - src_mean)
    u, _, vt = np.linalg.svd(cov)
    fix = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    rot = u @ fix @ vt
    return rot, dst_mean - rot @ src_mean


def quaternion_xyzw_from_matrix(rot: np.ndarray) -> np.ndarray:
    """(3, 3) rotation -> (4,) quaternion in ROS order (x, y, z, w)."""
    m = np.asarray(rot, dtype=np.float64)
    trace = np.trace(m)
    if trace > 0:
        s = np.sqrt(trace + 1.0) * 2
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    q = np.array(q)
    return q / np.linalg.norm(q)
