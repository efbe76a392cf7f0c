"""The object of a steady grasp, fused over frames in the hand's normalized (wrist) frame.

The object model predicts each frame's SDF on a fixed grid over the hand's normalized box
(sdf/meshing.py). Its prediction follows the hand it is conditioned on: in the camera the object
moves with the fitted (jittering) wrist, while in the grid it stays put as long as the grasp
holds (docs/video.md measures both). The grids are compared as they are, in grid coordinates,
and the result is placed by the smoothed hand. Values are truncated first (as in TSDF fusion)
so that far-field guesses of the coarse levels do not count. Two methods (docs/video.md
compares them):
- 'mean' (the default): the running weighted average, which forgets slowly (its weight is
  capped);
- 'medoid': of the grasp's last frames, the grid whose occupancy overlaps the others' most.
  An average of shapes that disagree is blurred; the most typical frame is not, and scores
  better, but switching between frames flickers more.

The grasp restarts on a large articulation change (at once), on an object whose occupancy no
longer overlaps the fused one for a few frames in a row (a single such frame is an outlier and
is left out: the network's prediction flickers), and on a lost track or a side change (the
caller drops or resets it).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ihoi_core.settings import PipelineSettings


METHODS = ('mean', 'medoid')


@dataclass(frozen=True)
class FusionConfig:
    """When and how grids are fused."""

    enabled: bool = PipelineSettings.fuse_object  # False: each frame's object as predicted
    method: str = 'mean'  # 'mean' or 'medoid' (module doc)
    medoid_frames: int = 16  # 'medoid': the last this many grids of the grasp are candidates
    # 'medoid': another candidate replaces the chosen one when its summed overlap is larger by
    # more than this share (fewer switches: less flicker), or when the chosen one leaves.
    medoid_margin: float = 0.05
    max_weight: float = 20.0  # 'mean': total weight cap (frames at confidence 1): older fade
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

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f'fusion method must be one of {METHODS}, got {self.method!r}')


def occupancy_iou(a_grid: np.ndarray, b_grid: np.ndarray) -> float:
    """Intersection over union of the inside (negative) points of two grids (1 if both empty)."""
    return inside_iou(a_grid < 0, b_grid < 0)


def inside_iou(a_inside: np.ndarray, b_inside: np.ndarray) -> float:
    """Intersection over union of two boolean masks (1 if both are empty)."""
    union = np.count_nonzero(a_inside | b_inside)
    return 1.0 if union == 0 else np.count_nonzero(a_inside & b_inside) / union


class FusedObject:
    """One track's object over a grasp: the medoid of its grids, or their running average."""

    def __init__(self, config: FusionConfig):
        self.config = config
        self.weighted_sum: np.ndarray | None = None  # 'mean': sum of weight * truncated grid
        self.weight = 0.0
        self.candidates: list[np.ndarray] = []  # 'medoid': the grasp's last truncated grids
        self.insides: list[np.ndarray] = []  # ... their inside (negative) points, flat
        self.overlaps = np.zeros((0, 0))  # ... their pairwise occupancy IoU
        self.chosen: np.ndarray | None = None  # ... the medoid among them
        self.articulation: np.ndarray | None = None  # (15, 3) at the start of this grasp
        self.frames = 0  # grids fused since the last reset
        self.resets = 0  # grasp changes seen
        self.left_out = 0  # grids left out as outliers (low overlap), in all
        self.low_overlap_frames = 0  # low-overlap grids in a row, up to now
        self.revision = 0  # changes whenever `grid` does

    @property
    def grid(self) -> np.ndarray | None:
        """The fused grid (normalized units), or None before the first frame."""
        if self.config.method == 'medoid':
            return self.chosen
        return None if self.weighted_sum is None else self.weighted_sum / self.weight

    def reset(self) -> None:
        """Start a new grasp with the next grid."""
        self.weighted_sum, self.weight, self.frames = None, 0.0, 0
        self.candidates, self.insides, self.overlaps = [], [], np.zeros((0, 0))
        self.chosen = None
        self.low_overlap_frames = 0
        self.resets += 1
        self.revision += 1

    def add(self, grid: np.ndarray, articulation: np.ndarray, confidence: float = 1.0
            ) -> np.ndarray:
        """Fuse one frame's grid (restarting on a grasp change, leaving an outlier out);
        returns the fused grid."""
        cfg = self.config
        clipped = np.clip(grid, -cfg.truncation, cfg.truncation).astype(np.float32)
        # The fused grid's signs, without dividing the weighted sum on every frame.
        signs = self.chosen if cfg.method == 'medoid' else self.weighted_sum
        if signs is not None:
            change = np.linalg.norm(articulation - self.articulation, axis=-1).mean()
            if grid.shape != signs.shape or change > cfg.max_articulation_change_rad:
                self.reset()
            elif occupancy_iou(clipped, signs) < cfg.min_occupancy_iou:
                self.low_overlap_frames += 1
                if self.low_overlap_frames < cfg.min_low_overlap_frames:
                    self.left_out += 1
                    return self.grid
                self.reset()
            else:
                self.low_overlap_frames = 0
        if self.frames == 0:
            self.articulation = np.asarray(articulation, np.float64).copy()
        if cfg.method == 'medoid':
            self._add_candidate(clipped)
        else:
            self._add_to_mean(clipped, max(float(confidence), 1e-3))
        self.frames += 1
        return self.grid

    def _add_to_mean(self, clipped: np.ndarray, weight: float) -> None:
        cfg = self.config
        if self.weighted_sum is None:
            self.weighted_sum, self.weight = clipped * weight, weight
        else:
            if self.weight + weight > cfg.max_weight:  # fade the past to keep the cap
                keep = (cfg.max_weight - weight) / self.weight
                self.weighted_sum *= keep
                self.weight *= keep
            self.weighted_sum += clipped * weight
            self.weight += weight
        self.revision += 1

    def _add_candidate(self, clipped: np.ndarray) -> None:
        inside = (clipped < 0).ravel()
        ious = np.array([inside_iou(inside, other) for other in self.insides])
        n = len(self.candidates)
        overlaps = np.ones((n + 1, n + 1))
        overlaps[:n, :n], overlaps[n, :n], overlaps[:n, n] = self.overlaps, ious, ious
        self.candidates.append(clipped)
        self.insides.append(inside)
        if len(self.candidates) > self.config.medoid_frames:  # the oldest leaves
            del self.candidates[0], self.insides[0]
            overlaps = overlaps[1:, 1:]
        self.overlaps = overlaps
        scores = overlaps.sum(axis=1)
        best = int(np.argmax(scores))
        now = next((i for i, grid in enumerate(self.candidates) if grid is self.chosen), None)
        if now is None or scores[best] > scores[now] * (1.0 + self.config.medoid_margin):
            self.chosen = self.candidates[best]
            self.revision += 1
