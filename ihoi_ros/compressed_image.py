"""sensor_msgs/CompressedImage (jpeg, png) to numpy RGB and back, without image_transport.

Like image_conversion.py this takes any object with the message's attributes (rclpy, rosbags,
SimpleNamespace) and raises `InputError` naming the problem.
"""
from __future__ import annotations

import cv2
import numpy as np

from ihoi_core.types import InputError
from ihoi_ros.image_conversion import DEFAULT_MAX_IMAGE_PIXELS

SUPPORTED_FORMATS = ('jpeg', 'png')  # what image_transport's compressed plugin writes
_PNG_MAGIC = b'\x89PNG\r\n\x1a\n'
_JPEG_MAGIC = b'\xff\xd8\xff'


def compressed_format(format_field: str) -> str:
    """'jpeg' or 'png' from a CompressedImage `format` ('jpeg', 'bgr8; jpeg compressed bgr8').

    Raises InputError for depth images (compressedDepth) and other formats.
    """
    text = str(format_field).lower()
    if 'compresseddepth' in text:
        raise InputError(f"compressed depth images are not colour images (format "
                         f"'{format_field}')")
    for name in SUPPORTED_FORMATS:
        if name in text or (name == 'jpeg' and 'jpg' in text):
            return name
    raise InputError(f"unsupported CompressedImage format '{format_field}'; supported: jpeg, png")


def compressed_image_to_rgb(msg, max_pixels: int = DEFAULT_MAX_IMAGE_PIXELS) -> np.ndarray:
    """A sensor_msgs/CompressedImage-like message -> (H, W, 3) uint8 RGB.

    Grey images come back as three equal channels; 16-bit PNGs are scaled to 8 bits. Raises
    InputError for an unsupported format, data that is not a jpeg/png, or undecodable data.
    """
    name = compressed_format(msg.format)
    data = _bytes_array(msg.data)
    if data.size == 0:
        raise InputError(f"empty CompressedImage data (format '{msg.format}')")
    head = data[:8].tobytes()
    if not head.startswith(_PNG_MAGIC if name == 'png' else _JPEG_MAGIC):
        raise InputError(f"CompressedImage data ({data.size} bytes) is not a {name} file "
                         f"(format '{msg.format}', starts with {head.hex()})")
    image = cv2.imdecode(data, cv2.IMREAD_COLOR)  # BGR, 8 bits
    if image is None:
        raise InputError(f"cannot decode {data.size} bytes of {name} (format '{msg.format}'); "
                         'truncated or damaged?')
    height, width = image.shape[:2]
    if height * width > max_pixels:
        raise InputError(f'image too large: {width}x{height} = {width * height} pixels exceeds '
                         f'max_image_pixels={max_pixels}')
    return np.ascontiguousarray(image[:, :, ::-1])


def rgb_to_compressed_fields(image_rgb: np.ndarray, fmt: str = 'jpeg', quality: int = 90) -> dict:
    """(H, W, 3) uint8 RGB -> the `format` and `data` fields of a CompressedImage (no header)."""
    if fmt not in SUPPORTED_FORMATS:
        raise ValueError(f'fmt must be one of {SUPPORTED_FORMATS}, got {fmt!r}')
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)] if fmt == 'jpeg' else []
    ok, encoded = cv2.imencode('.jpg' if fmt == 'jpeg' else '.png',
                               np.ascontiguousarray(image_rgb[:, :, ::-1]), params)
    if not ok:
        raise InputError(f'cannot encode a {image_rgb.shape} image as {fmt}')
    # image_transport's naming: '<original encoding>; <format> compressed <encoding>'
    return {'format': f'rgb8; {fmt} compressed bgr8', 'data': encoded.tobytes()}


def _bytes_array(data) -> np.ndarray:
    """`data` (bytes, array.array('B'), uint8 ndarray, list of ints) as a flat uint8 array."""
    if isinstance(data, np.ndarray):
        return np.ascontiguousarray(data, dtype=np.uint8).reshape(-1)
    try:
        return np.frombuffer(data, dtype=np.uint8)
    except TypeError:
        return np.asarray(data, dtype=np.uint8).reshape(-1)
