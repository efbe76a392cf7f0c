"""The object of a steady grasp, fused over frames in the hand's normalized (wrist) frame.

The object model predicts each frame's SDF on a fixed grid over the hand's normalized box
(sdf/meshing.py), which moves with the wrist: while the grasp holds, the object sits still in it,
so a running weighted average of those grids is an estimate of one shape that improves and stops
flickering. Values are truncated first (as in TSDF fusion) so that far-field guesses of the
coarse levels do not outweigh the surface. The average forgets slowly (its weight is capped),
and restarts when the grasp changes: a large articulation change, an object whose occupancy no
longer overlaps the fused one, a lost track (the caller drops it).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ihoi_core.settings import PipelineSettings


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


def occupancy_iou(a_grid: np.ndarray, b_grid: np.ndarray) -> float:
    """Intersection over union of the inside (negative) points of two grids (1 if both empty)."""
    a, b = a_grid < 0, b_grid < 0
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else np.count_nonzero(a & b) / union


class FusedObject:
    """The running weighted average of one track's SDF grids."""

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

    def grasp_changed(self, grid: np.ndarray, articulation: np.ndarray) -> bool:
        """True when `grid` and `articulation` no longer belong to the fused grasp."""
        if self.weighted_sum is None:
            return False
        if grid.shape != self.weighted_sum.shape:
            return True
        change = np.linalg.norm(articulation - self.articulation, axis=-1).mean()
        if change > self.config.max_articulation_change_rad:
            return True
        return occupancy_iou(grid, self.grid) < self.config.min_occupancy_iou

    def add(self, grid: np.ndarray, articulation: np.ndarray, confidence: float = 1.0
            ) -> np.ndarray:
        """Fuse one frame's grid (restarting on a grasp change); returns the fused grid."""
        cfg = self.config
        if self.grasp_changed(grid, articulation):
            self.weighted_sum, self.weight, self.frames = None, 0.0, 0
            self.resets += 1
        clipped = np.clip(grid, -cfg.truncation, cfg.truncation).astype(np.float32)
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
