"""The node with a depth topic: paired frames get depth, the others run RGB-only, counted."""
import numpy as np
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile
from sensor_msgs.msg import Image

from test_node import FakePipeline, Probe, _spin_answer, make_node, spin_until


class DepthRecordingPipeline(FakePipeline):
    """FakePipeline that records the depth it was given (None: RGB only)."""

    def __init__(self):
        super().__init__()
        self.depths = []

    def __call__(self, image_rgb, intrinsics, depth=None):
        self.depths.append(depth)
        return super().__call__(image_rgb, intrinsics)


def _depth_message(sec, array, encoding='16UC1'):
    msg = Image(height=array.shape[0], width=array.shape[1], encoding=encoding,
                step=array.shape[1] * array.itemsize, data=array.tobytes())
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, 123456789
    return msg


def test_depth_is_paired_by_stamp_and_missing_depth_falls_back(context, capfd):
    pipeline = DepthRecordingPipeline()
    node = make_node(context, pipeline, depth_topic='/test_depth', depth_tolerance_s=0.01)
    probe = Probe(context)
    depth_pub = probe.node.create_publisher(Image, '/test_depth', QoSProfile(depth=10))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(probe.node)
    try:
        assert spin_until(executor, lambda: probe.matched()
                          and depth_pub.get_subscription_count() > 0)
        depth_pub.publish(_depth_message(1, np.full((48, 64), 600, np.uint16)))
        assert spin_until(executor, lambda: len(node._depth._buffer) == 1)
        assert _spin_answer(executor, probe, 1)
        np.testing.assert_allclose(pipeline.depths[-1].depth_m, 0.6, rtol=1e-6)
        assert _spin_answer(executor, probe, 2)  # no depth for this stamp: RGB only
        assert pipeline.depths[-1] is None
        depth_pub.publish(_depth_message(3, np.full((48, 64), 600.0, np.float32), '32FC1'))
        assert spin_until(executor, lambda: len(node._depth._buffer) == 1)
        assert _spin_answer(executor, probe, 3)  # millimetres in a 32FC1 image: refused
        assert pipeline.depths[-1] is None
        assert node.stats.totals['depth_fallback'] == 2
        err = capfd.readouterr().err
        assert 'RGB-only' in err and 'depth image' in err and 'millimetres' in err
    finally:
        executor.shutdown()
        node.destroy_node()
        probe.node.destroy_node()
