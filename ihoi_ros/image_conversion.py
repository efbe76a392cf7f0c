"""sensor_msgs/Image and CameraInfo to numpy and CameraIntrinsics, without cv_bridge.

Nothing here imports rclpy: the functions take any object with the message's attributes (an
rclpy message, a rosbags message, a SimpleNamespace), so the bag tools reuse them. Every problem
with a message raises `InputError` with a message naming it; the node logs it and skips the frame.
"""
from __future__ import annotations

import cv2
import numpy as np

from ihoi_core.settings import DEFAULT_MAX_IMAGE_PIXELS
from ihoi_core.types import CameraIntrinsics, InputError

# Encodings of 8 bits per channel: channels and the channel order that gives RGB. For one-byte
# channels `is_bigendian` changes nothing, so these are read the same whatever it says.
ENCODING_CHANNELS = {'rgb8': 3, 'bgr8': 3, 'rgba8': 4, 'bgra8': 4, 'mono8': 1}
_TO_RGB = {'bgr8': cv2.COLOR_BGR2RGB, 'rgba8': cv2.COLOR_RGBA2RGB, 'bgra8': cv2.COLOR_BGRA2RGB,
           'mono8': cv2.COLOR_GRAY2RGB}  # cv2: 10x faster than numpy's channel shuffles


def image_to_rgb(msg, max_pixels: int = DEFAULT_MAX_IMAGE_PIXELS) -> np.ndarray:
    """A sensor_msgs/Image-like message -> (H, W, 3) uint8 RGB array that owns its memory.

    Honours `step` (row padding is dropped). Raises InputError for an unsupported encoding, a zero
    or oversized image, a `step` shorter than a row, or `data` whose length is not step * height.
    """
    encoding = str(msg.encoding)
    if encoding not in ENCODING_CHANNELS:
        bits = 'is_bigendian=1' if msg.is_bigendian else 'is_bigendian=0'
        raise InputError(f'unsupported image encoding {InputError.quote(encoding)} ({bits}); '
                         f"supported: {', '.join(ENCODING_CHANNELS)}", 'image encoding')
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    if height <= 0 or width <= 0:
        raise InputError(f'zero-size image: {width}x{height} pixels', 'zero-size image')
    if height * width > max_pixels:
        raise InputError(f'image too large: {width}x{height} = {width * height} pixels exceeds '
                         f'max_image_pixels={max_pixels}', 'image too large')
    channels = ENCODING_CHANNELS[encoding]
    row_bytes = width * channels
    if step < row_bytes:
        raise InputError(f'image step {step} is smaller than width x channels = {width} x '
                         f'{channels} = {row_bytes} bytes ({encoding})', 'image step')
    data = _as_bytes_array(msg.data)
    if data.size != step * height:
        what = 'truncated' if data.size < step * height else 'oversized'
        raise InputError(f'{what} image data: {data.size} bytes, expected step x height = '
                         f'{step} x {height} = {step * height}', 'image data size')
    pixels = data.reshape(height, step)[:, :row_bytes].reshape(height, width, channels)
    if encoding == 'rgb8':
        return np.array(pixels, order='C')  # a copy: the message's buffer may be reused
    return cv2.cvtColor(pixels, _TO_RGB[encoding])


def rgb_to_image_fields(image_rgb: np.ndarray) -> dict:
    """(H, W, 3) uint8 RGB -> the fields of an rgb8 sensor_msgs/Image (header excluded)."""
    image_rgb = np.ascontiguousarray(image_rgb, dtype=np.uint8)
    if image_rgb.ndim != 3 or image_rgb.shape[2] != 3:
        raise InputError(f'expected an (H, W, 3) RGB image, got shape {image_rgb.shape}')
    height, width = image_rgb.shape[:2]
    return {'height': height, 'width': width, 'encoding': 'rgb8', 'is_bigendian': 0,
            'step': width * 3, 'data': image_rgb.tobytes()}


def camera_info_to_intrinsics(msg) -> CameraIntrinsics:
    """A sensor_msgs/CameraInfo-like message -> CameraIntrinsics from its `k` matrix.

    Raises InputError naming the cause for a CameraInfo that cannot be used: K all zeros (the
    ROS convention for an uncalibrated camera), a K that is missing or non-finite, non-positive
    focal lengths or a zero image size. Ignores distortion, binning and ROI (the image is taken
    as is). A principal point coordinate of exactly 0 is taken as the image centre.
    """
    k = np.asarray(msg.k, dtype=np.float64).reshape(-1)
    if k.size != 9:
        raise InputError(f'camera_info k must have 9 elements, got {k.size}')
    if not np.any(k):
        raise InputError('camera_info is uncalibrated (k is all zeros)')
    if not np.all(np.isfinite(k)):
        raise InputError('camera_info k has non-finite values (NaN or inf)')
    fx, fy, cx, cy = (float(k[i]) for i in (0, 4, 2, 5))
    if not (fx > 0 and fy > 0):
        raise InputError(f'camera_info focal lengths must be positive, got fx={fx:g}, '
                         f'fy={fy:g}')
    width, height = int(msg.width), int(msg.height)
    if width <= 0 or height <= 0:
        raise InputError(f'camera_info image size must be positive, got {width}x{height}')
    return CameraIntrinsics.from_values(width, height, fx, fy, cx, cy)


def _as_bytes_array(data) -> np.ndarray:
    """The message's `data` (bytes, array.array('B'), uint8 ndarray, list) as a flat uint8 view."""
    if isinstance(data, np.ndarray):
        return data.reshape(-1).view(np.uint8) if data.dtype.itemsize == 1 else \
            np.frombuffer(data.tobytes(), np.uint8)
    try:
        return np.frombuffer(data, dtype=np.uint8)
    except TypeError:  # a list of ints, as some message libraries hand out
        return np.asarray(data, dtype=np.uint8).reshape(-1)
