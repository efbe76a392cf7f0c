"""The ihoi perception node: Image (+ CameraInfo) in, the fitted hand and the held object out.

Wiring only. The image callback puts the message into a size-1 queue that drops the oldest; one
worker thread converts it (image_conversion.py), runs the pipeline (ihoi_core), builds the
messages (result_messages.py) and publishes them, each stamped with the input image's header.
"""
from __future__ import annotations

import signal
import sys
import threading
import time
import traceback
from dataclasses import dataclass, fields, replace

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseArray, PoseStamped
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.validate_topic_name import validate_topic_name
from sensor_msgs.msg import CameraInfo, Image, JointState
from visualization_msgs.msg import Marker

from ihoi_core.object_loading import MESH_RESOLUTIONS, load_object_model, resolve_checkpoint
from ihoi_core.overlay import draw_overlay
from ihoi_core.pipeline import HAND_CHOICES
from ihoi_core.refine import RefineConfig
from ihoi_core.types import InputError
from ihoi_ros.image_conversion import (DEFAULT_MAX_IMAGE_PIXELS, camera_info_to_intrinsics,
                                       fallback_intrinsics, image_to_rgb)
from ihoi_ros.result_messages import SIDES, ResultMessages, result_messages
from ihoi_ros.worker import LatestFrameQueue, StageStats, ThrottledWarnings, window_summary

SHUTDOWN_TIMEOUT_S = 2.0  # the worker is joined within this on destroy_node()
# Per side (~/left/..., ~/right/...): (ResultMessages field after '<side>_', topic, type)
SIDE_TOPICS = (('joint_state', 'hand_joint_states', JointState),
               ('keypoints', 'hand_keypoints', PoseArray),
               ('wrist_pose', 'wrist_pose', PoseStamped))


@dataclass(frozen=True)
class NodeSettings:
    """The node's parameters; each field is a ROS parameter of the same name and default."""

    image_topic: str = 'image'  # sensor_msgs/Image: rgb8, bgr8, rgba8, bgra8 or mono8
    camera_info_topic: str = 'camera_info'  # sensor_msgs/CameraInfo; '' = use fx, fy, cx, cy
    hand: str = 'all'  # which hands get an object: all, largest, right or left
    max_hands: int = 2  # hands MediaPipe looks for per frame
    tracking: bool = False  # MediaPipe's video mode: follow tracked hands, detect only when lost
    hand_length_m: float = 0.0  # the operator's hand length, wrist to middle fingertip; 0 = guess
    fx: float = 0.0  # fallback intrinsics (pixels) until a CameraInfo arrives; 0 = default
    fy: float = 0.0
    cx: float = 0.0
    cy: float = 0.0
    checkpoint: str = ''  # object model weights; '' = the shipped ones (if any), 'none' = hands
    mesh_resolution: int = 64  # marching-cubes grid of the object mesh, cells per side
    refine: bool = False  # test-time refinement of the hand against the object (costs time)
    refine_iterations: int = RefineConfig().iterations  # its iteration budget (Adam steps)
    publish_debug_image: bool = True  # publish ~/debug_image (the overlay)
    reliable_qos: bool = False  # reliable subscriptions (bag replay) instead of sensor-data QoS
    max_image_pixels: int = DEFAULT_MAX_IMAGE_PIXELS  # larger images are skipped with a warning
    diagnostics_period_s: float = 5.0  # how often /diagnostics and the log get a summary


_DEFAULT_NOTE = ('0 = default: focal length = the longer image side, principal point = the '
                 'image centre')
_FOCAL_RANGE = FloatingPointRange(from_value=0.0, to_value=100000.0)
DESCRIPTORS = {  # name: ParameterDescriptor; read_only where a runtime change cannot take effect
    'image_topic': ParameterDescriptor(
        description='Input sensor_msgs/Image topic (rgb8, bgr8, rgba8, bgra8, mono8)',
        read_only=True),
    'camera_info_topic': ParameterDescriptor(
        description="Input sensor_msgs/CameraInfo topic; '' = use the fx, fy, cx, cy parameters",
        read_only=True),
    'hand': ParameterDescriptor(
        description='Which hands get an object: all (each its own: Marker id k is hand k and '
                    'its object; id 0 and the joint states, keypoints and wrist pose are the '
                    'largest hand), or only the largest, the largest right or the largest left',
        additional_constraints=f'one of {", ".join(HAND_CHOICES)}'),
    'max_hands': ParameterDescriptor(
        description='Hands MediaPipe looks for per frame (1 for a single operator: with '
                    'tracking, that halves the detection time)', read_only=True,
        integer_range=[IntegerRange(from_value=1, to_value=4)]),
    'tracking': ParameterDescriptor(
        description="MediaPipe's video mode: tracked hands are followed from frame to frame and "
                    'the palm detector runs only while fewer than max_hands are tracked. For '
                    'camera streams and bag replay in order; off = detect on every frame',
        read_only=True),
    'hand_length_m': ParameterDescriptor(
        description="The operator's hand length in metres, wrist crease to middle fingertip "
                    "(every hand gets it), instead of MediaPipe's size estimate (off by 16% on "
                    'our renders); the object network then sees the right hand size. 0 = '
                    'estimate the size from the image', read_only=True,
        floating_point_range=[FloatingPointRange(from_value=0.0, to_value=0.4)]),
    'fx': ParameterDescriptor(description=f'Fallback focal length x, pixels; {_DEFAULT_NOTE}',
                              floating_point_range=[_FOCAL_RANGE]),
    'fy': ParameterDescriptor(description=f'Fallback focal length y, pixels; {_DEFAULT_NOTE}',
                              floating_point_range=[_FOCAL_RANGE]),
    'cx': ParameterDescriptor(description=f'Fallback principal point x, pixels; {_DEFAULT_NOTE}',
                              floating_point_range=[_FOCAL_RANGE]),
    'cy': ParameterDescriptor(description=f'Fallback principal point y, pixels; {_DEFAULT_NOTE}',
                              floating_point_range=[_FOCAL_RANGE]),
    'checkpoint': ParameterDescriptor(
        description="Object model weights file; '' = the shipped weights if the package has "
                    "them, 'none' = hands only",
        read_only=True),
    'mesh_resolution': ParameterDescriptor(
        description='Finest marching-cubes grid of the object mesh, cells per side of the '
                    f'24 cm box: one of {", ".join(map(str, MESH_RESOLUTIONS))}', read_only=True,
        integer_range=[IntegerRange(from_value=16, to_value=128)]),
    'refine': ParameterDescriptor(
        description='Test-time refinement of the hand against the predicted object (paper Sec. '
                    '3.4); adds a second object pass per frame', read_only=True),
    'refine_iterations': ParameterDescriptor(
        description='Iteration budget of the refinement (Adam steps); more costs about 7 ms '
                    'each', read_only=True,
        integer_range=[IntegerRange(from_value=1, to_value=200)]),
    'publish_debug_image': ParameterDescriptor(
        description='Publish ~/debug_image, the image with the fitted hand drawn over it '
                    '(drawn only while something subscribes)'),
    'reliable_qos': ParameterDescriptor(
        description='Reliable input subscriptions (bag replay) instead of sensor-data QoS',
        read_only=True),
    'max_image_pixels': ParameterDescriptor(
        description='Images with more pixels are skipped with a warning', read_only=True,
        integer_range=[IntegerRange(from_value=1, to_value=1 << 28)]),
    'diagnostics_period_s': ParameterDescriptor(
        description='Seconds between summaries on /diagnostics and in the log', read_only=True,
        floating_point_range=[FloatingPointRange(from_value=0.5, to_value=600.0)]),
}


class StartupError(RuntimeError):
    """The node cannot start (bad parameter, missing checkpoint): main() logs one line, exits 1."""


class IhoiNode(Node):
    """Runs the ihoi pipeline on the latest image and publishes hand and object.

    `pipeline`: any callable `(image_rgb, intrinsics | None) -> PipelineResult`; None builds
    ihoi_core's Pipeline from the parameters (and closes it on destroy_node()).
    """

    def __init__(self, pipeline=None, node_name: str = 'ihoi_node', **node_kwargs):
        super().__init__(node_name, **node_kwargs)
        self.add_on_set_parameters_callback(self._validate_parameters)
        try:
            for item in fields(NodeSettings):
                self.declare_parameter(item.name, item.default, DESCRIPTORS[item.name])
        except (ParameterException, ValueError, TypeError) as error:
            raise StartupError(f'invalid parameter: {error}') from None
        self.settings = NodeSettings(**{item.name: self.get_parameter(item.name).value
                                        for item in fields(NodeSettings)})
        self.add_post_set_parameters_callback(self._apply_parameters)
        self._owns_pipeline = pipeline is None
        self.pipeline = build_pipeline(self.settings) if pipeline is None else pipeline
        self.stats = StageStats()
        self._queue = LatestFrameQueue()
        self._warnings = ThrottledWarnings(period_s=5.0)
        self._camera_info = None  # the latest CameraInfo message, converted per frame
        self._marker_ids = 1  # Marker ids the last frame used (a later frame deletes the rest)
        self._closing = False
        qos = QoSProfile(depth=5)
        self._joint_state_pub = self.create_publisher(JointState, '~/hand_joint_states', qos)
        self._keypoints_pub = self.create_publisher(PoseArray, '~/hand_keypoints', qos)
        self._wrist_pub = self.create_publisher(PoseStamped, '~/wrist_pose', qos)
        self._hand_mesh_pub = self.create_publisher(Marker, '~/hand_mesh', qos)
        self._object_mesh_pub = self.create_publisher(Marker, '~/object_mesh', qos)
        self._debug_image_pub = self.create_publisher(Image, '~/debug_image', qos)
        self._side_pubs = []  # (ResultMessages field, publisher): the largest hand of each side
        for side in SIDES:
            for field_name, topic, msg_type in SIDE_TOPICS:
                self._side_pubs.append((f'{side}_{field_name}', self.create_publisher(
                    msg_type, f'~/{side}/{topic}', qos)))
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        input_qos = qos_profile_sensor_data
        if self.settings.reliable_qos:
            input_qos = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)
        image_sub = self.create_subscription(Image, self.settings.image_topic, self._on_image,
                                             input_qos)
        if self.settings.camera_info_topic:
            self.create_subscription(CameraInfo, self.settings.camera_info_topic,
                                     self._on_camera_info, input_qos)
        self.create_timer(self.settings.diagnostics_period_s, self._report)
        self._worker = threading.Thread(target=self._work, name='ihoi_worker', daemon=True)
        self._worker.start()
        self.get_logger().info(f'listening on {image_sub.topic_name}, publishing on '
                               f'{self.get_fully_qualified_name()}/*')

    def _on_image(self, msg: Image) -> None:
        self.stats.count('received')
        if self._queue.put((msg, time.perf_counter())):
            self.stats.count('dropped')

    def _on_camera_info(self, msg: CameraInfo) -> None:
        self._camera_info = msg

    def _work(self) -> None:
        while not self._queue.closed:
            item = self._queue.get(timeout=0.5)
            if item is None:
                continue
            try:
                self._process(*item)
            except Exception as error:  # noqa: BLE001 (one failing frame must not stop the node)
                self.stats.count('errors')
                self.get_logger().debug(traceback.format_exc())
                self._warn(f'frame skipped, processing failed: {type(error).__name__}: {error}',
                           f'processing failed: {type(error).__name__}')

    def _process(self, msg: Image, received_s: float) -> None:
        """Run the pipeline on one frame and publish; a bad frame is skipped with a warning."""
        settings, start_s = self.settings, time.perf_counter()
        timings_ms = {'queue_wait': (start_s - received_s) * 1e3}
        try:
            image_rgb = image_to_rgb(msg, settings.max_image_pixels)
            intrinsics = self._intrinsics(settings, image_rgb.shape[1], image_rgb.shape[0])
            timings_ms['convert'] = (time.perf_counter() - start_s) * 1e3
            result = self.pipeline(image_rgb, intrinsics)
        except InputError as error:
            self.stats.count('bad')
            self._warn(f'frame skipped: {error}', error.kind)
            return
        publish_start_s = time.perf_counter()
        overlay = None
        if settings.publish_debug_image and self._debug_image_pub.get_subscription_count():
            overlay = draw_overlay(image_rgb, result)  # ~20 ms at 720p: only when watched
        messages = result_messages(msg.header, result, overlay, self._marker_ids)
        for problem in [*result.problems, *messages.problems]:
            self._warn(problem)
        if not self._closing:
            self._publish(messages)
            self._marker_ids = messages.marker_ids
        timings_ms.update(result.timings_ms)
        timings_ms['publish'] = (time.perf_counter() - publish_start_s) * 1e3
        timings_ms['end_to_end'] = (time.perf_counter() - received_s) * 1e3
        self.stats.add_timings(timings_ms)
        self.stats.count('processed')
        self.stats.count('with_hand', int(messages.joint_state is not None))
        self.stats.count('objects', messages.object_meshes)

    def _publish(self, messages: ResultMessages) -> None:
        for name, publisher in self._side_pubs:
            if (message := getattr(messages, name)) is not None:
                publisher.publish(message)
        for marker in messages.other_hand_markers:  # before id 0: see ResultMessages
            self._hand_mesh_pub.publish(marker)
        for marker in messages.other_object_markers:
            self._object_mesh_pub.publish(marker)
        for publisher, message in ((self._joint_state_pub, messages.joint_state),
                                   (self._keypoints_pub, messages.keypoints),
                                   (self._wrist_pub, messages.wrist_pose),
                                   (self._hand_mesh_pub, messages.hand_marker),
                                   (self._object_mesh_pub, messages.object_marker),
                                   (self._debug_image_pub, messages.debug_image)):
            if message is not None:
                publisher.publish(message)

    def _intrinsics(self, settings: NodeSettings, width: int, height: int):
        """The latest CameraInfo's intrinsics, else the parameters', else None (default)."""
        if self._camera_info is not None:
            try:
                return camera_info_to_intrinsics(self._camera_info)
            except InputError as error:
                raise InputError(f"{error} (set camera_info_topic to '' to use the fx, fy, cx, "
                                 'cy parameters instead)') from None
        if any((settings.fx, settings.fy, settings.cx, settings.cy)):
            return fallback_intrinsics(width, height, settings.fx, settings.fy, settings.cx,
                                       settings.cy)
        return None

    def _warn(self, message: str, kind: str | None = None) -> None:
        """Log a warning, rate-limited per `kind` (see ThrottledWarnings)."""
        text = self._warnings.filter(message, kind)
        if text is not None:
            self.get_logger().warning(text)

    def _report(self) -> None:
        """Publish the last window's counts and per-stage latency on /diagnostics and log it."""
        latency_ms, counts = self.stats.take_window()
        line, values = window_summary(latency_ms, counts, self.settings.diagnostics_period_s)
        values.update({f'{event}_total': str(n) for event, n in sorted(self.stats.totals.items())})
        status = DiagnosticStatus(name=f'{self.get_name()}: pipeline', hardware_id='ihoi',
                                  level=DiagnosticStatus.OK, message=line.split(';')[0],
                                  values=[KeyValue(key=k, value=v) for k, v in values.items()])
        if counts.get('bad') or counts.get('errors') or not counts.get('received'):
            status.level = DiagnosticStatus.WARN
        diagnostics = DiagnosticArray(status=[status])
        diagnostics.header.stamp = self.get_clock().now().to_msg()  # not derived from an image
        self._diagnostics_pub.publish(diagnostics)
        self.get_logger().info(f'last {self.settings.diagnostics_period_s:g} s: {line}')

    def _validate_parameters(self, parameters) -> SetParametersResult:
        for parameter in parameters:
            problem = parameter_problem(parameter.name, parameter.value)
            if not problem and parameter.name == 'hand' and not self._can_change_hand():
                problem = 'the injected pipeline has no config.hand to change'
            if problem:
                return SetParametersResult(successful=False,
                                           reason=f'{parameter.name}: {problem}')
        return SetParametersResult(successful=True)

    def _can_change_hand(self) -> bool:
        pipeline = getattr(self, 'pipeline', None)  # None while declaring: nothing to change
        return pipeline is None or hasattr(getattr(pipeline, 'config', None), 'hand')

    def _apply_parameters(self, parameters) -> None:
        changes = {p.name: p.value for p in parameters if p.name in DESCRIPTORS}
        self.settings = replace(self.settings, **changes)
        if 'hand' in changes and self.pipeline.config.hand != changes['hand']:
            self.pipeline.config = replace(self.pipeline.config, hand=changes['hand'])

    def destroy_node(self) -> None:
        """Stop the worker (joined within SHUTDOWN_TIMEOUT_S), then the node."""
        self._closing = True
        self._queue.close()
        self._worker.join(timeout=SHUTDOWN_TIMEOUT_S)
        if self._worker.is_alive():
            self.get_logger().warning(
                f'worker still busy after {SHUTDOWN_TIMEOUT_S} s; leaving it (daemon thread)')
        elif self._owns_pipeline and hasattr(self.pipeline, 'close'):
            self.pipeline.close()
        super().destroy_node()

    @property
    def worker_alive(self) -> bool:
        return self._worker.is_alive()


def parameter_problem(name: str, value) -> str:
    """Why `value` is not acceptable for parameter `name` ('' when it is).

    Types and ranges are checked by rclpy from the descriptors; this checks the meaning.
    """
    if name == 'image_topic' or (name == 'camera_info_topic' and value != ''):
        try:
            validate_topic_name(value)
        except Exception as error:  # noqa: BLE001 (rclpy raises its own exception types)
            return f'invalid topic name {value!r}: {error}'
    if name == 'hand' and value not in HAND_CHOICES:
        return f'must be one of {", ".join(HAND_CHOICES)}, got {value!r}'
    if name in ('fx', 'fy', 'cx', 'cy', 'diagnostics_period_s') and value != value:
        return 'must be a number, got NaN'
    if name == 'mesh_resolution' and value not in MESH_RESOLUTIONS:
        return f'must be one of {", ".join(map(str, MESH_RESOLUTIONS))}, got {value}'
    if name == 'checkpoint':
        try:
            resolve_checkpoint(value)
        except FileNotFoundError as error:
            return str(error)
    return ''


def build_pipeline(settings: NodeSettings):
    """ihoi_core's Pipeline for these settings; StartupError (one line) when it cannot be built."""
    from ihoi_core.hand_fit import HandFitConfig
    from ihoi_core.mediapipe_hands import DetectorConfig
    from ihoi_core.pipeline import Pipeline, PipelineConfig
    try:
        object_model = load_object_model(settings.checkpoint, settings.mesh_resolution)
    except (OSError, ValueError, RuntimeError) as error:  # missing, corrupt, incompatible
        raise StartupError(f'cannot load the object model checkpoint: {error}') from None
    except Exception as error:  # noqa: BLE001 (anything else is still one line, not a traceback)
        raise StartupError(f'cannot load the object model checkpoint {settings.checkpoint!r}: '
                           f'{type(error).__name__}: {error}') from None
    config = PipelineConfig(hand=settings.hand, max_image_pixels=settings.max_image_pixels,
                            detector=DetectorConfig.for_frames(settings.max_hands,
                                                               settings.tracking),
                            fit=HandFitConfig(hand_length_m=settings.hand_length_m or None),
                            refine=settings.refine,
                            refinement=RefineConfig(iterations=settings.refine_iterations))
    try:
        return Pipeline(config, object_model)
    except Exception as error:  # noqa: BLE001 (e.g. MediaPipe missing: one line at start-up)
        raise StartupError(f'cannot start the pipeline: {type(error).__name__}: {error}') from None


def main(args=None) -> int:
    """Run the node until Ctrl-C or an external shutdown (exit code 0), 1 when it cannot start.

    A Ctrl-C at any moment exits without a traceback: during the imports (see
    ihoi_ros/__init__.py), rclpy.init, the node's construction, spin, or the shutdown, which a
    second Ctrl-C does not cut short (the worker is joined within SHUTDOWN_TIMEOUT_S).
    """
    executor = node = None
    try:
        signal.signal(signal.SIGINT, signal.default_int_handler)  # KeyboardInterrupt from here
        rclpy.init(args=args)
        # The executor exists before the node says it is listening: a Ctrl-C while rclpy.spin()
        # would still be building one left a traceback from the half-built executor.
        executor = SingleThreadedExecutor()
        node = IhoiNode()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except StartupError as error:
        rclpy.logging.get_logger('ihoi_node').error(str(error))
        return 1
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # rclpy's shutdown restored the old handler
    return 0


if __name__ == '__main__':
    sys.exit(main())
