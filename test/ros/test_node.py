"""The perception node over real rclpy: outputs, headers, bad frames, parameters, shutdown.

Each test gets its own rclpy Context on a ROS_DOMAIN_ID derived from the pid, so parallel test
runs do not hear each other. Timeouts are generous: the machine has 2 shared cores.
"""
import math
import os
import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image, JointState
from visualization_msgs.msg import Marker

from ros_testing import DOMAIN_ID
from ihoi_core.hand_model import ARTICULATION_NAMES
from ihoi_core.types import CameraIntrinsics, HandObject, HandResult, PipelineResult
from ihoi_ros.interface import NodeSettings
from ihoi_ros.node import IhoiNode, StartupError, start_pipeline

REPO = Path(__file__).resolve().parents[2]
SAMPLE_IMAGE = REPO / 'ihoi_core' / 'assets' / 'sample_hand.png'
TIMEOUT_S = 20.0
OUTPUTS = {'joint_states': (JointState, 'hand_joint_states'),
           'keypoints': (PoseArray, 'hand_keypoints'),
           'wrist': (PoseStamped, 'wrist_pose'),
           'hand_mesh': (Marker, 'hand_mesh'),
           'object_mesh': (Marker, 'object_mesh'),
           'debug_image': (Image, 'debug_image')}


@dataclass(frozen=True)
class FakeConfig:
    hand: str = 'largest'


class FakePipeline:
    """Deterministic stand-in for ihoi_core's Pipeline.

    A hand is 'found' unless the image is all black; its articulation carries the RGB of pixel
    (0, 0) / 255 so the test can see the conversion; a pixel (0, 0) of (1, 2, 3) raises, one of
    (4, 5, 6) returns a result that cannot be turned into messages.
    """

    def __init__(self):
        self.config = FakeConfig()
        self.intrinsics_seen = []

    def __call__(self, image_rgb, intrinsics):
        height, width = image_rgb.shape[:2]
        self.intrinsics_seen.append(intrinsics)
        intrinsics = intrinsics or CameraIntrinsics.default_for(width, height)
        if tuple(image_rgb[0, 0]) == (1, 2, 3):
            raise RuntimeError('fake failure')
        result = PipelineResult(intrinsics, timings_ms={'detect': 1.0, 'fit': 2.0})
        if tuple(image_rgb[0, 0]) == (4, 5, 6):  # a result that breaks message building
            result.objects = [HandObject(object(), None, 'ok')]
            return result
        if image_rgb.any():
            articulation = np.zeros((15, 3))
            articulation[0] = image_rgb[0, 0] / 255.0
            c_T_w = np.eye(4)
            c_T_w[:3, 3] = (0.0, 0.0, 0.5)
            c_vertices = np.array([[0, 0, 0.5], [0.05, 0, 0.5], [0, 0.05, 0.5], [0, 0, 0.55]],
                                  np.float32)
            faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], np.int32)
            keypoints = np.linspace([0, 0, 0.5], [0.1, 0.1, 0.6], 21)
            hand = HandResult('right', 0.9, articulation, 1.0, c_T_w,
                              np.linspace([10, 10], [40, 40], 21), keypoints, 1.5, c_vertices,
                              faces)
            result.hands, result.objects = [hand], [HandObject(hand, None, 'no object model')]
        return result


class Probe:
    """A test node: publishes images and camera info, records everything the node publishes."""

    def __init__(self, context, node_name='ihoi_node', image_qos=None, image_topic='image',
                 info_topic='camera_info'):
        self.node = rclpy.create_node('probe', context=context)
        self.received = {key: [] for key in OUTPUTS}
        self.received['diagnostics'] = []
        qos = QoSProfile(depth=10)
        self.subscriptions = []
        for key, (msg_type, topic) in OUTPUTS.items():
            self.subscriptions.append(self.node.create_subscription(
                msg_type, f'/{node_name}/{topic}', self.received[key].append, qos))
        self.node.create_subscription(DiagnosticArray, '/diagnostics',
                                      self.received['diagnostics'].append, 10)
        self.image_pub = self.node.create_publisher(Image, image_topic, image_qos or qos)
        self.info_pub = self.node.create_publisher(CameraInfo, info_topic, qos)

    def matched(self) -> bool:
        return (self.image_pub.get_subscription_count() > 0
                and self.info_pub.get_subscription_count() > 0
                and all(s.get_publisher_count() > 0 for s in self.subscriptions))

    def listen(self, msg_type, topic: str) -> list:
        """The messages the node publishes on one more topic, recorded as they come."""
        messages = []
        self.subscriptions.append(self.node.create_subscription(
            msg_type, topic, messages.append, QoSProfile(depth=10)))
        return messages


def spin_until(executor, condition, timeout_s=TIMEOUT_S) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        executor.spin_once(timeout_sec=0.05)
    return condition()


@contextmanager
def running(context, node, probe):
    """An executor spinning the node and the probe; all shut down on the way out."""
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(probe.node)
    try:
        yield executor
    finally:
        executor.shutdown()
        node.destroy_node()
        probe.node.destroy_node()


def image_message(rgb: np.ndarray, sec: int, encoding='bgr8', padding=4,
                  frame_id='test_camera') -> Image:
    pixels = rgb[:, :, ::-1] if encoding == 'bgr8' else rgb
    height, width = rgb.shape[:2]
    rows = np.concatenate([pixels.reshape(height, -1), np.zeros((height, padding), np.uint8)], 1)
    msg = Image(height=height, width=width, encoding=encoding, step=rows.shape[1],
                data=rows.tobytes())
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, 123456789
    msg.header.frame_id = frame_id
    return msg


def malformed_messages(height=48, width=64):
    """One message per kind of bad frame; 'huge' has one pixel row more than height x width."""
    def message(**changes):
        msg = image_message(np.full((height, width, 3), 200, np.uint8), sec=0)
        for field, value in changes.items():
            setattr(msg, field, value)
        return msg

    good_data = bytes(message().data)
    return {'unsupported encoding': message(encoding='mono16', is_bigendian=1),
            'short step': message(step=width * 3 - 1),
            'truncated data': message(data=good_data[:-7]),
            'zero size': message(width=0, height=0, step=0, data=b''),
            'huge': image_message(np.full((height + 1, width, 3), 200, np.uint8), sec=0)}


def make_node(context, pipeline, cli_args=None, **parameters):
    """The node with small test limits; qos reliable, as the probe publishes (auto re-creates
    the image subscription once it sees the probe, which could lose a frame in a test)."""
    parameters = {'max_image_pixels': 48 * 64, 'diagnostics_period_s': 1.0, 'qos': 'reliable',
                  **parameters}
    overrides = [Parameter(name, value=value) for name, value in parameters.items()]
    return IhoiNode(pipeline=pipeline, context=context, parameter_overrides=overrides,
                    cli_args=cli_args)


class TwoHandsPipeline(FakePipeline):
    """FakePipeline, but an image whose pixel (0, 0) is (7, 7, 7) shows a second hand."""

    def __call__(self, image_rgb, intrinsics):
        result = super().__call__(image_rgb, intrinsics)
        if tuple(image_rgb[0, 0]) == (7, 7, 7):
            from dataclasses import replace as copy_with
            other = copy_with(result.hand, handedness='left',
                              c_mesh_vertices=result.hand.c_mesh_vertices + 0.1)
            result.hands.append(other)
            result.objects.append(HandObject(other, None, 'object stage failed'))
            result.problems.append('left hand: object stage failed: RuntimeError: fake')
        return result


def test_a_second_hand_gets_marker_id_1_and_a_delete_when_it_leaves(context, capfd):
    node = make_node(context, TwoHandsPipeline(), hand='all')
    probe = Probe(context)
    left_states = probe.listen(JointState, '/ihoi_node/left/hand_joint_states')
    with running(context, node, probe) as executor:
        assert spin_until(executor, probe.matched), 'probe and node never matched'
        for sec, value in ((1, 7), (2, 9)):  # two hands, then one
            count = len(probe.received['joint_states'])
            probe.image_pub.publish(image_message(np.full((48, 64, 3), value, np.uint8), sec))
            assert spin_until(executor, lambda: len(probe.received['joint_states']) > count)
        assert spin_until(executor, lambda: len(probe.received['object_mesh']) == 4)
        hands = [(m.header.stamp.sec, m.id, m.action) for m in probe.received['hand_mesh']]
        assert hands == [(1, 1, Marker.ADD), (1, 0, Marker.ADD),
                         (2, 1, Marker.DELETE), (2, 0, Marker.ADD)]
        second = probe.received['hand_mesh'][0]
        assert second.points[0].x == pytest.approx(0.1)  # the other hand's own mesh
        objects = [(m.header.stamp.sec, m.id, m.action) for m in probe.received['object_mesh']]
        assert objects == [(1, 1, Marker.DELETE), (1, 0, Marker.DELETE),
                           (2, 1, Marker.DELETE), (2, 0, Marker.DELETE)]  # no object model
        assert len(probe.received['joint_states']) == 2  # the chosen hand only
        assert [m.header.stamp.sec for m in left_states] == [1]  # the left hand, while seen
        assert 'left hand: object stage failed: RuntimeError: fake' in capfd.readouterr().err


def test_track_ids_on_hand_tracks_and_a_stamp_going_back_starts_new_tracks(context):
    from visualization_msgs.msg import MarkerArray
    node = make_node(context, FakePipeline())
    probe = Probe(context)
    tracks = probe.listen(MarkerArray, '/ihoi_node/hand_tracks')
    with running(context, node, probe) as executor:
        assert spin_until(executor, probe.matched), 'probe and node never matched'
        for count, sec in enumerate((10, 11, 3), start=1):  # 3: the recording looped
            probe.image_pub.publish(image_message(np.full((48, 64, 3), 9, np.uint8), sec))
            assert spin_until(executor, lambda: len(tracks) == count)
        assert [[(m.id, m.text) for m in t.markers] for t in tracks] == \
            [[(0, 'right')], [(0, 'right')], [(1, 'right')]]
        assert spin_until(executor, lambda: len(probe.received['hand_mesh']) == 4)
        assert [m.id for m in probe.received['hand_mesh']] == [0, 0, 0, 1]  # DELETE 0, ADD 1
        assert probe.received['hand_mesh'][2].action == Marker.DELETE


def test_node_answers_with_input_header_and_survives_every_bad_frame(context, capfd):
    pipeline = FakePipeline()
    node = make_node(context, pipeline)
    probe = Probe(context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(probe.node)
    try:
        assert spin_until(executor, probe.matched), 'probe and node never matched'
        rng = np.random.default_rng(3)
        rgb = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
        probe.image_pub.publish(image_message(rgb, sec=1001))
        assert spin_until(executor, lambda: all(probe.received[k] for k in OUTPUTS))
        joint_state = probe.received['joint_states'][-1]
        for key in OUTPUTS:
            header = probe.received[key][-1].header
            assert (header.stamp.sec, header.stamp.nanosec) == (1001, 123456789), key
            assert header.frame_id == 'test_camera', key
        assert list(joint_state.name) == list(ARTICULATION_NAMES)
        np.testing.assert_allclose(joint_state.position[:3], rgb[0, 0] / 255.0)  # bgr8 -> RGB
        assert len(probe.received['keypoints'][-1].poses) == 21
        hand_marker = probe.received['hand_mesh'][-1]
        assert hand_marker.type == Marker.TRIANGLE_LIST and hand_marker.action == Marker.ADD
        assert len(hand_marker.points) == 12
        assert hand_marker.points[1].x == pytest.approx(0.0)  # face 0 = vertices 0, 2, 1
        assert hand_marker.points[1].y == pytest.approx(0.05)
        assert probe.received['object_mesh'][-1].action == Marker.DELETE  # no object model
        assert probe.received['wrist'][-1].pose.position.z == pytest.approx(0.5)
        debug = probe.received['debug_image'][-1]
        assert (debug.encoding, debug.width, debug.height) == ('rgb8', 64, 48)

        for sec, (name, bad) in enumerate(malformed_messages().items(), start=2001):
            bad_before = node.stats.totals['bad']
            probe.image_pub.publish(bad)
            assert spin_until(executor, lambda: node.stats.totals['bad'] == bad_before + 1), name
            answers = len(probe.received['joint_states'])
            probe.image_pub.publish(image_message(rgb, sec=sec))
            assert spin_until(executor, lambda: len(probe.received['joint_states']) > answers), \
                f'no answer to a good frame after the {name} frame'
            assert probe.received['joint_states'][-1].header.stamp.sec == sec
        assert node.stats.totals['bad'] == 5
        log = capfd.readouterr().err
        for problem in ("unsupported image encoding 'mono16'", 'image step 191 is smaller',
                        'truncated image data', 'zero-size image', 'image too large'):
            assert f'frame skipped: {problem}' in log, problem

        probe.image_pub.publish(image_message(np.full((48, 64, 3), (1, 2, 3), np.uint8), 3000))
        assert spin_until(executor, lambda: node.stats.totals['errors'] == 1)
        probe.image_pub.publish(image_message(np.full((48, 64, 3), (4, 5, 6), np.uint8), 3000))
        assert spin_until(executor, lambda: node.stats.totals['errors'] == 2)
        deletes = len(probe.received['hand_mesh'])
        probe.image_pub.publish(image_message(np.zeros((48, 64, 3), np.uint8), sec=3001))
        assert spin_until(executor, lambda: len(probe.received['hand_mesh']) > deletes)
        assert probe.received['hand_mesh'][-1].action == Marker.DELETE  # no hand: no stale mesh
        assert probe.received['hand_mesh'][-1].header.stamp.sec == 3001
        assert probe.received['joint_states'][-1].header.stamp.sec != 3001  # nothing faked

        info = CameraInfo(width=64, height=48, k=[500.0, 0, 30, 0, float('nan'), 20, 0, 0, 1])
        probe.info_pub.publish(info)  # unusable, and no good one yet: the default intrinsics
        assert spin_until(executor,
                          lambda: 'camera_info k has non-finite' in capfd.readouterr().err)
        probe.image_pub.publish(image_message(rgb, sec=3002))
        assert spin_until(executor,
                          lambda: probe.received['joint_states'][-1].header.stamp.sec == 3002)
        assert pipeline.intrinsics_seen[-1] == CameraIntrinsics.default_for(64, 48)
        info.k = [500.0, 0, 30, 0, 510.0, 20, 0, 0, 1]
        probe.info_pub.publish(info)
        assert spin_until(executor, lambda: node._camera_intrinsics is not None)
        probe.image_pub.publish(image_message(rgb, sec=3003))
        assert spin_until(executor,
                          lambda: probe.received['joint_states'][-1].header.stamp.sec == 3003)
        assert pipeline.intrinsics_seen[-1].fy == 510.0
        assert spin_until(executor, lambda: probe.received['diagnostics'])
        values = {kv.key: kv.value for kv in probe.received['diagnostics'][-1].status[0].values}
        assert 'end_to_end_ms_median' in values or 'received_in_window' in values
        for msg in (m for key in OUTPUTS if key != 'debug_image' for m in probe.received[key]):
            assert_finite(msg)
    finally:
        executor.shutdown()
        start = time.monotonic()
        node.destroy_node()
        assert time.monotonic() - start < 2.0
        assert not node.worker_alive
        probe.node.destroy_node()


def test_latest_frame_wins_and_drops_are_counted(context):
    release = threading.Event()
    started = threading.Event()  # the worker holds frame 1

    class SlowPipeline(FakePipeline):
        def __call__(self, image_rgb, intrinsics):
            started.set()
            release.wait(TIMEOUT_S)
            return super().__call__(image_rgb, intrinsics)

    node = make_node(context, SlowPipeline())
    probe = Probe(context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(probe.node)
    try:
        assert spin_until(executor, probe.matched)
        rgb = np.full((48, 64, 3), 50, np.uint8)
        for sec in range(1, 6):  # the first blocks in the pipeline, 2..4 are dropped, 5 waits
            probe.image_pub.publish(image_message(rgb, sec=sec))
            assert spin_until(executor, lambda: node.stats.totals['received'] == sec)
            if sec == 1:  # under load the worker may take a while to pick frame 1 up
                assert spin_until(executor, started.is_set)
        release.set()
        assert spin_until(executor, lambda: len(probe.received['joint_states']) == 2)
        assert [m.header.stamp.sec for m in probe.received['joint_states']] == [1, 5]
        assert node.stats.totals['dropped'] == 3
    finally:
        release.set()
        executor.shutdown()
        node.destroy_node()
        probe.node.destroy_node()


def test_parameters_are_validated_on_set(context):
    pipeline = FakePipeline()
    node = make_node(context, pipeline)
    try:
        def set_one(name, value):
            return node.set_parameters([Parameter(name, value=value)])[0]

        assert not set_one('hand', 'middle').successful
        assert 'largest, right, left' in set_one('hand', 'middle').reason
        assert set_one('hand', 'left').successful and pipeline.config.hand == 'left'
        assert not set_one('fx', -1.0).successful
        assert not set_one('fx', float('nan')).successful
        assert set_one('fx', 600.0).successful and node.settings.fx == 600.0
        assert not set_one('checkpoint', '').successful  # read-only
        assert not set_one('image_topic', 'other').successful  # read-only
        assert not set_one('mesh_resolution', 8).successful
        assert set_one('publish_debug_image', False).successful
        assert node.settings.publish_debug_image is False
    finally:
        node.destroy_node()


def test_bad_start_up_parameters_raise_startup_error(context):
    with pytest.raises(StartupError, match='object model checkpoint not found: /nonexistent'):
        make_node(context, FakePipeline(), checkpoint='/nonexistent/weights.pt')
    with pytest.raises(StartupError, match='invalid topic name'):
        make_node(context, FakePipeline(), image_topic='bad topic')
    with pytest.raises(StartupError, match='hand'):
        make_node(context, FakePipeline(), hand='both')


def test_config_yaml_loads_into_the_node_as_the_defaults(context):
    params_file = REPO / 'config' / 'ihoi.yaml'
    node = IhoiNode(pipeline=FakePipeline(), context=context,
                    cli_args=['--ros-args', '--params-file', str(params_file)])
    try:
        assert node.settings == NodeSettings()
        descriptor = node.describe_parameter('max_hands')
        assert descriptor.read_only and descriptor.integer_range[0].to_value == 4
        assert node.describe_parameter('qos').additional_constraints == \
            'one of auto, reliable, best_effort'
    finally:
        node.destroy_node()


def _spin_answer(executor, probe, sec, timeout_s=TIMEOUT_S) -> bool:
    """Publish a frame stamped `sec` and wait for its joint states."""
    probe.image_pub.publish(image_message(np.full((48, 64, 3), 90, np.uint8), sec))
    return spin_until(executor, lambda: any(m.header.stamp.sec == sec
                                            for m in probe.received['joint_states']), timeout_s)


@pytest.mark.parametrize('publisher_reliability, expected', [
    (ReliabilityPolicy.RELIABLE, ReliabilityPolicy.RELIABLE),
    (ReliabilityPolicy.BEST_EFFORT, ReliabilityPolicy.BEST_EFFORT)])
def test_qos_auto_follows_the_image_publisher(context, publisher_reliability, expected):
    node = make_node(context, FakePipeline(), qos='auto')
    assert node.image_reliability == ReliabilityPolicy.BEST_EFFORT  # no publisher known yet
    probe = Probe(context, image_qos=QoSProfile(depth=5, reliability=publisher_reliability))
    with running(context, node, probe) as executor:
        assert spin_until(executor, node._qos_timer.is_canceled), 'no publisher was seen'
        assert node.image_reliability == expected
        assert spin_until(executor, probe.matched)
        assert _spin_answer(executor, probe, 7)


@pytest.mark.parametrize('qos, expected', [('reliable', ReliabilityPolicy.RELIABLE),
                                           ('best_effort', ReliabilityPolicy.BEST_EFFORT)])
def test_qos_reliable_and_best_effort_are_fixed(context, qos, expected):
    node = make_node(context, FakePipeline(), qos=qos)
    try:
        assert node.image_reliability == expected and node._qos_timer is None
    finally:
        node.destroy_node()


def test_camera_info_topic_follows_the_remapped_image_topic(context):
    pipeline = FakePipeline()
    node = make_node(context, pipeline,
                     cli_args=['--ros-args', '-r', 'image:=/cam/color/image_raw'])
    probe = Probe(context, image_topic='/cam/color/image_raw',
                  info_topic='/cam/color/camera_info')
    with running(context, node, probe) as executor:
        assert node.camera_info_topic == '/cam/color/camera_info'
        assert spin_until(executor, probe.matched)  # the probe's CameraInfo reaches the node
        probe.info_pub.publish(CameraInfo(width=64, height=48,
                                          k=[321.0, 0, 30, 0, 321.0, 20, 0, 0, 1]))
        assert spin_until(executor, lambda: node._camera_intrinsics is not None)
        assert _spin_answer(executor, probe, 5)
        assert pipeline.intrinsics_seen[-1].fx == 321.0
    named = make_node(context, FakePipeline(), camera_info_topic='/other/info')
    off = make_node(context, FakePipeline(), camera_info_topic='none')
    try:
        assert named.camera_info_topic == '/other/info'
        assert not [s for s in off.subscriptions if s.msg_type is CameraInfo]
    finally:
        named.destroy_node()
        off.destroy_node()


def test_uncalibrated_camera_info_does_not_block_frames(context, capfd):
    """K all zeros (ROS's 'uncalibrated'): every frame is answered with the parameters'
    intrinsics, with one warning; a NaN CameraInfo after a good one keeps the good one."""
    pipeline = FakePipeline()
    node = make_node(context, pipeline, fx=400.0)
    probe = Probe(context)
    with running(context, node, probe) as executor:
        assert spin_until(executor, probe.matched)
        for sec in range(1, 31):
            probe.info_pub.publish(CameraInfo(width=640, height=480))
            assert _spin_answer(executor, probe, sec), f'frame {sec} not answered'
        assert len(probe.received['joint_states']) == 30
        assert {(i.fx, i.fy, i.cx, i.cy) for i in pipeline.intrinsics_seen} == \
            {(400.0, 400.0, 32.0, 24.0)}
        warnings = [line for line in capfd.readouterr().err.splitlines()
                    if 'uncalibrated' in line]
        assert len(warnings) == 1, warnings
        assert 'k is all zeros' in warnings[0] and 'fx, fy, cx, cy parameters' in warnings[0]

        probe.info_pub.publish(CameraInfo(width=64, height=48,
                                          k=[500.0, 0, 30, 0, 510.0, 20, 0, 0, 1]))
        assert spin_until(executor, lambda: node._camera_intrinsics is not None)
        probe.info_pub.publish(CameraInfo(width=64, height=48,
                                          k=[math.nan, 0, 30, 0, 510.0, 20, 0, 0, 1]))
        assert spin_until(executor, lambda: 'last good CameraInfo' in capfd.readouterr().err)
        assert _spin_answer(executor, probe, 100)
        kept = pipeline.intrinsics_seen[-1]
        assert (kept.fx, kept.fy, kept.cx, kept.cy) == (500.0, 510.0, 30.0, 20.0)


def test_mesh_resolution_default_matches_the_object_loader():
    import inspect
    from ihoi_core.object_loading import MESH_RESOLUTIONS, load_object_model
    default = inspect.signature(load_object_model).parameters['mesh_resolution'].default
    assert NodeSettings().mesh_resolution == default and default in MESH_RESOLUTIONS


@pytest.mark.skipif(not SAMPLE_IMAGE.is_file(), reason='ihoi_core/assets/sample_hand.png missing')
def test_node_with_the_real_pipeline_on_the_sample_image(context):
    from ihoi_core.image_io import read_image_rgb
    from ihoi_core.pipeline import Pipeline
    rgb = read_image_rgb(str(SAMPLE_IMAGE))
    height, width = rgb.shape[:2]
    pipeline = Pipeline()
    node = make_node(context, pipeline, max_image_pixels=height * width)
    probe = Probe(context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(probe.node)
    try:
        assert spin_until(executor, probe.matched)
        probe.image_pub.publish(image_message(rgb, sec=42, encoding='rgb8', padding=0))
        assert spin_until(executor, lambda: all(probe.received[k] for k in OUTPUTS), 60.0)
        for key in OUTPUTS:
            header = probe.received[key][-1].header
            assert (header.stamp.sec, header.frame_id) == (42, 'test_camera'), key
        joint_state = probe.received['joint_states'][-1]
        assert list(joint_state.name) == list(ARTICULATION_NAMES)
        assert np.all(np.isfinite(joint_state.position)) and np.any(joint_state.position)
        keypoints = probe.received['keypoints'][-1].poses
        assert len(keypoints) == 21 and all(0.05 < p.position.z < 5.0 for p in keypoints)
        hand_marker = probe.received['hand_mesh'][-1]
        assert hand_marker.action == Marker.ADD and len(hand_marker.points) > 1000
        for count, (name, bad) in enumerate(malformed_messages(height, width).items(), 1):
            probe.image_pub.publish(bad)
            assert spin_until(executor, lambda: node.stats.totals['bad'] == count, 60.0), name
        answers = len(probe.received['joint_states'])
        probe.image_pub.publish(image_message(rgb, sec=43, encoding='rgb8', padding=0))
        assert spin_until(executor, lambda: len(probe.received['joint_states']) > answers, 60.0)
        assert probe.received['joint_states'][-1].header.stamp.sec == 43
    finally:
        executor.shutdown()
        start = time.monotonic()
        node.destroy_node()
        assert time.monotonic() - start < 2.0 and not node.worker_alive
        pipeline.close()
        probe.node.destroy_node()


@pytest.mark.parametrize('object_async', [True, False])
def test_every_frame_gets_its_object_mesh_with_object_async_on_and_off(context, object_async):
    from ihoi_core.image_io import read_image_rgb
    from ihoi_core.object_loading import load_object_model
    from ihoi_core.pipeline import Pipeline, PipelineConfig
    rgb = read_image_rgb(str(SAMPLE_IMAGE))
    height, width = rgb.shape[:2]
    pipeline = Pipeline(PipelineConfig(hand='largest'), load_object_model(''))
    node = make_node(context, pipeline, max_image_pixels=height * width,
                     object_async=object_async)
    probe = Probe(context)
    try:
        with running(context, node, probe) as executor:
            assert spin_until(executor, probe.matched)
            for sec in (7, 8, 9):  # the first frame of a track waits for its own object
                probe.image_pub.publish(image_message(rgb, sec=sec, encoding='rgb8', padding=0))

                def answered(sec=sec):
                    return [m for m in probe.received['object_mesh']
                            if m.header.stamp.sec == sec]
                assert spin_until(executor, answered, 60.0)
                assert [(m.id, m.action) for m in answered()] == [(0, Marker.ADD)], sec
                assert len(answered()[0].points) > 100
            assert (node.video._objects is not None) == object_async
        assert not node.worker_alive
    finally:
        pipeline.close()


def _run_node(*ros_args, timeout_s=90.0, interrupt_after=None):
    """Run `python -m ihoi_ros.node` -> (return code, output, seconds from SIGINT to exit).

    With `interrupt_after`, SIGINT is sent once a line containing it is printed. A watchdog kills
    the process after `timeout_s` so a hung node fails the test instead of hanging it.
    """
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN_ID), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONPATH=str(REPO) + os.pathsep + os.environ.get('PYTHONPATH', ''))
    command = [sys.executable, '-m', 'ihoi_ros.node', '--ros-args', *ros_args]
    process = subprocess.Popen(command, cwd=REPO, env=env, stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True)
    watchdog = threading.Timer(timeout_s, process.kill)
    watchdog.start()
    try:
        lines, interrupted_s = [], None
        for line in process.stdout:
            lines.append(line)
            if interrupt_after is not None and interrupted_s is None and interrupt_after in line:
                interrupted_s = time.monotonic()
                process.send_signal(signal.SIGINT)
        process.wait()
    finally:
        watchdog.cancel()
    seconds = None if interrupted_s is None else time.monotonic() - interrupted_s
    return process.returncode, ''.join(lines), seconds


def test_missing_checkpoint_is_one_error_line_and_exit_code_1():
    returncode, output, _ = _run_node('-p', 'checkpoint:=/nonexistent/ihoi.pt')
    assert returncode == 1, output
    assert 'Traceback' not in output
    errors = [line for line in output.splitlines() if 'ERROR' in line]
    assert len(errors) == 1 and 'checkpoint not found: /nonexistent/ihoi.pt' in errors[0], output


def test_corrupt_checkpoint_is_one_error_line_and_exit_code_1(tmp_path):
    corrupt = tmp_path / 'corrupt.pt'
    corrupt.write_bytes(b'not a checkpoint' * 10)
    returncode, output, _ = _run_node('-p', f'checkpoint:={corrupt}')
    assert returncode == 1, output
    assert 'Traceback' not in output
    errors = [line for line in output.splitlines() if 'ERROR' in line]
    assert len(errors) == 1 and 'checkpoint' in errors[0], output


def test_sigint_shuts_the_real_node_down_cleanly():
    returncode, output, seconds = _run_node('-p', 'checkpoint:=none',
                                            interrupt_after='listening on')
    assert returncode == 0, output
    assert 'Traceback' not in output
    assert seconds is not None and seconds < 5.0  # 2 s for the worker, then teardown


def assert_finite(msg):
    """No NaN or inf anywhere in a message's float fields."""
    for name in msg.get_fields_and_field_types():
        value = getattr(msg, name)
        if hasattr(value, 'get_fields_and_field_types'):
            assert_finite(value)
        elif isinstance(value, float):
            assert np.isfinite(value), name
        elif isinstance(value, (list, tuple)) or hasattr(value, 'typecode'):
            for item in value:
                if hasattr(item, 'get_fields_and_field_types'):
                    assert_finite(item)
                elif isinstance(item, float):
                    assert np.isfinite(item), name


@pytest.mark.skipif(not SAMPLE_IMAGE.is_file(), reason='ihoi_core/assets/sample_hand.png missing')
def test_tracking_parameters_reach_mediapipe_and_follow_a_moving_hand():
    from ihoi_core.image_io import read_image_rgb
    pipeline = start_pipeline(NodeSettings(checkpoint='none', max_hands=1, tracking=True))
    try:
        detector = pipeline.config.detector
        assert (detector.max_num_hands, detector.static_image_mode, detector.retry_padded) == \
            (1, False, False)
        image = read_image_rgb(str(SAMPLE_IMAGE))
        for shift in range(0, 40, 8):  # a hand moving 8 px per frame: tracked in every one
            result = pipeline(np.roll(image, shift, axis=1))
            assert len(result.hands) == 1 and result.hand.reprojection_error_px < 10.0
    finally:
        pipeline.close()


def test_hand_length_parameter_sets_the_fitted_size_and_the_depth():
    from ihoi_core.hand_model import HAND_LENGTH_M
    from ihoi_core.image_io import read_image_rgb
    image = read_image_rgb(str(SAMPLE_IMAGE))
    hands = {}
    for length in (0.0, 0.15, 0.21):
        pipeline = start_pipeline(NodeSettings(checkpoint='none', hand_length_m=length))
        try:
            hands[length] = pipeline(image).hand
        finally:
            pipeline.close()
    assert hands[0.15].scale == pytest.approx(0.15 / HAND_LENGTH_M)
    assert hands[0.21].scale == pytest.approx(0.21 / HAND_LENGTH_M)
    # The same image: the larger hand must be further away, in proportion.
    depth = {k: h.c_T_w[2, 3] for k, h in hands.items()}
    assert depth[0.21] / depth[0.15] == pytest.approx(0.21 / 0.15, rel=0.02)
    assert hands[0.0].scale != pytest.approx(hands[0.15].scale)  # 0: estimated, as before
