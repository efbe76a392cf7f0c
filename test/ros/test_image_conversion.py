"""sensor_msgs/Image and CameraInfo conversion: every encoding, padding, and every bad case."""
import array
import math
import re
from types import SimpleNamespace

import numpy as np
import pytest

from ihoi_core.types import CameraIntrinsics, InputError
from ihoi_ros.image_conversion import camera_info_to_intrinsics, image_to_rgb, rgb_to_image_fields

RNG_SEED = 7


def _rgb(height=5, width=7):
    return np.random.default_rng(RNG_SEED).integers(0, 256, (height, width, 3), dtype=np.uint8)


def _message(pixels: np.ndarray, encoding: str, padding: int = 0, is_bigendian: int = 0,
             data_type=bytes):
    """An Image-like message of `pixels` (H, W, C) uint8 with `padding` bytes after each row."""
    height, width = pixels.shape[:2]
    rows = pixels.reshape(height, -1)
    padded = np.concatenate([rows, np.full((height, padding), 0xAB, np.uint8)], axis=1)
    data = padded.tobytes()
    if data_type is array.array:
        data = array.array('B', data)
    elif data_type is np.ndarray:
        data = padded.reshape(-1)
    elif data_type is list:
        data = list(data)
    return SimpleNamespace(height=height, width=width, encoding=encoding,
                           is_bigendian=is_bigendian, step=rows.shape[1] + padding, data=data)


ENCODED = {  # encoding: (pixels as sent, given the RGB image)
    'rgb8': lambda rgb: rgb,
    'bgr8': lambda rgb: rgb[:, :, ::-1],
    'rgba8': lambda rgb: np.concatenate([rgb, np.full(rgb.shape[:2] + (1,), 9, np.uint8)], 2),
    'bgra8': lambda rgb: np.concatenate([rgb[:, :, ::-1],
                                         np.full(rgb.shape[:2] + (1,), 9, np.uint8)], 2),
}


@pytest.mark.parametrize('encoding', sorted(ENCODED))
@pytest.mark.parametrize('padding', [0, 3, 16])
@pytest.mark.parametrize('data_type', [bytes, array.array, np.ndarray, list])
def test_color_encodings_give_the_rgb_image(encoding, padding, data_type):
    rgb = _rgb()
    msg = _message(np.ascontiguousarray(ENCODED[encoding](rgb)), encoding, padding,
                   data_type=data_type)
    out = image_to_rgb(msg)
    assert out.dtype == np.uint8 and out.shape == rgb.shape and out.flags['C_CONTIGUOUS']
    np.testing.assert_array_equal(out, rgb)


@pytest.mark.parametrize('padding', [0, 1, 5])
def test_mono8_is_replicated_to_three_channels(padding):
    gray = _rgb()[:, :, 0]
    out = image_to_rgb(_message(gray[:, :, None], 'mono8', padding))
    np.testing.assert_array_equal(out, np.stack([gray] * 3, axis=2))


def test_is_bigendian_does_not_change_one_byte_channels():
    rgb = _rgb()
    np.testing.assert_array_equal(image_to_rgb(_message(rgb, 'rgb8', is_bigendian=1)), rgb)


def test_output_owns_its_memory():
    rgb = _rgb()
    data = bytearray(rgb.tobytes())
    msg = SimpleNamespace(height=5, width=7, encoding='rgb8', is_bigendian=0, step=21, data=data)
    out = image_to_rgb(msg)
    data[0] = (data[0] + 1) % 256
    assert out[0, 0, 0] == rgb[0, 0, 0]


def test_rgb_to_image_fields_round_trip():
    rgb = _rgb(4, 6)
    fields = rgb_to_image_fields(rgb)
    assert fields['encoding'] == 'rgb8' and fields['step'] == 18
    np.testing.assert_array_equal(image_to_rgb(SimpleNamespace(**fields)), rgb)


def _bad(**changes):
    msg = _message(_rgb(4, 6), 'rgb8', padding=2)
    for name, value in changes.items():
        setattr(msg, name, value)
    return msg


@pytest.mark.parametrize('msg, expected', [
    (_bad(encoding='mono16', is_bigendian=1), "unsupported image encoding 'mono16'"),
    (_bad(encoding='16UC1'), "unsupported image encoding '16UC1'"),
    (_bad(encoding='yuv422'), 'supported: rgb8, bgr8, rgba8, bgra8, mono8'),
    (_bad(encoding=''), "unsupported image encoding ''"),
    (_bad(step=17), 'step 17 is smaller than width x channels = 6 x 3 = 18'),
    (_bad(step=0), 'step 0 is smaller'),
    (_bad(data=b'\x00' * (20 * 4 - 1)), 'truncated image data: 79 bytes, expected'),
    (_bad(data=b''), 'truncated image data: 0 bytes'),
    (_bad(data=b'\x00' * (20 * 4 + 20)), 'oversized image data: 100 bytes'),
    (_bad(width=0), 'zero-size image: 0x4'),
    (_bad(height=0, data=b''), 'zero-size image: 6x0'),
])
def test_malformed_images_raise_input_error_naming_the_problem(msg, expected):
    with pytest.raises(InputError, match=re.escape(expected)):
        image_to_rgb(msg)


def test_huge_image_is_refused_before_its_data_is_read():
    msg = SimpleNamespace(height=5000, width=5000, encoding='rgb8', is_bigendian=0,
                          step=15000, data=None)  # data would fail if it were touched
    with pytest.raises(InputError, match='image too large: 5000x5000 = 25000000 pixels exceeds '
                                         'max_image_pixels=16777216'):
        image_to_rgb(msg)
    small = _message(_rgb(4, 6), 'rgb8')
    with pytest.raises(InputError, match='max_image_pixels=23'):
        image_to_rgb(small, max_pixels=23)
    assert image_to_rgb(small, max_pixels=24).shape == (4, 6, 3)


def _camera_info(k, width=640, height=480):
    return SimpleNamespace(k=k, width=width, height=height)


def test_camera_info_gives_intrinsics():
    intrinsics = camera_info_to_intrinsics(
        _camera_info(array.array('d', [500.0, 0, 320.5, 0, 510.0, 240.25, 0, 0, 1])))
    values = (intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy)
    assert values == (500, 510, 320.5, 240.25)
    assert (intrinsics.width, intrinsics.height) == (640, 480)


@pytest.mark.parametrize('info, expected', [
    (_camera_info([500.0, 0, 320, 0, math.nan, 240, 0, 0, 1]), 'non-finite'),
    (_camera_info([math.inf, 0, 320, 0, 500, 240, 0, 0, 1]), 'non-finite'),
    (_camera_info([0.0] * 9), r'uncalibrated \(k is all zeros\)'),
    (_camera_info([0.0, 0, 320, 0, 500, 240, 0, 0, 1]), 'focal lengths must be positive'),
    (_camera_info([-500.0, 0, 320, 0, 500, 240, 0, 0, 1]), 'focal lengths must be positive'),
    (_camera_info([500.0, 0, 320, 0, 500, 240, 0, 0, 1], width=0), 'image size must be positive'),
    (_camera_info([500.0, 0, 320]), 'k must have 9 elements, got 3'),
])
def test_unusable_camera_info_raises_input_error_naming_the_cause(info, expected):
    with pytest.raises(InputError, match=expected):
        camera_info_to_intrinsics(info)


def test_from_values_one_focal_length_serves_both_axes():
    values = (lambda i: (i.fx, i.fy, i.cx, i.cy))
    assert values(CameraIntrinsics.from_values(640, 480)) == (640, 640, 320, 240)
    assert values(CameraIntrinsics.from_values(640, 480, fx=615.0)) == (615, 615, 320, 240)
    assert values(CameraIntrinsics.from_values(640, 480, fy=615.0)) == (615, 615, 320, 240)
    assert values(CameraIntrinsics.from_values(640, 480, 0.0, 0.0, 0.0, 0.0)) == \
        (640, 640, 320, 240)  # 0 = not given, as the node's parameters say
    assert values(CameraIntrinsics.from_values(640, 480, 500.0, 510.0, None, 200.0)) == \
        (500, 510, 320, 200)
    with pytest.raises(InputError, match='non-finite'):
        CameraIntrinsics.from_values(640, 480, fx=math.nan)
    with pytest.raises(InputError, match='focal lengths must be positive'):
        CameraIntrinsics.from_values(640, 480, fx=-1.0)
