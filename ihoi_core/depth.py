"""Depth images aligned to the colour image: conversion, unit checks, resizing, files.

One representation inside the code: `DepthImage.depth_m`, (H, W) float32 metres along the
optical axis, 0 where the sensor gave no reading. Raw inputs:
- uint16 (ROS 16UC1, 16-bit PNG): millimetres, 0 = no reading (depth_scale 0.001 m per unit);
- float32/64 (ROS 32FC1, .npy, .exr): metres, NaN, inf or <= 0 = no reading (depth_scale 1).
A depth_scale of 0 means the default of the raw type. Every problem raises InputError with a
kind starting 'depth ', so a caller can run the frame RGB-only and rate-limit the warning.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ihoi_core.types import InputError

DEFAULT_SCALE_UINT16 = 0.001  # metres per unit of a 16-bit depth image (millimetres)
DEFAULT_SCALE_FLOAT = 1.0  # metres per unit of a float depth image
# The median valid reading must lie in this range (metres), or the units are wrong: a 32FC1
# image holding millimetres has a median of hundreds; no RGB-D camera reads beyond ~20 m.
PLAUSIBLE_MEDIAN_M = (0.05, 20.0)
ASPECT_TOLERANCE = 0.01  # relative aspect difference under which a depth image is rescaled


@dataclass(frozen=True)
class DepthImage:
    """An aligned depth image."""

    depth_m: np.ndarray  # (H, W) float32 metres along the optical axis, 0 = no reading

    @property
    def valid(self) -> np.ndarray:
        """(H, W) bool: pixels with a reading."""
        return self.depth_m > 0


def depth_from_raw(raw: np.ndarray, depth_scale: float = 0.0) -> DepthImage:
    """A DepthImage from a raw array (uint16 or float, (H, W) or (H, W, 1)); see module doc."""
    if not isinstance(raw, np.ndarray):
        raise InputError(f'depth must be a numpy array, got {type(raw).__name__}', 'depth type')
    if raw.ndim == 3 and raw.shape[2] == 1:
        raw = raw[..., 0]
    if raw.ndim != 2 or raw.size == 0:
        raise InputError(f'depth must be (H, W), got shape {raw.shape}', 'depth shape')
    if not np.isfinite(depth_scale) or depth_scale < 0:
        raise InputError(f'depth_scale must be >= 0 (0: per type), got {depth_scale}',
                         'depth scale')
    if raw.dtype == np.uint16:
        depth_m = raw.astype(np.float32) * np.float32(depth_scale or DEFAULT_SCALE_UINT16)
    elif raw.dtype in (np.float32, np.float64):
        values = raw.astype(np.float32) * np.float32(depth_scale or DEFAULT_SCALE_FLOAT)
        depth_m = np.where(np.isfinite(values) & (values > 0), values, 0.0).astype(np.float32)
    else:
        raise InputError(f'depth must be uint16 (mm) or float (m), got {raw.dtype}',
                         'depth encoding')
    check_units(depth_m)
    return DepthImage(depth_m)


def check_units(depth_m: np.ndarray) -> None:
    """InputError if no pixel has a reading or the median reading is not a plausible range
    in metres (e.g. millimetres in a float image)."""
    valid = depth_m[depth_m > 0]
    if len(valid) == 0:
        raise InputError('depth image has no valid reading', 'depth all invalid')
    median = float(np.median(valid))
    low, high = PLAUSIBLE_MEDIAN_M
    if median > high:
        raise InputError(f'depth median {median:.1f} m is implausible: millimetres in a float '
                         'image? (set depth_scale 0.001)', 'depth units')
    if median < low:
        raise InputError(f'depth median {median:.4f} m is implausible: wrong depth_scale?',
                         'depth units')


def align_depth(depth: DepthImage, width: int, height: int) -> DepthImage:
    """The depth image at the colour image's size: rescaled (nearest neighbour, so that no
    reading is invented between a hand and the background) when the aspect ratios match,
    else InputError."""
    h, w = depth.depth_m.shape
    if (w, h) == (width, height):
        return depth
    if abs((w / h) / (width / height) - 1.0) > ASPECT_TOLERANCE:
        raise InputError(f'depth {w}x{h} does not match the image {width}x{height} '
                         '(different aspect ratio)', 'depth size')
    import cv2
    resized = cv2.resize(depth.depth_m, (width, height), interpolation=cv2.INTER_NEAREST)
    return DepthImage(resized.astype(np.float32))


def load_depth_file(path: Path | str, depth_scale: float = 0.0) -> DepthImage:
    """A depth image from a 16-bit PNG (millimetres), .npy or .exr (metres)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if not path.is_file():
        raise InputError(f'no depth file {InputError.quote(path)}', 'depth file')
    if suffix == '.npy':
        try:
            raw = np.load(path, allow_pickle=False)
        except ValueError as error:
            raise InputError(f'cannot read {InputError.quote(path)}: {error}',
                             'depth file') from None
    elif suffix in ('.png', '.exr'):
        if suffix == '.exr':
            os.environ.setdefault('OPENCV_IO_ENABLE_OPENEXR', '1')
        import cv2
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED | cv2.IMREAD_ANYDEPTH)
        if raw is None:
            raise InputError(f'cannot decode {InputError.quote(path)}', 'depth file')
        if suffix == '.png' and raw.dtype != np.uint16:
            raise InputError(f'{InputError.quote(path)} is not a 16-bit PNG ({raw.dtype})',
                             'depth encoding')
    else:
        raise InputError(f'depth file must be .png, .npy or .exr, got {InputError.quote(path)}',
                         'depth file')
    return depth_from_raw(raw, depth_scale)
