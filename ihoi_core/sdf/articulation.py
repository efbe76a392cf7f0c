"""Per-point encodings of the hand: the articulation-aware one (each query point expressed in the
15 finger-joint frames, as the paper) and the two ablations' ('none', 'raw_pose').

All coordinates are in normalized units (metres / NORM_HALF_SIZE_M) so that the joint-frame
coordinates have the same scale as the normalized-frame point.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import torch

from ihoi_core.frames import NORM_CENTER_W, NORM_HALF_SIZE_M
from ihoi_core.hand_model import NUM_ARTICULATED, forward_kinematics
from ihoi_core.sdf.config import ModelConfig


@dataclass(frozen=True)
class HandCondition:
    """The conditioning hand, batched torch tensors. Frozen: `w_T_j` is cached from the fields."""

    articulation: torch.Tensor  # (B, 15, 3) radians, right-hand model
    scale: torch.Tensor  # (B,) hand size factor
    c_T_w: torch.Tensor  # (B, 4, 4) camera-from-wrist, metres

    @cached_property
    def w_T_j(self) -> torch.Tensor:
        """(B, 16, 4, 4) the joint frames in the wrist frame (forward kinematics), computed on
        first use: an image's many query chunks share one hand."""
        return forward_kinematics(self.articulation, self.scale)[0]


def positional_encoding_parts(x: torch.Tensor, num_frequencies: int) -> list[torch.Tensor]:
    """(..., D) -> [x, sin(2^k pi x), cos(2^k pi x)] for k < L, parts of (..., D) and (..., D L)
    (D L ordered d-major: index d L + k)."""
    if num_frequencies == 0:
        return [x]
    freqs = (2.0 ** torch.arange(num_frequencies, dtype=x.dtype, device=x.device)) * math.pi
    angles = (x[..., None] * freqs).flatten(-2)  # (..., D L)
    return [x, torch.sin(angles), torch.cos(angles)]


def positional_encoding(x: torch.Tensor, num_frequencies: int) -> torch.Tensor:
    """(..., D) -> (..., D (1 + 2 L)): the parts above, concatenated."""
    return torch.cat(positional_encoding_parts(x, num_frequencies), -1)


def normalized_to_wrist(n_points: torch.Tensor) -> torch.Tensor:
    """(..., 3) normalized frame -> wrist frame, metres (torch version of frames.py's)."""
    center = torch.as_tensor(NORM_CENTER_W, dtype=n_points.dtype, device=n_points.device)
    return n_points * NORM_HALF_SIZE_M + center


def joint_frame_points(n_points: torch.Tensor, w_T_j: torch.Tensor) -> torch.Tensor:
    """Query points in each finger joint's frame.

    n_points: (B, N, 3) normalized frame; w_T_j: (B, 16, 4, 4) the hand's joint frames
    (HandCondition.w_T_j; index 0 is the wrist).
    Returns (B, N, 15, 3): j_points = j_T_w w_points for the 15 finger joints, divided by
    NORM_HALF_SIZE_M (joint frames are rigid: their axes do not scale with the hand).
    """
    w_R_j = w_T_j[:, 1:, :3, :3]  # (B, 15, 3, 3)
    w_t_j = w_T_j[:, 1:, :3, 3]  # (B, 15, 3)
    # j_points = R^T (p - t) for all joints as one product: p (B, N, 3) @ A (B, 3, 45) + b.
    batch = n_points.shape[0]
    # A[k, 3 j + l] = R_j[k, l]
    A = w_R_j.permute(0, 2, 1, 3).reshape(batch, 3, 3 * NUM_ARTICULATED)
    b = -torch.einsum('bjkl,bjk->bjl', w_R_j, w_t_j).reshape(batch, 1, 3 * NUM_ARTICULATED)
    j_points = torch.baddbmm(b, normalized_to_wrist(n_points), A)
    return j_points.reshape(n_points.shape[:2] + (NUM_ARTICULATED, 3)) / NORM_HALF_SIZE_M


def _pe_dims(dim: int, num_frequencies: int) -> list[int]:
    return [dim] if num_frequencies == 0 else [dim, dim * num_frequencies, dim * num_frequencies]


def point_input_dims(cfg: ModelConfig) -> list[int]:
    """Sizes of the per-point hand/geometry input parts for cfg (without image features)."""
    dims = _pe_dims(3, cfg.point_frequencies) + [1]  # the point, and its relative depth
    if cfg.conditioning == 'joints':
        dims += _pe_dims(3 * NUM_ARTICULATED, cfg.joint_frequencies)
    return dims


def sample_input_dim(cfg: ModelConfig) -> int:
    """Size of the per-sample conditioning for cfg (without the global image feature)."""
    return 3 * NUM_ARTICULATED + 1 if cfg.conditioning == 'raw_pose' else 0


def encode_points(n_points: torch.Tensor, rel_depth: torch.Tensor, hand: HandCondition,
                  cfg: ModelConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """The hand/geometry inputs of the decoder.

    n_points: (B, N, 3) normalized frame; rel_depth: (B, N) camera depth minus the depth of the
    normalized box's centre, normalized units.
    Returns the per-point parts [(B, N, d) for d in point_input_dims] and the per-sample
    (B, sample_input_dim) features.
    """
    per_point = positional_encoding_parts(n_points, cfg.point_frequencies) + [rel_depth[..., None]]
    batch = n_points.shape[0]
    per_sample = n_points.new_zeros(batch, 0)
    if cfg.conditioning == 'joints':
        j_points = joint_frame_points(n_points, hand.w_T_j).flatten(-2)  # (B, N, 45)
        per_point += positional_encoding_parts(j_points, cfg.joint_frequencies)
    elif cfg.conditioning == 'raw_pose':
        per_sample = torch.cat([hand.articulation.reshape(batch, -1),
                                (hand.scale - 1.0)[:, None]], 1)
    return per_point, per_sample
