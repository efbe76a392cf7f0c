"""Decoding image files and encoded bytes, refusing oversized images before decoding them.

A PNG or JPEG says its size in its first bytes (PNG's IHDR, JPEG's frame header), and cv2 has
no header-only call, so both are read here: a 1 MB file that claims 20000x20000 pixels is
refused without the 1.2 GB its pixels would take. Other formats (BMP, TIFF, WebP, ...) are
decoded by cv2 and checked afterwards.
"""
from __future__ import annotations

import cv2
import numpy as np

from ihoi_core.settings import DEFAULT_MAX_IMAGE_PIXELS
from ihoi_core.types import InputError

PNG_MAGIC = b'\x89PNG\r\n\x1a\n'
JPEG_MAGIC = b'\xff\xd8\xff'
# JPEG frame headers (SOF0-SOF15 less DHT 0xC4, JPG 0xC8 and DAC 0xCC) hold height and width.
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
_JPEG_STANDALONE = frozenset([0x01, *range(0xD0, 0xD8)])  # markers without a length
_JPEG_MAX_SEGMENTS = 4096  # segments before the frame header (real files have a few)


def encoded_size(data) -> tuple[str, int, int] | None:
    """('png' | 'jpeg', width, height) from the header of encoded image bytes; None when the
    bytes are neither a PNG nor a JPEG. Raises InputError for a damaged PNG or JPEG header."""
    view = memoryview(as_byte_array(data))
    if bytes(view[:8]) == PNG_MAGIC:
        return ('png', *_png_size(view))
    if bytes(view[:3]) == JPEG_MAGIC:
        return ('jpeg', *_jpeg_size(view))
    return None


def decode_image_rgb(data, max_pixels: int = DEFAULT_MAX_IMAGE_PIXELS, what: str = 'image'
                     ) -> np.ndarray:
    """Encoded bytes (bytes or a uint8 array) -> (H, W, 3) uint8 RGB.

    Grey images come back as three equal channels, 16-bit ones scaled to 8 bits. A PNG or JPEG
    larger than `max_pixels` is refused from its header, before any decoding. Raises InputError
    (naming `what`) for that, for a damaged header and for bytes cv2 cannot decode.
    """
    array = as_byte_array(data)
    if array.size == 0:
        raise InputError(f'{what} is empty (0 bytes)', 'empty image data')
    size = encoded_size(array)
    if size is not None:
        name, width, height = size
        _check_pixels(width, height, max_pixels, f'{what} ({name} header)')
    try:
        image_bgr = cv2.imdecode(array, cv2.IMREAD_COLOR)
    except cv2.error as error:  # e.g. beyond OpenCV's own size limit
        message = str(error).strip().splitlines()[-1][:200]
        raise InputError(f'cannot decode {what} ({array.size} bytes): {message}',
                         'image decoding') from None
    if image_bgr is None:
        raise InputError(f'cannot decode {what} ({array.size} bytes); truncated, damaged or '
                         'not an image?', 'image decoding')
    height, width = image_bgr.shape[:2]
    _check_pixels(width, height, max_pixels, what)
    return np.ascontiguousarray(image_bgr[:, :, ::-1])


def read_image_rgb(path: str, max_pixels: int = DEFAULT_MAX_IMAGE_PIXELS) -> np.ndarray:
    """Read an image file as (H, W, 3) uint8 RGB; InputError if it cannot be decoded or is
    larger than `max_pixels`, OSError if it cannot be read."""
    data = np.fromfile(path, np.uint8)
    return decode_image_rgb(data, max_pixels, f'image file {path}')


def _check_pixels(width: int, height: int, max_pixels: int, what: str) -> None:
    if width <= 0 or height <= 0:
        raise InputError(f'{what}: zero-size image {width}x{height}', 'zero-size image')
    if width * height > max_pixels:
        raise InputError(f'{what}: image too large: {width}x{height} = {width * height} pixels '
                         f'exceeds the limit of {max_pixels} pixels', 'image too large')


def _png_size(view: memoryview) -> tuple[int, int]:
    """Width and height from the IHDR chunk, which the PNG standard puts first."""
    if len(view) < 24 or bytes(view[12:16]) != b'IHDR':
        raise InputError(f'damaged PNG header: no IHDR chunk at byte 8 ({len(view)} bytes)',
                         'damaged png header')
    return int.from_bytes(view[16:20], 'big'), int.from_bytes(view[20:24], 'big')


def _jpeg_size(view: memoryview) -> tuple[int, int]:
    """Width and height from the frame header (SOFn), skipping the segments before it."""
    pos, end = 2, len(view)
    for _ in range(_JPEG_MAX_SEGMENTS):
        if pos + 4 > end:
            break
        if view[pos] != 0xFF:
            raise InputError(f'damaged JPEG header: no marker at byte {pos}',
                             'damaged jpeg header')
        marker = view[pos + 1]
        if marker == 0xFF:  # a fill byte before the marker
            pos += 1
            continue
        if marker in _JPEG_STANDALONE:
            pos += 2
            continue
        if marker in (0xD8, 0xD9, 0xDA):  # a second start, the end or the scan: no frame
            raise InputError(f'damaged JPEG header: marker 0x{marker:02X} at byte {pos} before '
                             'the frame header', 'damaged jpeg header')
        length = int.from_bytes(view[pos + 2:pos + 4], 'big')
        if marker in _JPEG_SOF:
            if length < 8 or pos + 9 > end:
                break
            height = int.from_bytes(view[pos + 5:pos + 7], 'big')
            width = int.from_bytes(view[pos + 7:pos + 9], 'big')
            return width, height
        if length < 2:
            raise InputError(f'damaged JPEG header: segment length {length} at byte {pos}',
                             'damaged jpeg header')
        pos += 2 + length
    raise InputError(f'damaged JPEG header: no frame header (SOF) in the first {pos} bytes',
                     'damaged jpeg header')


def as_byte_array(data) -> np.ndarray:
    """`data` (bytes, array.array('B'), uint8 ndarray, list of ints) as a flat uint8 array."""
    if isinstance(data, np.ndarray):
        if data.dtype != np.uint8:
            raise InputError(f'encoded image data must be bytes, got a {data.dtype} array',
                             'image data type')
        return np.ascontiguousarray(data).reshape(-1)
    try:
        return np.frombuffer(data, dtype=np.uint8)
    except TypeError:
        try:
            return np.asarray(data, dtype=np.uint8).reshape(-1)
        except (TypeError, ValueError, OverflowError) as error:
            raise InputError(f'encoded image data must be bytes: {error}',
                             'image data type') from None
