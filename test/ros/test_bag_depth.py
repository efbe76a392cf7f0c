"""`ihoi bag --depth-topic`: frames paired with depth get it, the others run RGB-only, noted."""
import numpy as np
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import Image

from ihoi_core.types import CameraIntrinsics, PipelineResult
from ihoi_ros.bag_io import BagWriter
from ihoi_ros.bag_process import BagProcessConfig, process_bag

from test_bag import IMAGE_TOPIC, SIZE, read_bag, write_input_bag

DEPTH_TOPIC = '/cam/aligned_depth_to_color/image_raw'


class _DepthRecorder:
    """A pipeline that finds nothing and records the depth it got."""

    config = None

    def __init__(self):
        self.depths = []

    def __call__(self, image_rgb, intrinsics, depth=None):
        self.depths.append(depth)
        return PipelineResult(intrinsics or CameraIntrinsics.default_for(*SIZE))

    def close(self):
        pass


@pytest.mark.parametrize('depth_after_ns', [-10, 30_000_000])
def test_bag_pairs_depth_by_stamp_and_notes_the_frames_without(tmp_path, depth_after_ns):
    """Depth recorded just before its frame, or 30 ms after it (as a RealSense's aligned depth
    usually is): the same pairing. Frame 1 has none; the nearest, frame 2's, is 1 s off."""
    images = [np.full((SIZE[1], SIZE[0], 3), 50, np.uint8)] * 3
    frames = write_input_bag(tmp_path / 'rgb', 'sqlite3', 'raw', images)
    source = read_bag(tmp_path / 'rgb')
    writer = BagWriter(tmp_path / 'in', 'sqlite3')
    writer.add_topic(IMAGE_TOPIC, 'sensor_msgs/msg/Image')
    writer.add_topic(DEPTH_TOPIC, 'sensor_msgs/msg/Image')
    for index, (bag_ns, data) in enumerate(source[IMAGE_TOPIC]):
        if index != 1:  # frame 1 has no depth
            depth = Image(height=SIZE[1], width=SIZE[0], encoding='16UC1', step=SIZE[0] * 2,
                          data=np.full((SIZE[1], SIZE[0]), 700, np.uint16).tobytes())
            depth.header.stamp.sec, depth.header.stamp.nanosec = frames[index]['stamp']
            writer.write(DEPTH_TOPIC, bag_ns + depth_after_ns, serialize_message(depth))
        writer.write(IMAGE_TOPIC, bag_ns, data)
    writer.close()
    pipeline = _DepthRecorder()
    summary = process_bag(BagProcessConfig(str(tmp_path / 'in'), str(tmp_path / 'out'),
                                           depth_topic=DEPTH_TOPIC), pipeline)
    assert summary.status == 'complete' and summary.frames == 3
    assert [d is not None for d in pipeline.depths] == [True, False, True]
    np.testing.assert_allclose(pipeline.depths[0].depth_m, 0.7, rtol=1e-6)
    assert '1 frames ran RGB-only: depth stale' in summary.notes
    assert len(read_bag(tmp_path / 'out')[DEPTH_TOPIC]) == 2  # the depth is copied through
