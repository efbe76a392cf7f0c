"""The normalized hand frame in which the SDF network works.

`n_points = (w_points - NORM_CENTER_W) / NORM_HALF_SIZE_M` maps wrist-frame metres to a cube
[-1, 1]^3 centred a little in front of the palm (the palm faces -z in the wrist frame), where a
held object lies. Signed distances are stored in metres; divide by NORM_HALF_SIZE_M for the
normalized frame.
"""
from __future__ import annotations

import numpy as np

NORM_CENTER_W = np.array([0.07, 0.0, -0.04])  # metres, wrist frame
NORM_HALF_SIZE_M = 0.12  # metres: the cube spans 24 cm per side


def wrist_to_normalized(w_points: np.ndarray) -> np.ndarray:
    """(..., 3) wrist-frame metres -> normalized frame."""
    return (w_points - NORM_CENTER_W) / NORM_HALF_SIZE_M


def normalized_to_wrist(n_points: np.ndarray) -> np.ndarray:
    """(..., 3) normalized frame -> wrist-frame metres."""
    return n_points * NORM_HALF_SIZE_M + NORM_CENTER_W
