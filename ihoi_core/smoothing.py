"""Causal smoothing of a tracked hand: a One Euro filter per parameter (Casiez et al., CHI 2012).

A One Euro filter is a first-order low-pass whose cutoff rises with the signal's speed: slow
motion (where jitter shows) is smoothed hard, fast motion follows with little lag. With `beta` 0
it is a plain exponential filter: each sample moves the estimate by `alpha` of the gap, where
alpha = 1 / (1 + fps / (2 pi min_cutoff)), so a ramp lags by (1 - alpha) / alpha frames.

Articulation, scale and the wrist translation are filtered per value; the wrist rotation on
SO(3), in the tangent space of the previous estimate (the filtered update is
R_prev exp(alpha log(R_prev^T R))), so the output stays a rotation.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ihoi_core.geometry import axis_angle_to_matrix_np, matrix_to_axis_angle_np
from ihoi_core.settings import PipelineSettings


@dataclass(frozen=True)
class SmoothingConfig:
    """The trade-off between jitter and lag (the same for every parameter, in its own unit)."""

    enabled: bool = True  # False: the tracked hands pass unfiltered
    # cutoff at rest: lower = smoother and more lag when slow
    min_cutoff_hz: float = PipelineSettings.smoothing_min_cutoff_hz
    # cutoff rise per unit/s of speed: higher = less lag when fast
    beta: float = PipelineSettings.smoothing_beta
    derivative_cutoff_hz: float = 1.0  # cutoff of the speed estimate
    # Translation is in metres, so its speeds are ~10x smaller than joint speeds (rad/s): its
    # beta is scaled up by this so that both follow motion alike.
    translation_beta_scale: float = 10.0

    def __post_init__(self):
        if not (self.min_cutoff_hz > 0 and self.derivative_cutoff_hz > 0):
            raise ValueError('smoothing cutoffs must be positive')
        if not self.beta >= 0:
            raise ValueError(f'smoothing beta must be >= 0, got {self.beta}')


def smoothing_factor(dt_s: float, cutoff_hz: float) -> float:
    """The exponential filter's alpha for a sample period and a cutoff frequency."""
    tau = 1.0 / (2.0 * math.pi * cutoff_hz)
    return 1.0 / (1.0 + tau / dt_s)


class OneEuroFilter:
    """One Euro filter of a fixed-shape array, every element with its own cutoff."""

    def __init__(self, min_cutoff_hz: float, beta: float, derivative_cutoff_hz: float = 1.0):
        self.min_cutoff_hz = min_cutoff_hz
        self.beta = beta
        self.derivative_cutoff_hz = derivative_cutoff_hz
        self.value: np.ndarray | None = None  # the last estimate
        self.speed: np.ndarray | None = None  # its filtered derivative, units/s

    def __call__(self, x: np.ndarray, dt_s: float) -> np.ndarray:
        """The estimate after sample `x`, taken dt_s after the previous one (> 0)."""
        x = np.asarray(x, np.float64)
        if self.value is None:
            self.value, self.speed = x.copy(), np.zeros_like(x)
            return self.value.copy()
        alpha = self.alpha(x - self.value, dt_s)
        self.value = self.value + alpha * (x - self.value)
        return self.value.copy()

    def alpha(self, difference: np.ndarray, dt_s: float) -> np.ndarray:
        """Per-element alpha for a new sample `difference` away from the estimate (and update
        the speed estimate): the part shared with the rotation filter."""
        a_d = smoothing_factor(dt_s, self.derivative_cutoff_hz)
        self.speed = self.speed + a_d * (difference / dt_s - self.speed)
        cutoff = self.min_cutoff_hz + self.beta * np.abs(self.speed)
        tau = 1.0 / (2.0 * math.pi * cutoff)
        return 1.0 / (1.0 + tau / dt_s)


class RotationFilter:
    """One Euro filter on SO(3): the speed is the rotation angle per second."""

    def __init__(self, min_cutoff_hz: float, beta: float, derivative_cutoff_hz: float = 1.0):
        self.scalar = OneEuroFilter(min_cutoff_hz, beta, derivative_cutoff_hz)
        self.rotation: np.ndarray | None = None

    def __call__(self, rotation: np.ndarray, dt_s: float) -> np.ndarray:
        """The filtered (3, 3) rotation after sample `rotation`."""
        rotation = np.asarray(rotation, np.float64)
        if self.rotation is None:
            self.rotation = rotation.copy()
            self.scalar.speed = np.zeros(1)
            self.scalar.value = np.zeros(1)
            return self.rotation.copy()
        tangent = matrix_to_axis_angle_np(self.rotation.T @ rotation)  # in the previous frame
        alpha = float(self.scalar.alpha(np.array([np.linalg.norm(tangent)]), dt_s)[0])
        self.rotation = self.rotation @ axis_angle_to_matrix_np(alpha * tangent)
        return self.rotation.copy()


class HandSmoother:
    """The filters of one tracked hand: articulation, scale, wrist translation and rotation."""

    def __init__(self, config: SmoothingConfig):
        c = self.config = config
        self.articulation = OneEuroFilter(c.min_cutoff_hz, c.beta, c.derivative_cutoff_hz)
        self.scale = OneEuroFilter(c.min_cutoff_hz, c.beta, c.derivative_cutoff_hz)
        self.translation = OneEuroFilter(c.min_cutoff_hz, c.beta * c.translation_beta_scale,
                                         c.derivative_cutoff_hz)
        self.rotation = RotationFilter(c.min_cutoff_hz, c.beta, c.derivative_cutoff_hz)

    def restart_rotation(self) -> None:
        """Forget the wrist rotation only: after a side flip, c_T_w maps the other (mirrored)
        wrist frame, while the joint angles, scale and wrist position mean the same."""
        c = self.config
        self.rotation = RotationFilter(c.min_cutoff_hz, c.beta, c.derivative_cutoff_hz)

    def __call__(self, articulation: np.ndarray, scale: float, c_T_w: np.ndarray,
                 dt_s: float) -> tuple[np.ndarray, float, np.ndarray]:
        """Filtered (articulation (15, 3), scale, c_T_w (4, 4)) after one more sample."""
        out_T = np.eye(4)
        out_T[:3, :3] = self.rotation(c_T_w[:3, :3], dt_s)
        out_T[:3, 3] = self.translation(c_T_w[:3, 3], dt_s)
        return (self.articulation(articulation, dt_s).astype(np.asarray(articulation).dtype),
                float(self.scale(np.array([scale]), dt_s)[0]), out_T)
