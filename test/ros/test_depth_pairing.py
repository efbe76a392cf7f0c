"""Pairing depth with colour frames by stamp, and depth Image conversion."""
from types import SimpleNamespace

import numpy as np
import pytest

from ihoi_core.types import InputError
from ihoi_ros.depth_pairing import DepthPairer, depth_image_to_array


def _header(ns):
    return SimpleNamespace(stamp=SimpleNamespace(sec=ns // 1_000_000_000,
                                                 nanosec=ns % 1_000_000_000))


def _depth_msg(ns, array, encoding='16UC1', pad=0, bigendian=False):
    h, w = array.shape
    data = array.astype(array.dtype.newbyteorder('>' if bigendian else '<')).tobytes()
    rows = [data[i * w * array.itemsize:(i + 1) * w * array.itemsize] + b'\0' * pad
            for i in range(h)]
    return SimpleNamespace(header=_header(ns), encoding=encoding, height=h, width=w,
                           step=w * array.itemsize + pad, is_bigendian=int(bigendian),
                           data=b''.join(rows))


MS = 1_000_000


def test_nearest_stamp_within_tolerance_pairs_once():
    pairer = DepthPairer(tolerance_s=0.02)
    for t in (0, 33, 66):
        pairer.add(_depth_msg(t * MS, np.full((2, 2), t + 500, np.uint16)))
    assert pairer.take(30 * MS).header.stamp.nanosec == 33 * MS  # nearest, not latest
    with pytest.raises(InputError) as error:  # 66 ms is 46 ms away; 0 and 33 are used up
        pairer.take(20 * MS)
    assert error.value.kind == 'depth stale'
    assert pairer.take(70 * MS).header.stamp.nanosec == 66 * MS
    with pytest.raises(InputError) as error:
        pairer.take(100 * MS)
    assert error.value.kind == 'depth missing'


def test_depth_messages_convert_with_padding_and_byte_order():
    mm = np.array([[0, 500, 1000], [1500, 2000, 65535]], np.uint16)
    np.testing.assert_array_equal(depth_image_to_array(_depth_msg(0, mm, pad=2)), mm)
    np.testing.assert_array_equal(depth_image_to_array(_depth_msg(0, mm, bigendian=True)), mm)
    metres = np.array([[np.nan, 0.5, 1.0]], np.float32)
    np.testing.assert_array_equal(depth_image_to_array(_depth_msg(0, metres, '32FC1')), metres)
    pairer = DepthPairer(0.01, depth_scale=0.0)
    pairer.add(_depth_msg(5 * MS, mm))
    np.testing.assert_allclose(pairer.depth_for(_header(5 * MS)).depth_m[0], [0, 0.5, 1.0])
    for msg, kind in ((_depth_msg(0, mm, 'rgb8'), 'depth encoding'),
                      (SimpleNamespace(**{**vars(_depth_msg(0, mm)), 'data': b'\0' * 5}),
                       'depth step')):
        with pytest.raises(InputError) as error:
            depth_image_to_array(msg)
        assert error.value.kind == kind


def test_all_invalid_and_millimetre_floats_are_refused():
    pairer = DepthPairer(0.01)
    pairer.add(_depth_msg(0, np.zeros((4, 4), np.uint16)))
    with pytest.raises(InputError) as error:
        pairer.depth_for(_header(0))
    assert error.value.kind == 'depth all invalid'
    pairer.add(_depth_msg(0, np.full((4, 4), 600.0, np.float32), '32FC1'))
    with pytest.raises(InputError) as error:
        pairer.depth_for(_header(0))
    assert error.value.kind == 'depth units'


def test_a_frame_waits_for_its_depth_and_a_dead_stream_costs_one_wait():
    import threading
    import time
    pairer = DepthPairer(0.02, wait_s=30.0, dead_after_s=0.0)
    late = threading.Timer(0.05, pairer.add, [_depth_msg(40 * MS, np.ones((2, 2), np.uint16))])
    late.start()  # the aligned depth arrives after its colour frame
    assert pairer.take(40 * MS).header.stamp.nanosec == 40 * MS
    pairer.wait_s = 0.05
    with pytest.raises(InputError) as error:  # the depth stream died: one wait in vain
        pairer.take(80 * MS)
    assert error.value.kind == 'depth missing'
    pairer.wait_s = 30.0
    start = time.monotonic()
    with pytest.raises(InputError):  # the next frames do not wait
        pairer.take(120 * MS)
    assert time.monotonic() - start < 10.0
    pairer.add(_depth_msg(160 * MS, np.ones((2, 2), np.uint16)))  # back: waiting resumes
    late = threading.Timer(0.05, pairer.add, [_depth_msg(200 * MS, np.ones((2, 2), np.uint16))])
    late.start()
    assert pairer.take(200 * MS).header.stamp.nanosec == 200 * MS


def test_after_one_frame_without_depth_the_next_frame_still_waits_for_its_own():
    import threading
    pairer = DepthPairer(0.02, wait_s=0.05)
    pairer.add(_depth_msg(0, np.ones((2, 2), np.uint16)))
    assert pairer.take(0).header.stamp.nanosec == 0
    with pytest.raises(InputError):  # frame 1's depth was dropped: a wait in vain
        pairer.take(33 * MS)
    pairer.wait_s = 30.0
    late = threading.Timer(0.05, pairer.add, [_depth_msg(66 * MS, np.ones((2, 2), np.uint16))])
    late.start()  # the stream is alive (a depth 0.1 s ago): frame 2 waits for its late depth
    assert pairer.take(66 * MS).header.stamp.nanosec == 66 * MS
