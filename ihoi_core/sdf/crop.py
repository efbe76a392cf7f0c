"""The square crop around a hand that the encoder sees, and the crop's exact pinhole camera.

Pixel convention (as cv2.resize and grid_sample with align_corners=False): pixel i covers the
continuous interval [i, i + 1), its centre at i + 0.5, and K maps camera points to these
continuous coordinates. Cropping whole pixels [x0, x0 + side) and resizing to `size` then maps
u -> (u - x0) * size / side exactly, so the crop's intrinsics are K with its first two rows scaled
and shifted (`crop_intrinsics`).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


MAX_SIDE_FACTOR = 16  # crop sides beyond this many image sides skip the canvas (memory)


@dataclass(frozen=True)
class CropBox:
    """A square box of whole pixels in the full image: columns [x0, x0 + side), same for rows."""

    x0: int
    y0: int
    side: int


def box_around(uv: np.ndarray, crop_scale: float, min_side: int = 16,
               scale_factor: float = 1.0, shift: tuple[float, float] = (0.0, 0.0)) -> CropBox:
    """Square box centred on the bounding box of uv (N, 2) pixels, side = crop_scale x its longer
    side (times scale_factor), centre moved by shift x side. Never smaller than min_side."""
    lo, hi = uv.min(0), uv.max(0)
    side = max(float((hi - lo).max()) * crop_scale * scale_factor, float(min_side))
    centre = (lo + hi) / 2.0 + np.asarray(shift) * side
    side_px = int(np.ceil(side))
    x0 = int(np.floor(centre[0] - side_px / 2.0))
    y0 = int(np.floor(centre[1] - side_px / 2.0))
    return CropBox(x0, y0, side_px)


def crop_image(image: np.ndarray, box: CropBox, size: int) -> np.ndarray:
    """(H, W, C) uint8 -> (size, size, C): the box, zero outside the image, resized."""
    h, w = image.shape[:2]
    sx0, sy0 = max(box.x0, 0), max(box.y0, 0)  # the part of the box inside the image
    sx1, sy1 = min(box.x0 + box.side, w), min(box.y0 + box.side, h)
    if box.side > MAX_SIDE_FACTOR * max(h, w):
        return _crop_huge_box(image, box, size, (sx0, sy0, sx1, sy1))
    canvas = np.zeros((box.side, box.side) + image.shape[2:], image.dtype)
    if sx1 > sx0 and sy1 > sy0:
        canvas[sy0 - box.y0:sy1 - box.y0, sx0 - box.x0:sx1 - box.x0] = image[sy0:sy1, sx0:sx1]
    interp = cv2.INTER_AREA if box.side > size else cv2.INTER_LINEAR
    return cv2.resize(canvas, (size, size), interpolation=interp)


def _crop_huge_box(image: np.ndarray, box: CropBox, size: int,
                   inside: tuple[int, int, int, int]) -> np.ndarray:
    """crop_image for a box many times the image (a hand fitted next to the camera): the image
    part `inside` (x0, y0, x1, y1) is shrunk straight into its place in the output instead of
    through a box-sized canvas, which could take gigabytes. Equal to crop_image up to the
    rounding of that part's footprint."""
    out = np.zeros((size, size) + image.shape[2:], image.dtype)
    s = size / box.side
    sx0, sy0, sx1, sy1 = inside
    u0, v0 = int(round((sx0 - box.x0) * s)), int(round((sy0 - box.y0) * s))
    u1, v1 = int(round((sx1 - box.x0) * s)), int(round((sy1 - box.y0) * s))
    if sx1 > sx0 and sy1 > sy0 and u1 > u0 and v1 > v0:
        out[v0:v1, u0:u1] = cv2.resize(image[sy0:sy1, sx0:sx1], (u1 - u0, v1 - v0),
                                       interpolation=cv2.INTER_AREA)
    return out


def crop_intrinsics(K: np.ndarray, box: CropBox, size: int) -> np.ndarray:
    """(3, 3) intrinsics of the full image -> (3, 3) intrinsics of the resized crop."""
    s = size / box.side
    out = np.array(K, dtype=np.float64, copy=True)
    out[0, :] = s * (out[0, :] - box.x0 * out[2, :])
    out[1, :] = s * (out[1, :] - box.y0 * out[2, :])
    return out


def project(K: np.ndarray, c_points: np.ndarray) -> np.ndarray:
    """(N, 3) camera-frame points -> (N, 2) pixels (depth clamped at 1 mm)."""
    uvw = c_points @ np.asarray(K, np.float64).T
    return uvw[:, :2] / np.maximum(uvw[:, 2:], 1e-3)
