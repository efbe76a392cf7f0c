"""The depth image cropped like the image crop (crop.py), for a depth model (network.py)."""
from __future__ import annotations

import numpy as np


def crop_depth(depth_m: np.ndarray, K: np.ndarray, crop_K: np.ndarray,
               crop_size: int) -> np.ndarray:
    """(H, W) metres (0, negative or non-finite = no reading), aligned to the image of
    intrinsics K -> (S, S) float32 metres, 0 = no reading: the crop of intrinsics crop_K
    (crop.crop_intrinsics), each pixel the nearest full-image pixel to its centre. Nearest, not
    an average: a blend of a finger and the background is a depth that nobody saw."""
    depth_m = np.asarray(depth_m, np.float32)
    h, w = depth_m.shape
    centres = np.arange(crop_size, dtype=np.float64) + 0.5
    u = (centres - crop_K[0, 2]) / crop_K[0, 0] * K[0, 0] + K[0, 2]
    v = (centres - crop_K[1, 2]) / crop_K[1, 1] * K[1, 1] + K[1, 2]
    cols, rows = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
    inside = (rows[:, None] >= 0) & (rows[:, None] < h) & (cols[None] >= 0) & (cols[None] < w)
    out = depth_m[np.clip(rows, 0, h - 1)[:, None], np.clip(cols, 0, w - 1)[None]]
    out = np.where(inside & np.isfinite(out) & (out > 0), out, 0.0)
    return out.astype(np.float32)


def near_the_hand(depth_crop: np.ndarray, wrist_z: float, behind_m: float | None) -> np.ndarray:
    """The crop (S, S) metres with the readings farther than wrist_z + behind_m set to 0 (no
    reading), in place; behind_m None keeps them all. What a depth model is shown of the room
    behind the hand (InferenceConfig.network_depth_behind_wrist_m)."""
    if behind_m is not None:
        depth_crop[depth_crop > wrist_z + behind_m] = 0.0
    return depth_crop
