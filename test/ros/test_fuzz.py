"""Fuzz: random and adversarial Image, CompressedImage and CameraInfo messages at the entry points.

Every message goes to its conversion (image_conversion.image_to_rgb, compressed_image's decoder,
camera_info_to_intrinsics) and, when that gives an image, on to ihoi_core's Pipeline (with a
detector that finds nothing, so only the input handling runs), as the node and the bag tools do.
Each input must give a result or exactly one InputError with a short message; nothing else may
escape. Cases are seeded one by one (a failure names its case); `IHOI_FUZZ_CASES` sets how many
(the suite runs FUZZ_CASES).
"""
import array
import os
import struct
import zlib
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from ihoi_core.pipeline import Pipeline, PipelineConfig
from ihoi_core.types import CameraIntrinsics, InputError
from ihoi_ros.compressed_image import compressed_image_to_rgb
from ihoi_ros.image_conversion import ENCODING_CHANNELS, camera_info_to_intrinsics, image_to_rgb

FUZZ_CASES = 2000  # per message type in the suite; IHOI_FUZZ_CASES overrides
SEED = 20261217
MAX_MESSAGE_CHARS = 1000  # an InputError's text, whatever the input's strings
ENCODINGS = (*ENCODING_CHANNELS, 'RGB8', 'rgb8 ', 'rgb16', '16UC1', '32FC1', 'bayer_rggb8',
             'yuv422', 'nv21', '', '\x00', '\u00e9\u00e8', 'rgb8\nbgr8')
FORMATS = ('jpeg', 'png', 'jpg', 'bgr8; jpeg compressed bgr8', 'rgb8; png compressed rgb8',
           'mono16; png compressed mono16', '16UC1; compressedDepth png', 'tiff', 'JPEG', '',
           'png\x00jpeg')
SIZES = (0, 1, 2, 3, 17, 64, 65535, 100000, 2**31 - 1, 2**32 - 1)
FLOATS = (0.0, -0.0, 1.0, -1.0, 500.0, 1e-308, 1e308, float('nan'), float('inf'),
          float('-inf'), 5e-324)


class NoHands:
    """The detector stage of a Pipeline that finds nothing (only input handling runs)."""

    def detect(self, image_rgb):
        return []

    def close(self):
        pass


@pytest.fixture(scope='module')
def pipeline():
    return Pipeline(PipelineConfig(max_image_pixels=1 << 20), object_model=None,
                    detector=NoHands())


def case_count() -> int:
    return int(os.environ.get('IHOI_FUZZ_CASES', FUZZ_CASES))


def random_text(rng: np.random.Generator) -> str:
    """Short, very long, control characters, non-ASCII."""
    length = int(rng.choice([1, 8, 100, 100_000]))
    alphabet = rng.choice(['ascii', 'unicode', 'control'])
    if alphabet == 'ascii':
        return ''.join(map(chr, rng.integers(32, 127, length)))
    if alphabet == 'unicode':
        return ''.join(map(chr, rng.integers(0x80, 0xD7FF, min(length, 10_000))))
    return ''.join(map(chr, rng.integers(0, 32, length)))


def random_data(rng: np.random.Generator, size: int):
    """`size` bytes in one of the containers messages use (rclpy: array('B'); rosbags: numpy)."""
    raw = rng.bytes(size)
    container = rng.integers(5)
    if container == 0:
        return raw
    if container == 1:
        return array.array('B', raw)
    if container == 2:
        return np.frombuffer(raw, np.uint8)
    if container == 3:
        return bytearray(raw)
    return list(raw) if size <= 4096 else raw


def fuzz_image(rng: np.random.Generator):
    if rng.random() < 0.3:  # a valid message (maybe padded rows), to reach the pipeline
        encoding = str(rng.choice(list(ENCODING_CHANNELS)))
        height, width = (int(v) for v in rng.integers(1, 48, 2))
        step = width * ENCODING_CHANNELS[encoding] + int(rng.integers(0, 5))
        return SimpleNamespace(height=height, width=width, encoding=encoding,
                               is_bigendian=int(rng.integers(0, 2)), step=step,
                               data=random_data(rng, step * height))
    encoding = str(rng.choice(ENCODINGS)) if rng.random() < 0.8 else random_text(rng)
    small = rng.random() < 0.6
    height = int(rng.integers(1, 48)) if small else int(rng.choice(SIZES))
    width = int(rng.integers(1, 48)) if small else int(rng.choice(SIZES))
    channels = ENCODING_CHANNELS.get(encoding, int(rng.integers(1, 5)))
    step = int(rng.choice([width * channels, width * channels + int(rng.integers(1, 9)),
                           0, max(width * channels - 1, 0), int(rng.choice(SIZES))]))
    expected = step * height
    if expected <= 1 << 16 and rng.random() < 0.7:
        size = expected + int(rng.choice([0, 0, 0, -1, 1, -expected]))
    else:
        size = int(rng.integers(0, 4096))
    fields = dict(height=height, width=width, encoding=encoding,
                  is_bigendian=int(rng.integers(0, 2)) if rng.random() < 0.9 else
                  int(rng.integers(2, 256)), step=step)
    data = random_data(rng, max(size, 0))
    if rng.random() < 0.25 and all(0 <= v < 2**32 for v in (height, width, step)) \
            and fields['is_bigendian'] < 256:
        message = Image(**fields)  # a real rclpy message, as the node receives it
        message.data = bytes(data) if not isinstance(data, list) else bytes(data)
        return message
    return SimpleNamespace(**fields, data=data)


def _png(width: int, height: int, payload: bytes) -> bytes:
    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack('>I', len(data)) + kind + data
                + struct.pack('>I', zlib.crc32(kind + data)))
    return (b'\x89PNG\r\n\x1a\n' + chunk(b'IHDR', struct.pack('>IIBBBBB', width, height, 8, 2,
                                                              0, 0, 0))
            + chunk(b'IDAT', zlib.compress(payload)) + chunk(b'IEND', b''))


def fuzz_compressed(rng: np.random.Generator):
    fmt = str(rng.choice(FORMATS)) if rng.random() < 0.85 else random_text(rng)
    kind = rng.integers(8)
    if kind <= 2:  # a real image, possibly truncated or with flipped bytes
        image = rng.integers(0, 256, (int(rng.integers(1, 40)), int(rng.integers(1, 40)),
                                      int(rng.choice([1, 3]))), np.uint8)
        ext = '.png' if 'png' in fmt or rng.random() < 0.5 else '.jpg'
        data = bytearray(cv2.imencode(ext, image)[1].tobytes())
        if kind == 1:
            data = data[:int(rng.integers(1, len(data)))]
        elif kind == 2:
            for index in rng.integers(0, len(data), int(rng.integers(1, 8))):
                data[index] ^= int(rng.integers(1, 256))
        data = bytes(data)
    elif kind == 3:  # a decompression bomb: a small PNG claiming a huge size
        data = _png(int(rng.choice(SIZES)), int(rng.choice(SIZES)), bytes(int(rng.integers(64))))
    elif kind == 4:  # a JPEG whose frame header claims a random size
        data = bytearray(cv2.imencode('.jpg', np.zeros((8, 8, 3), np.uint8))[1].tobytes())
        sof = data.index(b'\xff\xc0')
        data[sof + 5:sof + 9] = struct.pack('>HH', *rng.integers(0, 65536, 2))
        data = bytes(data)
    elif kind == 5:  # the right magic, then noise (random segments, random chunks)
        magic = b'\x89PNG\r\n\x1a\n' if rng.random() < 0.5 else b'\xff\xd8\xff'
        data = magic + rng.bytes(int(rng.integers(0, 2000)))
    elif kind == 6:  # a JPEG of many tiny segments before its frame header
        data = b'\xff\xd8' + b'\xff\xe1\x00\x02' * int(rng.integers(1, 6000)) + rng.bytes(20)
    else:
        data = rng.bytes(int(rng.choice([0, 1, 7, 100, 5000])))
    if rng.random() < 0.25:
        return CompressedImage(format=fmt, data=data)
    return SimpleNamespace(format=fmt, data=random_data_like(rng, data))


def random_data_like(rng: np.random.Generator, data: bytes):
    container = rng.integers(3)
    if container == 0:
        return data
    if container == 1:
        return array.array('B', data)
    return np.frombuffer(data, np.uint8)


def fuzz_camera_info(rng: np.random.Generator):
    def value():
        return float(rng.choice(FLOATS)) if rng.random() < 0.5 else float(rng.normal(0, 800))
    k = [value() for _ in range(9)]
    if rng.random() < 0.3:  # a plausible K with one odd value
        k = [500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0]
        k[int(rng.choice([0, 2, 4, 5, 8]))] = value()
    width = int(rng.choice([640, *SIZES]))
    height = int(rng.choice([480, *SIZES]))
    if rng.random() < 0.25 and width < 2**32 and height < 2**32:
        return CameraInfo(width=width, height=height, k=k)
    if rng.random() < 0.1:
        k = k[:int(rng.integers(0, 9))] if rng.random() < 0.5 else k + [value()]
    return SimpleNamespace(width=width, height=height, k=np.array(k), d=np.array([value()]),
                           distortion_model=random_text(rng) if rng.random() < 0.1 else
                           'plumb_bob')


def call(function, *args):
    """function(*args) -> (result, None) or (None, InputError); anything else fails the test."""
    try:
        return function(*args), None
    except InputError as error:
        assert len(str(error)) <= MAX_MESSAGE_CHARS, str(error)[:200]
        return None, error


def check_image(image, max_pixels: int) -> None:
    assert isinstance(image, np.ndarray) and image.dtype == np.uint8
    assert image.ndim == 3 and image.shape[2] == 3 and image.flags['C_CONTIGUOUS']
    assert 0 < image.shape[0] * image.shape[1] <= max_pixels


@pytest.mark.parametrize('kind', ['image', 'compressed'])
def test_fuzzed_images_give_an_image_or_one_input_error(kind, pipeline):
    make, convert = {'image': (fuzz_image, image_to_rgb),
                     'compressed': (fuzz_compressed, compressed_image_to_rgb)}[kind]
    outcomes = {'image': 0, 'input error': 0}
    for case in range(case_count()):
        rng = np.random.default_rng([SEED, case, kind == 'image'])
        message = make(rng)
        max_pixels = int(rng.choice([1 << 12, 1 << 20, 4096 * 4096]))
        try:
            image, error = call(convert, message, max_pixels)
            if image is not None:
                check_image(image, max_pixels)
                result, error = call(pipeline, image, None)
                assert error is not None or result.hands == []
        except Exception as escaped:
            raise AssertionError(f'{kind} case {case}: {type(escaped).__name__} escaped: '
                                 f'{str(escaped)[:300]}') from escaped
        outcomes['image' if error is None else 'input error'] += 1
    assert outcomes['image'] > case_count() // 20 and outcomes['input error'] > case_count() // 4


def test_fuzzed_camera_infos_give_intrinsics_or_one_input_error(pipeline):
    image = np.zeros((48, 64, 3), np.uint8)
    accepted = 0
    for case in range(case_count()):
        rng = np.random.default_rng([SEED, case, 2])
        message = fuzz_camera_info(rng)
        try:
            intrinsics, error = call(camera_info_to_intrinsics, message)
            if intrinsics is not None:
                assert isinstance(intrinsics, CameraIntrinsics)
                values = (intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy)
                assert all(np.isfinite(values)) and intrinsics.fx > 0 and intrinsics.fy > 0
                result, _ = call(pipeline, image, intrinsics)
                assert result is None or result.hands == []
                accepted += 1
        except Exception as escaped:
            raise AssertionError(f'camera info case {case}: {type(escaped).__name__} escaped: '
                                 f'{str(escaped)[:300]}') from escaped
    assert 0 < accepted < case_count()


def test_fuzzed_arrays_at_the_pipeline_give_a_result_or_one_input_error(pipeline):
    for case in range(case_count() // 4):
        rng = np.random.default_rng([SEED, case, 3])
        shape = tuple(int(rng.choice([0, 1, 3, 4, 31, 100000])) for _ in
                      range(int(rng.integers(1, 5))))
        dtype = rng.choice([np.uint8, np.uint16, np.float32, np.bool_, np.int64])
        if np.prod(shape, dtype=float) > 1e15:  # beyond what numpy can describe
            shape = (100000, 100000, 3)
        image = np.broadcast_to(np.zeros((), dtype), shape)  # no memory for the huge ones
        if rng.random() < 0.1:
            image = image.tolist() if image.size < 100 else 'not an image'
        intrinsics = None
        if rng.random() < 0.5:
            intrinsics = CameraIntrinsics(*(float(rng.choice(FLOATS)) for _ in range(4)),
                                          int(rng.choice(SIZES)), int(rng.choice(SIZES)))
        try:
            result, error = call(pipeline, image, intrinsics)
            assert error is not None or result.hands == []
        except Exception as escaped:
            raise AssertionError(f'array case {case}: {type(escaped).__name__} escaped: '
                                 f'{str(escaped)[:300]}') from escaped
