"""The project's own articulated hand: skeleton, forward kinematics and keypoints.

A right hand, canonical in its *wrist frame* (metres):
  +x from the wrist towards the middle-finger knuckle (along the hand),
  +y towards the thumb side (radial),
  +z = x cross y, out of the back of the hand (dorsal); the palm faces -z.
In every finger joint's local frame the bone runs along +x, flexion (curling towards the palm) is a
positive rotation about +y and abduction (spreading) a rotation about +z, so the 45 articulation
parameters (15 joints x axis-angle, MANO joint order) read like MANO's: zeros = flat open hand.

Left hands are handled by mirroring: a left hand's wrist-frame points are the right model's points
with z negated (`mirror_wrist_points`). Its wrist frame is still right-handed (x along the hand,
y towards the thumb), so its +z points out of the palm instead of the back.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import torch

from ihoi_core.geometry import axis_angle_to_matrix, axis_angle_to_matrix_np, rot_x, rot_y, rot_z

FINGERS = ('index', 'middle', 'pinky', 'ring', 'thumb')  # MANO order of the 15 joints
JOINT_NAMES = ('wrist',
               'index_mcp', 'index_pip', 'index_dip',
               'middle_mcp', 'middle_pip', 'middle_dip',
               'pinky_mcp', 'pinky_pip', 'pinky_dip',
               'ring_mcp', 'ring_pip', 'ring_dip',
               'thumb_cmc', 'thumb_mcp', 'thumb_ip')
NUM_JOINTS = 16  # wrist + 15 articulated finger joints
NUM_ARTICULATED = 15
ARTICULATION_NAMES = tuple(f'{name}_{axis}' for name in JOINT_NAMES[1:] for axis in 'xyz')
PARENTS = (-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14)
# The finger joints grouped by their distance from the wrist (1, 2, 3), for batched kinematics.
JOINTS_BY_DEPTH = ((1, 4, 7, 10, 13), (2, 5, 8, 11, 14), (3, 6, 9, 12, 15))

# 21 keypoints in MediaPipe order: wrist, then thumb, index, middle, ring, pinky (base to tip).
# Each entry is the joint at that keypoint, or -(1 + j) for the fingertip beyond joint j.
KEYPOINT_NAMES = ('wrist',
                  'thumb_cmc', 'thumb_mcp', 'thumb_ip', 'thumb_tip',
                  'index_mcp', 'index_pip', 'index_dip', 'index_tip',
                  'middle_mcp', 'middle_pip', 'middle_dip', 'middle_tip',
                  'ring_mcp', 'ring_pip', 'ring_dip', 'ring_tip',
                  'pinky_mcp', 'pinky_pip', 'pinky_dip', 'pinky_tip')
KEYPOINT_JOINTS = (0, 13, 14, 15, -16, 1, 2, 3, -4, 4, 5, 6, -7, 10, 11, 12, -13, 7, 8, 9, -10)
TIP_JOINTS = (3, 6, 9, 12, 15)  # distal joints that carry a fingertip (index, middle, pinky, ring, thumb)
# Each keypoint's row in the 16 joint origins followed by the 5 fingertips (KEYPOINT_JOINTS: -t-1
# is the tip of distal joint t).
_KEYPOINT_ROWS = [k if k >= 0 else NUM_JOINTS + TIP_JOINTS.index(-k - 1) for k in KEYPOINT_JOINTS]
# Chains of keypoint indices (MediaPipe order) from the wrist to each fingertip, for drawing.
KEYPOINT_CHAINS = ((0, 1, 2, 3, 4), (0, 5, 6, 7, 8), (0, 9, 10, 11, 12), (0, 13, 14, 15, 16),
                   (0, 17, 18, 19, 20), (5, 9, 13, 17))

# Rest skeleton at scale 1 (an adult hand, 18.6 cm from wrist to middle fingertip), wrist frame.
_KNUCKLES = {  # finger: (knuckle position, rest splay about z in degrees, 3 bone lengths)
    'index': ((0.090, 0.024, 0.0), 8.0, (0.042, 0.025, 0.022)),
    'middle': ((0.094, 0.002, 0.0), 0.0, (0.046, 0.029, 0.024)),
    'pinky': ((0.079, -0.036, 0.0), -16.0, (0.034, 0.020, 0.021)),
    'ring': ((0.088, -0.018, 0.0), -8.0, (0.043, 0.028, 0.023)),
    'thumb': ((0.020, 0.018, -0.010), 40.0, (0.044, 0.032, 0.028)),
}
# The thumb's base frame: pointing 40 deg towards the radial side, tilted 25 deg towards the palm
# and twisted -50 deg about its own axis so that flexion sweeps it across the palm (opposition).
_THUMB_REST = rot_z(np.deg2rad(40.0)) @ rot_y(np.deg2rad(25.0)) @ rot_x(np.deg2rad(-50.0))
HAND_LENGTH_M = 0.094 + 0.046 + 0.029 + 0.024  # wrist to middle fingertip at scale 1

# Plausible articulation ranges (radians), (15, 3) for (twist x, flexion y, abduction z).
_FINGER_RANGES = {'mcp': ((-0.10, 0.10), (-0.30, 1.60), (-0.35, 0.35)),
                  'pip': ((-0.05, 0.05), (0.00, 1.90), (-0.05, 0.05)),
                  'dip': ((-0.05, 0.05), (0.00, 1.40), (-0.05, 0.05))}
_THUMB_RANGES = (((-0.30, 0.30), (-0.50, 1.00), (-0.60, 0.60)),
                 ((-0.10, 0.10), (-0.20, 1.00), (-0.20, 0.20)),
                 ((-0.05, 0.05), (-0.30, 1.40), (-0.05, 0.05)))


def _rest_skeleton() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Parent-frame offsets (16, 3), rest rotations (16, 3, 3) and tip offsets (5, 3)."""
    offsets = np.zeros((NUM_JOINTS, 3))
    rest_rot = np.tile(np.eye(3), (NUM_JOINTS, 1, 1))
    tips = np.zeros((5, 3))
    for f, finger in enumerate(FINGERS):
        base, splay, lengths = _KNUCKLES[finger]
        first = 1 + 3 * f
        offsets[first] = base
        rest_rot[first] = _THUMB_REST if finger == 'thumb' else rot_z(np.deg2rad(splay))
        offsets[first + 1] = (lengths[0], 0.0, 0.0)
        offsets[first + 2] = (lengths[1], 0.0, 0.0)
        tips[f] = (lengths[2], 0.0, 0.0)
    return offsets, rest_rot, tips


def articulation_limits() -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper plausible articulation, each (15, 3) radians."""
    ranges = []
    for finger in FINGERS:
        joints = _THUMB_RANGES if finger == 'thumb' else [_FINGER_RANGES[k] for k in ('mcp', 'pip', 'dip')]
        ranges.extend(joints)
    arr = np.array(ranges)  # (15, 3, 2)
    return arr[..., 0], arr[..., 1]


def sample_articulation(rng: np.random.Generator, n: int, spread: float = 1.0) -> np.ndarray:
    """Random plausible articulations (n, 15, 3): flexion correlated along each finger."""
    lower, upper = articulation_limits()
    mid = (lower + upper) / 2
    u = rng.uniform(-0.5, 0.5, size=(n, 15, 3)) * spread
    curl = rng.uniform(0.0, 1.0, size=(n, 5, 1))  # one curl per finger, shared by its joints
    flex = lower[:, 1] + np.repeat(curl, 3, axis=1)[..., 0] * (upper[:, 1] - lower[:, 1])
    out = mid + u * (upper - lower)
    out[..., 1] = 0.7 * flex + 0.3 * out[..., 1]
    return np.clip(out, lower, upper)


def mirror_wrist_points(w_points: np.ndarray) -> np.ndarray:
    """Right-model wrist-frame points <-> left-hand wrist-frame points (negates z). (..., 3)."""
    out = np.array(w_points, copy=True)
    out[..., 2] *= -1.0
    return out


@dataclass(frozen=True)
class HandSkeleton:
    """Rest skeleton tensors at scale 1 (see module docstring for the frames)."""

    offsets: torch.Tensor  # (16, 3) joint origin in its parent's frame
    rest_rot: torch.Tensor  # (16, 3, 3) joint frame in its parent's frame at zero articulation
    tip_offsets: torch.Tensor  # (5, 3) fingertip in its distal joint's frame


@functools.lru_cache(maxsize=None)
def default_skeleton(dtype: torch.dtype = torch.float32) -> HandSkeleton:
    """The rest skeleton, built once per dtype (forward_kinematics runs every refinement step;
    callers must not write into the tensors).

    Built outside inference mode even when first called inside it (the object model's encoding
    runs under torch.inference_mode): inference tensors could not enter the refinement's
    autograd graph later.
    """
    offsets, rest_rot, tips = _rest_skeleton()
    with torch.inference_mode(False):
        return HandSkeleton(torch.tensor(offsets, dtype=dtype),
                            torch.tensor(rest_rot, dtype=dtype), torch.tensor(tips, dtype=dtype))


def forward_kinematics(articulation: torch.Tensor, scale: torch.Tensor | float = 1.0,
                       skeleton: HandSkeleton | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Joint frames and keypoints of the right hand in its wrist frame.

    articulation: (B, 15, 3) axis-angle per joint, MANO order, radians.
    scale: float or (B,) hand size factor (1.0 = 18.6 cm wrist to middle fingertip).
    Returns w_T_j (B, 16, 4, 4) joint frames (translations in metres) and
    w_keypoints (B, 21, 3) in MediaPipe order, metres.
    """
    skel = skeleton or default_skeleton(articulation.dtype)
    batch = articulation.shape[0]
    local_rot = skel.rest_rot[1:] @ axis_angle_to_matrix(articulation)  # (B, 15, 3, 3)
    # The five fingers are chains of three joints: compute one depth of all fingers at a time
    # (3 batched steps instead of 15 small ones; test-time refinement runs this every step).
    w_R_j = torch.eye(3, dtype=articulation.dtype).expand(batch, 1, 3, 3)  # (B, 1, 3, 3)
    w_t_j = torch.zeros(batch, 1, 3, dtype=articulation.dtype)
    computed = [0]  # joint ids in the order their frames were appended
    for depth_joints in JOINTS_BY_DEPTH:
        parents = [computed.index(PARENTS[j]) for j in depth_joints]  # one depth up: all known
        p_R, p_t = w_R_j[:, parents], w_t_j[:, parents]
        joints = list(depth_joints)
        w_t_j = torch.cat([w_t_j, p_t + (p_R @ skel.offsets[joints, :, None])[..., 0]], 1)
        w_R_j = torch.cat([w_R_j, p_R @ local_rot[:, [j - 1 for j in joints]]], 1)
        computed += joints
    order = np.argsort(computed)
    w_R_j = w_R_j[:, order]  # (B, 16, 3, 3) back in joint order
    w_t_j = w_t_j[:, order]  # (B, 16, 3)
    tips = w_t_j[:, list(TIP_JOINTS)] + (w_R_j[:, list(TIP_JOINTS)] @ skel.tip_offsets[..., None])[..., 0]
    scale_t = torch.as_tensor(scale, dtype=articulation.dtype).reshape(-1, 1, 1)
    w_t_j = w_t_j * scale_t
    tips = tips * scale_t
    w_keypoints = torch.cat([w_t_j, tips], 1)[:, _KEYPOINT_ROWS]
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=articulation.dtype)
    w_T_j = torch.cat([torch.cat([w_R_j, w_t_j[..., None]], -1),
                       bottom.expand(batch, NUM_JOINTS, 1, 4)], -2)
    return w_T_j, w_keypoints


@functools.lru_cache(maxsize=None)
def _rest_skeleton_np() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    arrays = _rest_skeleton()
    for array in arrays:
        array.setflags(write=False)
    return arrays


def forward_kinematics_np(articulation: np.ndarray, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """forward_kinematics of one hand in numpy: (15, 3) -> w_T_j (16, 4, 4), w_keypoints (21, 3).

    The per-frame fit and meshes call it a few times a frame, where torch's per-call cost would
    dominate; test_hand_model holds it to forward_kinematics.
    """
    offsets, rest_rot, tip_offsets = _rest_skeleton_np()
    local_rot = rest_rot[1:] @ axis_angle_to_matrix_np(np.reshape(articulation, (15, 3)))
    w_T_j = np.tile(np.eye(4), (NUM_JOINTS, 1, 1))
    for j in range(1, NUM_JOINTS):  # a parent comes before its children
        p_T = w_T_j[PARENTS[j]]
        w_T_j[j, :3, 3] = p_T[:3, 3] + p_T[:3, :3] @ offsets[j]
        w_T_j[j, :3, :3] = p_T[:3, :3] @ local_rot[j - 1]
    tips_T = w_T_j[list(TIP_JOINTS)]
    tips = tips_T[:, :3, 3] + (tips_T[:, :3, :3] @ tip_offsets[..., None])[..., 0]
    w_T_j[:, :3, 3] *= scale
    w_keypoints = np.concatenate([w_T_j[:, :3, 3], tips * scale])[_KEYPOINT_ROWS]
    return w_T_j, w_keypoints
