"""The object of a steady grasp, fused over frames in one stable hand frame.

The object model predicts each frame's SDF on a fixed grid over that frame's hand's normalized
box (sdf/meshing.py), placed in the camera by the raw fit's c_T_w, which jitters by centimetres.
Each grid is therefore resampled first into the fused frame (the smoothed hand's normalized box:
grid -> camera by the frame's own pose -> fused frame), then averaged there with a running weight
(TSDF-like: values are truncated first, so that the far-field guesses of the coarse levels do not
outweigh the surface). The average forgets slowly (its weight is capped) and restarts when the
grasp changes: a large articulation change, an object whose occupancy no longer overlaps the
fused one, a lost track or a side change (the caller drops it).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ihoi_core.frames import NORM_CENTER_W, NORM_HALF_SIZE_M
from ihoi_core.sdf.meshing import grid_axis
from ihoi_core.settings import PipelineSettings

_MIRROR_H = np.diag([1.0, 1.0, -1.0, 1.0])  # a left hand's grid lives in the right-hand view


@dataclass(frozen=True)
class FusionConfig:
    """When and how grids are averaged."""

    enabled: bool = PipelineSettings.fuse_object  # False: each frame's object as predicted
    max_weight: float = 20.0  # total weight cap (frames at confidence 1): older frames fade
    truncation: float = 0.1  # SDF values clipped to +-this, normalized units (box half-size 1)
    # Grasp change: the mean joint angle change (radians) from the articulation the fusion
    # started with, or an occupancy overlap (IoU) of the new grid with the fused one below this.
    max_articulation_change_rad: float = 0.25
    min_occupancy_iou: float = 0.3
    # The fused grid is meshed on the first frame of a grasp and then every this many frames;
    # in between, the last mesh moves with the smoothed hand (meshing is the costly part).
    mesh_every: int = 4


def c_T_grid(c_T_w: np.ndarray, mirrored: bool) -> np.ndarray:
    """(4, 4) camera from grid coordinates ([-1, 1]^3 over the hand's normalized box, in the
    right-hand view when mirrored) for a hand at c_T_w."""
    w_T_n = np.eye(4)
    w_T_n[:3, :3] *= NORM_HALF_SIZE_M
    w_T_n[:3, 3] = NORM_CENTER_W
    mirror = _MIRROR_H if mirrored else np.eye(4)
    return np.asarray(c_T_w, np.float64) @ mirror @ w_T_n


def similarity_inverse(a_T_b: np.ndarray) -> np.ndarray:
    """b_T_a of a (4, 4) rotation (or reflection) times a uniform scale, plus a translation."""
    m = a_T_b[:3, :3]
    m_inv = m.T / float(m[:, 0] @ m[:, 0])
    out = np.eye(4)
    out[:3, :3] = m_inv
    out[:3, 3] = -m_inv @ a_T_b[:3, 3]
    return out


def resample_grid(grid: np.ndarray, src_T_dst: np.ndarray, outside: float) -> np.ndarray:
    """The values of `grid` (indexed [x, y, z] over [-1, 1]^3) at the points of a grid of the
    same resolution in another frame: dst point p takes grid's trilinear value at
    src_T_dst @ p; points outside the source box take `outside`.

    Only the dst points that can see a source value other than `outside` (the box around
    them, grown by a cell) are interpolated: for a truncated grid that is the band around the
    object, a fraction of the box."""
    r = grid.shape[0]
    out = np.full(grid.shape, outside, np.float32)
    near = grid != np.float32(outside)
    if not near.any():
        return out
    spacing = 2.0 / (r - 1)
    src_lo, src_hi = [], []
    for axis in range(3):
        ids = np.flatnonzero(near.any(axis=tuple(a for a in range(3) if a != axis)))
        src_lo.append(ids[0] - 1)
        src_hi.append(ids[-1] + 1)
    corners = np.array([[(src_lo, src_hi)[i][0], (src_lo, src_hi)[j][1], (src_lo, src_hi)[k][2]]
                        for i in (0, 1) for j in (0, 1) for k in (0, 1)], np.float64)
    corners = corners * spacing - 1.0
    dst_T_src = similarity_inverse(src_T_dst)
    dst_corners = corners @ dst_T_src[:3, :3].T + dst_T_src[:3, 3]
    lo = np.clip(np.floor((dst_corners.min(0) + 1.0) / spacing).astype(int), 0, r - 1)
    hi = np.clip(np.ceil((dst_corners.max(0) + 1.0) / spacing).astype(int), 0, r - 1)
    if (hi < lo).any():
        return out
    axis = grid_axis(r)
    sub = np.stack(np.meshgrid(axis[lo[0]:hi[0] + 1], axis[lo[1]:hi[1] + 1],
                               axis[lo[2]:hi[2] + 1], indexing='ij'), -1)
    src = sub.reshape(-1, 3) @ src_T_dst[:3, :3].T.astype(np.float32) \
        + src_T_dst[:3, 3].astype(np.float32)
    volume = torch.from_numpy(np.ascontiguousarray(grid, np.float32))[None, None]
    coords = torch.from_numpy(np.ascontiguousarray(src[:, ::-1])).reshape(1, 1, 1, -1, 3)
    values = torch.nn.functional.grid_sample(volume, coords, mode='bilinear',
                                             padding_mode='border', align_corners=True)
    values = values.reshape(sub.shape[:3]).numpy()
    inside = (np.abs(src) <= 1.0 + 1e-6).all(-1).reshape(sub.shape[:3])
    out[lo[0]:hi[0] + 1, lo[1]:hi[1] + 1, lo[2]:hi[2] + 1] = np.where(inside, values, outside)
    return out


def occupancy_iou(a_grid: np.ndarray, b_grid: np.ndarray) -> float:
    """Intersection over union of the inside (negative) points of two grids (1 if both empty)."""
    a, b = a_grid < 0, b_grid < 0
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else np.count_nonzero(a & b) / union


class FusedObject:
    """The running weighted average of one track's SDF grids, in the fused (smoothed) frame."""

    def __init__(self, config: FusionConfig):
        self.config = config
        self.weighted_sum: np.ndarray | None = None  # sum of weight * truncated grid
        self.weight = 0.0
        self.articulation: np.ndarray | None = None  # (15, 3) at the start of this grasp
        self.frames = 0  # grids fused since the last reset
        self.resets = 0  # grasp changes seen

    @property
    def grid(self) -> np.ndarray | None:
        """The fused grid (normalized units), or None before the first frame."""
        return None if self.weighted_sum is None else self.weighted_sum / self.weight

    def reset(self) -> None:
        """Start a new grasp."""
        self.weighted_sum, self.weight, self.frames = None, 0.0, 0
        self.resets += 1

    def grasp_changed(self, grid: np.ndarray, articulation: np.ndarray) -> bool:
        """True when `grid` (in the fused frame) and `articulation` no longer belong to the
        fused grasp."""
        if self.weighted_sum is None:
            return False
        if grid.shape != self.weighted_sum.shape:
            return True
        change = np.linalg.norm(articulation - self.articulation, axis=-1).mean()
        if change > self.config.max_articulation_change_rad:
            return True
        return occupancy_iou(grid, self.grid) < self.config.min_occupancy_iou

    def add(self, grid: np.ndarray, articulation: np.ndarray, confidence: float = 1.0,
            c_T_grid: np.ndarray | None = None, c_T_fused: np.ndarray | None = None
            ) -> np.ndarray:
        """Fuse one frame's grid (restarting on a grasp change); returns the fused grid.

        c_T_grid, c_T_fused: camera from this frame's grid and from the fused grid coordinates
        (see c_T_grid()); the grid is resampled into the fused frame first. Without them the
        two frames are taken as one."""
        cfg = self.config
        clipped = np.clip(grid, -cfg.truncation, cfg.truncation).astype(np.float32)
        if c_T_grid is not None and c_T_fused is not None:
            src_T_dst = similarity_inverse(np.asarray(c_T_grid, np.float64)) @ c_T_fused
            if not np.allclose(src_T_dst, np.eye(4), atol=1e-9):
                clipped = resample_grid(clipped, src_T_dst, cfg.truncation)
        if self.grasp_changed(clipped, articulation):
            self.reset()
        weight = max(float(confidence), 1e-3)
        if self.weighted_sum is None:
            self.weighted_sum, self.weight = clipped * weight, weight
            self.articulation = np.asarray(articulation, np.float64).copy()
        else:
            if self.weight + weight > cfg.max_weight:  # fade the past to keep the cap
                keep = (cfg.max_weight - weight) / self.weight
                self.weighted_sum *= keep
                self.weight *= keep
            self.weighted_sum += clipped * weight
            self.weight += weight
        self.frames += 1
        return self.grid
