"""The bundled demo sequence carries an aligned depth topic, and the demo feeds it to the node."""
import cv2
import numpy as np
import pytest
from rosbags.rosbag2 import Reader

from ihoi_core.image_io import read_image_rgb
from ihoi_ros.bag_io import jazzy_typestore
from ihoi_ros.demo import report, run_demo
from ihoi_ros.make_demo_sequence import (DEMO_IMAGE, DEMO_SEQUENCE, DEPTH_TOPIC, SequenceConfig,
                                         demo_frames, depth_frames, write_sequence)
from ros_testing import DOMAIN_ID

DEPTH_PNG = DEMO_IMAGE.with_name(DEMO_IMAGE.stem + '_depth.png')


def _depth_messages(bag):
    store = jazzy_typestore()
    with Reader(bag) as reader:
        stamps = {}
        for connection, _, raw in reader.messages():
            msg = store.deserialize_cdr(raw, connection.msgtype)
            stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)
            stamps.setdefault(connection.topic, []).append((stamp, msg))
    return stamps


@pytest.mark.skipif(not DEMO_SEQUENCE.is_file(), reason='no bundled demo sequence')
def test_the_bundled_sequence_has_a_depth_image_per_frame_with_its_stamp():
    topics = _depth_messages(DEMO_SEQUENCE)
    images = topics['/camera/image_raw/compressed']
    depths = topics[DEPTH_TOPIC]
    assert [s for s, _ in depths] == [s for s, _ in images] and len(depths) == 12
    msg = depths[0][1]
    assert msg.encoding == '16UC1' and (msg.width, msg.height) == (160, 120)
    mm = np.frombuffer(bytes(msg.data), '<u2').reshape(120, 160)
    assert 200 < np.median(mm[mm > 0]) < 2000  # a hand at arm's length, in millimetres
    assert (mm == 0).mean() > 0.3  # the background has no reading


@pytest.mark.skipif(not DEPTH_PNG.is_file(), reason='no demo render')
def test_the_demo_feeds_the_depth_to_the_node(tmp_path):
    config = SequenceConfig(frames=2, width=320, height=240, blurred_every=0, depth_width=160)
    image = read_image_rgb(str(DEMO_IMAGE))
    frames = demo_frames(image, config)
    depths = depth_frames(cv2.imread(str(DEPTH_PNG), cv2.IMREAD_UNCHANGED), config)
    with_depth = write_sequence(tmp_path / 'rgbd.mcap', frames, config, depths=depths)
    summary = run_demo(with_depth, tmp_path / 'demo', checkpoint='none', domain_id=DOMAIN_ID)
    assert summary['depth_topic'] == DEPTH_TOPIC and summary['with_depth'] == 2
    assert summary['depth_placed'] == 2  # MediaPipe's fit is 0.58x the true size: placed
    assert [frame['depth_placed'] for frame in summary['frames']] == [1, 1]
    assert 'RGB-D: 2 of 2 frames' in report(summary, False, tmp_path / 'demo')
    assert 'in metres in 2 of them' in report(summary, False, tmp_path / 'demo')
    rgb_only = write_sequence(tmp_path / 'rgb.mcap', frames, config)
    summary = run_demo(rgb_only, tmp_path / 'demo2', checkpoint='none', domain_id=DOMAIN_ID)
    assert summary['depth_topic'] == '' and summary['with_depth'] == 0
    assert 'RGB only' in report(summary, False, tmp_path / 'demo2')
