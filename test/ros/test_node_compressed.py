"""The live node on image_transport's `compressed` stream: sensor_msgs/CompressedImage in."""
import time

import cv2
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from sensor_msgs.msg import CompressedImage
from visualization_msgs.msg import Marker

from ihoi_core.types import CameraIntrinsics, PipelineResult
from ihoi_ros.compressed_image import rgb_to_compressed_fields
from ihoi_ros.node import IhoiNode, StartupError

TIMEOUT_S = 20.0


class _Recording:
    """A pipeline that finds nothing and keeps the images it was given."""

    config = None

    def __init__(self):
        self.images = []

    def __call__(self, image_rgb, intrinsics):
        self.images.append(image_rgb)
        h, w = image_rgb.shape[:2]
        return PipelineResult(intrinsics or CameraIntrinsics.default_for(w, h))



def spin_until(executor, condition, timeout_s=TIMEOUT_S) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not condition():
        executor.spin_once(timeout_sec=0.05)
    return condition()


def frame_720p() -> np.ndarray:
    """A smooth seeded 1280x720 RGB picture (JPEG keeps it within a few levels)."""
    noise = np.random.default_rng(0).integers(0, 256, (9, 16, 3), np.uint8)
    return cv2.resize(noise, (1280, 720), interpolation=cv2.INTER_CUBIC)


def run_node(context, pipeline, messages, topic='image/compressed', cli_args=None):
    """Publish `messages` (CompressedImage) to a node with image_transport compressed; the
    Markers it published on ~/hand_mesh (one per processed frame) and its counters."""
    node = IhoiNode(pipeline=pipeline, context=context, cli_args=cli_args, parameter_overrides=[
        Parameter('image_transport', value='compressed'), Parameter('qos', value='reliable'),
        Parameter('camera_info_topic', value='none')])
    probe = rclpy.create_node('probe', context=context)
    markers = []
    probe.create_subscription(Marker, '/ihoi_node/hand_mesh', markers.append, 10)
    publisher = probe.create_publisher(CompressedImage, topic, QoSProfile(depth=5))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(probe)
    try:
        assert spin_until(executor, lambda: publisher.get_subscription_count() > 0), \
            f'the node does not subscribe to {topic}'
        for index, message in enumerate(messages):
            publisher.publish(message)
            spin_until(executor, lambda: sum(node.stats.totals[k] for k in (
                'processed', 'bad', 'errors')) > index and len(markers) >= len(
                    pipeline.images))
        spin_until(executor, lambda: len(markers) >= len(pipeline.images), 2.0)
        return markers, dict(node.stats.totals)
    finally:
        executor.shutdown()
        node.destroy_node()
        probe.destroy_node()


def jpeg_message(image_rgb: np.ndarray, sec: int) -> CompressedImage:
    message = CompressedImage(**rgb_to_compressed_fields(image_rgb, 'jpeg', 90))
    message.header.stamp.sec, message.header.frame_id = sec, 'test_camera'
    return message


def test_a_720p_jpeg_stream_is_decoded_and_answered_with_its_header(context):
    image_rgb, pipeline = frame_720p(), _Recording()
    bad = CompressedImage(format='jpeg', data=b'not a jpeg at all')
    markers, totals = run_node(context, pipeline, [jpeg_message(image_rgb, 7), bad,
                                                   jpeg_message(image_rgb, 8)])
    assert (totals.get('processed'), totals.get('bad')) == (2, 1)
    assert [image.shape for image in pipeline.images] == [(720, 1280, 3)] * 2
    difference = np.abs(pipeline.images[0].astype(int) - image_rgb.astype(int))
    assert difference.mean() < 2.0  # decoded as RGB, not BGR: a swap would differ by ~60
    assert [(m.header.stamp.sec, m.header.frame_id) for m in markers] == \
        [(7, 'test_camera'), (8, 'test_camera')]


def test_the_compressed_topic_follows_the_remapped_image_topic(context):
    pipeline = _Recording()
    small = cv2.resize(frame_720p(), (64, 48))
    run_node(context, pipeline, [jpeg_message(small, 1)], topic='/cam/image_raw/compressed',
             cli_args=['--ros-args', '-r', 'image:=/cam/image_raw'])
    assert [image.shape for image in pipeline.images] == [(48, 64, 3)]


def test_an_unknown_image_transport_is_refused_at_start_up(context):
    with pytest.raises(StartupError, match='image_transport'):
        IhoiNode(pipeline=_Recording(), context=context,
                 parameter_overrides=[Parameter('image_transport', value='theora')])
