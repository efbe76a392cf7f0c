"""Every bag we write reads back, message by message, with rosbags' strict reader and rclpy."""
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.serde import SerdeError
from sensor_msgs.msg import CameraInfo, Image, JointState

from ihoi_core.image_io import read_image_rgb
from ihoi_core.types import CameraIntrinsics, HandObject, HandResult, ObjectMesh, PipelineResult
from ihoi_ros.bag_io import BagWriter, jazzy_typestore
from ihoi_ros.bag_process import BagProcessConfig, process_bag
from ihoi_ros.interface import OUTPUT_TOPICS
from ihoi_ros.cdr import exact_cdr, msgtype_of, serialize
from ihoi_ros.demo import run_demo
from ihoi_ros.make_demo_sequence import DEMO_SEQUENCE, SequenceConfig, write_sequence
from ros_testing import read_both_ways

REPO = Path(__file__).resolve().parents[2]
SAMPLE_IMAGE = REPO / 'ihoi_core' / 'assets' / 'sample_hand.png'
DOMAIN_ID = 200 + os.getpid() % 15
SIZE = (320, 240)
NODE = '/ihoi_node'
FACES = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], np.int32)


class _LeftAndRight:
    """A pipeline that sees a right and a left hand, each holding a tetrahedron."""

    config = None

    def __call__(self, image_rgb, intrinsics):
        h, w = image_rgb.shape[:2]
        result = PipelineResult(intrinsics or CameraIntrinsics.default_for(w, h),
                                timings_ms={'total': 0.0})
        for k, side in enumerate(('right', 'left')):
            c_T_w = np.eye(4)
            c_T_w[:3, 3] = (0.1 * k, 0.0, 0.5)
            c_keypoints = np.linspace([0, 0, 0.5], [0.1, 0.1, 0.6], 21) + [0.1 * k, 0, 0]
            result.hands.append(HandResult(side, 0.9, np.full((15, 3), 0.1), 1.0, c_T_w,
                                           np.linspace([10, 10], [40, 40], 21) + 50 * k,
                                           c_keypoints, 1.0, c_keypoints[:4], FACES))
        result.objects = [HandObject(hand, ObjectMesh(hand.c_mesh_vertices + 0.01, FACES), 'ok')
                          for hand in result.hands]
        return result


def joint_state() -> JointState:
    message = JointState(name=['index_mcp_x', 'index_mcp_y', 'index_mcp_z'],
                         position=[0.1, -0.2, 0.3])
    message.header.frame_id, message.header.stamp.sec = 'camera', 7
    return message


def test_rclpy_leaves_stray_bytes_after_a_joint_state_and_serialize_cuts_them():
    message, store = joint_state(), jazzy_typestore()
    raw = serialize_message(message)
    with pytest.raises(SerdeError, match='size mismatch'):
        store.deserialize_cdr(raw, 'sensor_msgs/msg/JointState')
    exact = serialize(message)
    assert len(raw) - len(exact) == 8
    decoded = store.deserialize_cdr(exact, 'sensor_msgs/msg/JointState')
    assert list(decoded.name) == list(message.name)
    np.testing.assert_array_equal(decoded.position, message.position)
    assert deserialize_message(exact, JointState) == message


def test_exact_cdr_leaves_exact_and_unknown_data_alone():
    info = CameraInfo(width=4, height=3, d=[0.0] * 5, distortion_model='plumb_bob')
    data = serialize_message(info)
    assert exact_cdr(data, 'sensor_msgs/msg/CameraInfo') == data
    assert exact_cdr(b'\x00\x01\x00\x00garbage', 'no_such/msg/Type') == b'\x00\x01\x00\x00garbage'
    assert exact_cdr(b'\x00\x01\x00\x00', 'sensor_msgs/msg/CameraInfo') == b'\x00\x01\x00\x00'
    assert msgtype_of(info) == 'sensor_msgs/msg/CameraInfo'


def write_input_bag(path: Path, storage: str, frames: int) -> None:
    writer = BagWriter(path, storage)
    writer.add_topic('/cam/camera_info', 'sensor_msgs/msg/CameraInfo')
    writer.add_topic('/cam/image_raw', 'sensor_msgs/msg/Image')
    rng = np.random.default_rng(0)
    for index in range(frames):
        info = CameraInfo(width=SIZE[0], height=SIZE[1],
                          k=[300.0, 0.0, SIZE[0] / 2, 0.0, 300.0, SIZE[1] / 2, 0.0, 0.0, 1.0])
        info.header.stamp.sec, info.header.frame_id = 1000 + index, 'test_camera'
        rgb = rng.integers(0, 256, (SIZE[1], SIZE[0], 3), np.uint8)
        image = Image(height=SIZE[1], width=SIZE[0], encoding='rgb8', step=3 * SIZE[0],
                      data=rgb.tobytes(), header=info.header)
        writer.write('/cam/camera_info', index * 10**8, serialize(info))
        writer.write('/cam/image_raw', index * 10**8 + 1000, serialize(image))
    writer.close()


@pytest.mark.parametrize('storage', ['sqlite3', 'mcap'])
def test_every_topic_of_an_ihoi_bag_output_reads_with_rosbags_and_rclpy(tmp_path, storage):
    write_input_bag(tmp_path / 'in', storage, frames=2)
    summary = process_bag(BagProcessConfig(str(tmp_path / 'in'), str(tmp_path / 'out'),
                                           storage=storage), _LeftAndRight())
    assert summary.status == 'complete', summary.error
    messages = read_both_ways(tmp_path / 'out')
    expected = {f'{NODE}/{topic.name}' for topic in OUTPUT_TOPICS}
    assert expected <= set(messages)
    assert {topic: len(m) for topic, m in messages.items() if 'mesh' not in topic} == \
        {topic: 2 for topic in messages if 'mesh' not in topic}
    assert [len(m) for t, m in messages.items() if 'mesh' in t] == [4, 4]  # ids 1 and 0
    left = messages[f'{NODE}/left/hand_joint_states'][0]
    assert len(left.name) == 45 and np.allclose(left.position, 0.1)


def test_a_demo_sequence_reads_with_rosbags_and_rclpy(tmp_path):
    config = SequenceConfig(frames=2, width=64, height=48, compressed=False)
    frames = [(np.full((48, 64, 3), 40 * i, np.uint8), CameraIntrinsics.default_for(64, 48))
              for i in range(2)]
    messages = read_both_ways(write_sequence(tmp_path / 'seq', frames, config, 'sqlite3'))
    assert sorted(len(m) for m in messages.values()) == [2, 2]


@pytest.mark.skipif(not DEMO_SEQUENCE.is_file(), reason='no bundled demo sequence')
def test_the_bundled_demo_sequence_reads_with_rosbags_and_rclpy():
    messages = read_both_ways(DEMO_SEQUENCE)
    assert len(set(len(m) for m in messages.values())) == 1 and len(messages) == 3  # + depth


@pytest.mark.skipif(not SAMPLE_IMAGE.is_file(), reason='no sample hand render')
def test_every_topic_the_demo_records_reads_with_rosbags_and_rclpy(tmp_path):
    image = read_image_rgb(str(SAMPLE_IMAGE))
    image = cv2.resize(image, SIZE, interpolation=cv2.INTER_AREA)
    config = SequenceConfig(frames=2, width=SIZE[0], height=SIZE[1])
    frames = [(image, CameraIntrinsics.default_for(*SIZE)),
              (np.zeros_like(image), CameraIntrinsics.default_for(*SIZE))]
    bag = write_sequence(tmp_path / 'in.mcap', frames, config)
    summary = run_demo(bag, tmp_path / 'demo', checkpoint='none', domain_id=DOMAIN_ID)
    assert [r['hand'] for r in summary['frames']] == [True, False]
    messages = read_both_ways(tmp_path / 'demo' / 'bag')
    assert len(messages[f'{NODE}/hand_joint_states']) == 1
    assert len(messages[f'{NODE}/hand_mesh']) == 2
