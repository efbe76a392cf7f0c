"""The object of a steady grasp, fused over frames in the hand's normalized (wrist) frame.

The object model predicts each frame's SDF on a fixed grid over the hand's normalized box
(sdf/meshing.py). Its prediction follows the hand it is conditioned on: in the camera the object
moves with the fitted (jittering) wrist, while in the grid it stays put as long as the grasp
holds (docs/video.md measures both). So the grids are averaged as they are, in grid
coordinates, with a running weight, and the result is placed by the smoothed hand. Values are
truncated first (as in TSDF fusion) so that far-field guesses of the coarse levels do not
outweigh the surface. The average forgets slowly (its weight is capped).

The grasp restarts on a large articulation change (at once), on an object whose occupancy no
longer overlaps the fused one for a few frames in a row (a single such frame is an outlier and
is left out: the network's prediction flickers), and on a lost track or a side change (the
caller drops or resets it).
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
    # started with, or an occupancy overlap (IoU) of the new grid with the fused one below
    # min_occupancy_iou in min_low_overlap_frames frames in a row (fewer: left out).
    max_articulation_change_rad: float = 0.25
    min_occupancy_iou: float = 0.3
    min_low_overlap_frames: int = 3
    # The fused grid is meshed on the first frame of a grasp and then, when it changed, every
    # this many frames; in between the last mesh moves with the smoothed hand.
    mesh_every: int = 4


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
        self.left_out = 0  # grids left out as outliers (low overlap), in all
        self.low_overlap_frames = 0  # low-overlap grids in a row, up to now
        self.revision = 0  # changes whenever `grid` does

    @property
    def grid(self) -> np.ndarray | None:
        """The fused grid (normalized units), or None before the first frame."""
        return None if self.weighted_sum is None else self.weighted_sum / self.weight

    def reset(self) -> None:
        """Start a new grasp with the next grid."""
        self.weighted_sum, self.weight, self.frames = None, 0.0, 0
        self.low_overlap_frames = 0
        self.resets += 1
        self.revision += 1

    def add(self, grid: np.ndarray, articulation: np.ndarray, confidence: float = 1.0
            ) -> np.ndarray:
        """Fuse one frame's grid (restarting on a grasp change, leaving an outlier out);
        returns the fused grid."""
        cfg = self.config
        clipped = np.clip(grid, -cfg.truncation, cfg.truncation).astype(np.float32)
        if self.weighted_sum is not None:
            change = np.linalg.norm(articulation - self.articulation, axis=-1).mean()
            if grid.shape != self.weighted_sum.shape or \
                    change > cfg.max_articulation_change_rad:
                self.reset()
            # the weighted sum has the fused grid's signs
            elif occupancy_iou(clipped, self.weighted_sum) < cfg.min_occupancy_iou:
                self.low_overlap_frames += 1
                if self.low_overlap_frames < cfg.min_low_overlap_frames:
                    self.left_out += 1
                    return self.grid
                self.reset()
            else:
                self.low_overlap_frames = 0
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
        self.revision += 1
        return self.grid
