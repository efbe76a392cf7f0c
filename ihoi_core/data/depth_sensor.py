"""A stereo / structured-light RGB-D sensor model applied to the clean rendered depth.

Datasets store the ray caster's exact depth (format.py); the evaluation applies this model
when it reads a sample, so one dataset serves every noise level. What it does, in order:
1. Thin structures and depth edges lose their readings: a stereo matcher correlates a window
   (`window_px`); a pixel where fewer than `min_support` of its window's pixels lie within
   `edge_jump_m` of its own depth has no consistent match (a finger in front of the
   background, an object's silhouette, a gap between fingers). Then `edge_width_px` more
   pixels around every such depth discontinuity are dropped.
2. Random dropouts: a share `dropout` of the remaining pixels loses its reading (specular or
   dark spots, low texture).
3. Axial noise growing with the square of the distance, as for any triangulating sensor:
   sigma(z) = subpixel_px z^2 / (focal_px baseline_m), Intel's RMS error model of the
   RealSense D400 series ("Tuning depth cameras for best performance", Grunnet-Jepsen et al.;
   "BKMs for tuning RealSense D4xx cameras"). With the D435's 50 mm baseline, its 848x480
   depth mode (focal ~426 px, 87 degrees horizontal) and a sub-pixel RMS of 0.13 px (Intel
   quotes 0.08 on ideal texture, more on real scenes) that is 1.5 mm at 0.5 m, inside the
   1-2 mm that D435 users measure at that range, and 24 mm at 2 m (Intel specifies <2% at 2 m).
4. Quantization to the sensor's depth unit (1 mm in 16UC1).
Background pixels (0 in the render: nothing was hit) stay without a reading.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy import ndimage


@dataclass(frozen=True)
class DepthSensorConfig:
    """Parameters of the sensor model (defaults: a RealSense D435 at 848x480, see module doc)."""

    baseline_m: float = 0.05  # stereo baseline
    focal_px: float = 426.0  # focal length of the depth stream
    subpixel_px: float = 0.13  # RMS disparity error, pixels
    noise_scale: float = 1.0  # multiplies the axial noise (0.5x, 1x, 2x robustness levels)
    window_px: int = 5  # matching window side
    min_support: float = 0.5  # share of the window that must agree with the centre pixel
    edge_jump_m: float = 0.02  # depth step that counts as a discontinuity
    edge_width_px: int = 1  # pixels dropped on each side of a discontinuity
    dropout: float = 0.02  # share of pixels losing their reading at random
    unit_m: float = 0.001  # depth quantization step

    def noise_sigma_m(self, z_m: np.ndarray | float) -> np.ndarray | float:
        """Axial noise sigma (metres) at depth z_m."""
        return self.noise_scale * self.subpixel_px * np.square(z_m) / (self.focal_px
                                                                       * self.baseline_m)

    def scaled(self, noise_scale: float | None = None,
               dropout: float | None = None) -> 'DepthSensorConfig':
        """The same sensor with another noise multiple or dropout rate."""
        return replace(self, noise_scale=self.noise_scale if noise_scale is None else noise_scale,
                       dropout=self.dropout if dropout is None else dropout)


def unsupported(depth_m: np.ndarray, config: DepthSensorConfig) -> np.ndarray:
    """(H, W) bool: readings that a window matcher cannot make (thin structures, edges)."""
    valid = depth_m > 0
    k = config.window_px
    agree = np.zeros(depth_m.shape, np.float32)
    padded = np.pad(depth_m, k // 2, mode='edge')
    h, w = depth_m.shape
    for dv in range(k):
        for du in range(k):
            agree += np.abs(padded[dv:dv + h, du:du + w] - depth_m) < config.edge_jump_m
    lonely = valid & (agree / (k * k) < config.min_support)
    jump = np.zeros(depth_m.shape, bool)
    for axis in (0, 1):
        step = np.abs(np.diff(depth_m, axis=axis)) >= config.edge_jump_m
        lo = [slice(None)] * 2
        hi = [slice(None)] * 2
        lo[axis], hi[axis] = slice(0, -1), slice(1, None)
        jump[tuple(lo)] |= step
        jump[tuple(hi)] |= step
    if config.edge_width_px > 1:
        jump = ndimage.binary_dilation(jump, iterations=config.edge_width_px - 1)
    return valid & (lonely | jump)


def simulate_depth(depth_m: np.ndarray, rng: np.random.Generator,
                   config: DepthSensorConfig = DepthSensorConfig()) -> np.ndarray:
    """What the sensor reads of the clean depth (H, W) metres, 0 = nothing: float32 metres,
    0 = no reading."""
    depth_m = np.asarray(depth_m, np.float32)
    out = depth_m.astype(np.float64)
    out[unsupported(depth_m, config)] = 0.0
    out[rng.random(out.shape) < config.dropout] = 0.0
    valid = out > 0
    out[valid] += rng.normal(size=int(valid.sum())) * config.noise_sigma_m(out[valid])
    if config.unit_m > 0:
        out[valid] = np.round(out[valid] / config.unit_m) * config.unit_m
    out[out < 0] = 0.0
    return out.astype(np.float32)


def plane_depth(shape: tuple[int, int], K: np.ndarray, c_point: np.ndarray, slope_x: float,
                slope_y: float) -> np.ndarray:
    """(H, W) metres: the depth at each pixel centre of the plane through c_point (camera
    frame) whose depth grows by slope_x (slope_y) per metre along the camera's x (y); rays
    that meet it far away or not at all are held at 5x the point's depth."""
    h, w = shape
    x = (np.arange(w) + 0.5 - K[0, 2]) / K[0, 0]
    y = (np.arange(h) + 0.5 - K[1, 2]) / K[1, 1]
    # z - slope_x X - slope_y Y = z0 along the pixel rays (X = x z, Y = y z)
    z0 = c_point[2] - slope_x * c_point[0] - slope_y * c_point[1]
    return z0 / np.maximum(1.0 - slope_x * x[None, :] - slope_y * y[:, None], 0.2)


def with_background(depth_m: np.ndarray, background_m) -> np.ndarray:
    """A render's clean depth (H, W) metres with its empty pixels (0 or NaN) at background_m: a
    scalar (a wall facing the camera) or an (H, W) surface. The renders have no room behind
    the hand; a real camera sees one."""
    return np.where(depth_m > 0, depth_m, np.asarray(background_m, np.float32)).astype(np.float32)
