"""sensor_msgs/CompressedImage (jpeg, png) to numpy RGB and back, without image_transport.

Like image_conversion.py this takes any object with the message's attributes (rclpy, rosbags,
SimpleNamespace) and raises `InputError` naming the problem.
"""
from __future__ import annotations

import cv2
import numpy as np

from ihoi_core.image_io import JPEG_MAGIC, PNG_MAGIC, as_byte_array, decode_image_rgb
from ihoi_core.types import InputError
from ihoi_ros.image_conversion import DEFAULT_MAX_IMAGE_PIXELS

SUPPORTED_FORMATS = ('jpeg', 'png')  # what image_transport's compressed plugin writes


def compressed_format(format_field: str) -> str:
    """'jpeg' or 'png' from a CompressedImage `format` ('jpeg', 'bgr8; jpeg compressed bgr8').

    Raises InputError for depth images (compressedDepth) and other formats.
    """
    text = str(format_field).lower()
    if 'compresseddepth' in text:
        raise InputError(f'compressed depth images are not colour images (format '
                         f'{InputError.quote(format_field)})', 'compressed depth image')
    for name in SUPPORTED_FORMATS:
        if name in text or (name == 'jpeg' and 'jpg' in text):
            return name
    raise InputError(f'unsupported CompressedImage format {InputError.quote(format_field)}; '
                     'supported: jpeg, png', 'compressed image format')


def compressed_image_to_rgb(msg, max_pixels: int = DEFAULT_MAX_IMAGE_PIXELS) -> np.ndarray:
    """A sensor_msgs/CompressedImage-like message -> (H, W, 3) uint8 RGB.

    Grey images come back as three equal channels; 16-bit PNGs are scaled to 8 bits. The size
    is read from the PNG or JPEG header and checked before decoding. Raises InputError for an
    unsupported format, data that is not a jpeg/png, a damaged header, an image larger than
    `max_pixels`, or undecodable data.
    """
    name = compressed_format(msg.format)
    data = as_byte_array(msg.data)
    if data.size == 0:
        raise InputError(f'empty CompressedImage data (format {InputError.quote(msg.format)})',
                         'empty image data')
    head = data[:8].tobytes()
    if not head.startswith(PNG_MAGIC if name == 'png' else JPEG_MAGIC):
        raise InputError(f'CompressedImage data ({data.size} bytes) is not a {name} file '
                         f'(format {InputError.quote(msg.format)}, starts with {head.hex()})',
                         'compressed image magic')
    return decode_image_rgb(data, max_pixels, f'CompressedImage {name}')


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
