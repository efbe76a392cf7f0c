"""Hand-pose noise for the robustness conditions: Gaussian, at multiples of a realistic estimator
error measured as the MediaPipe fit's error against the true pose on the renders.

The error model, per sample with a MediaPipe fit: articulation error per parameter (45), wrist
rotation error as the axis-angle of mp_R R^T in the camera frame (3 axes), wrist translation error
in the camera frame (x, y, z) and the log of the scale ratio; each component's noise sigma is the
root mean square of its error over the samples (bias included).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ihoi_core.geometry import matrix_to_axis_angle_np
from ihoi_core.training.dataset import perturb_pose
from ihoi_core.sdf.hand_view import Pose


@dataclass(frozen=True)
class PoseNoise:
    """Per-component sigmas of the estimator error (1x)."""

    articulation_sigma_rad: tuple[float, ...]  # 45 values, MANO joint order, x y z per joint
    rotation_sigma_rad: tuple[float, float, float]  # wrist rotation, camera axes
    translation_sigma_m: tuple[float, float, float]  # wrist translation, camera axes
    scale_sigma: float  # of log(scale)
    source: str  # how it was obtained


# Used when the data has no MediaPipe fits. An assumption, not a measurement: ~0.15 rad per
# joint angle, ~6 degrees of wrist rotation, 5 mm laterally and 2 cm in depth, 5% in size.
ASSUMED_ESTIMATOR_ERROR = PoseNoise((0.15,) * 45, (0.1, 0.1, 0.1), (0.005, 0.005, 0.02), 0.05,
                                    'assumed (no MediaPipe fits in the data)')
MIN_FITS = 10


def measure_estimator_error(mp_detected: np.ndarray, articulation: np.ndarray,
                            mp_articulation: np.ndarray, c_T_w: np.ndarray,
                            mp_c_T_w: np.ndarray, scale: np.ndarray,
                            mp_scale: np.ndarray) -> PoseNoise:
    """RMS errors of the MediaPipe fits (arrays stacked over samples: (S,), (S, 15, 3),
    (S, 4, 4), (S,)); ASSUMED_ESTIMATOR_ERROR if fewer than MIN_FITS samples have one."""
    ok = np.asarray(mp_detected, bool)
    if ok.sum() < MIN_FITS:
        return ASSUMED_ESTIMATOR_ERROR
    rms = lambda x: np.sqrt(np.mean(np.square(x), axis=0))  # noqa: E731
    art = rms((mp_articulation[ok] - articulation[ok]).reshape(-1, 45))
    rel = mp_c_T_w[ok, :3, :3] @ np.transpose(c_T_w[ok, :3, :3], (0, 2, 1))
    rot = rms(matrix_to_axis_angle_np(rel))
    trans = rms(mp_c_T_w[ok, :3, 3] - c_T_w[ok, :3, 3])
    scl = float(rms(np.log(mp_scale[ok] / scale[ok])))
    return PoseNoise(tuple(float(v) for v in art), tuple(float(v) for v in rot),
                     tuple(float(v) for v in trans), scl,
                     f'measured: MediaPipe fit vs truth, RMS over {int(ok.sum())} samples')


def noisy_pose(pose: Pose, noise: PoseNoise, level: float, rng: np.random.Generator) -> Pose:
    """pose with Gaussian noise of level x the estimator error on every component."""
    if level == 0:
        return pose
    return perturb_pose(pose, rng, level * np.asarray(noise.articulation_sigma_rad).reshape(15, 3),
                        level * np.asarray(noise.rotation_sigma_rad),
                        level * np.asarray(noise.translation_sigma_m), level * noise.scale_sigma)
