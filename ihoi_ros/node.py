"""The ihoi perception node: Image (+ CameraInfo) in, the fitted hand and the held object out.

Wiring only. The image callback puts the message into a size-1 queue that drops the oldest; one
worker thread converts it (image_conversion.py), runs the pipeline (ihoi_core), builds the
messages (result_messages.py) and publishes them, each stamped with the input image's header.
Topics and parameters are declared in interface.py.
"""
from __future__ import annotations

import signal
import sys
import threading
import time
import traceback
from dataclasses import replace

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from ihoi_core.overlap import FrameQueue
from ihoi_core.overlay import draw_overlay
from ihoi_core.settings import build_pipeline
from ihoi_core.types import CameraIntrinsics, InputError
from ihoi_core.video import VideoPipeline
from ihoi_ros import interrupt_requested, note_interrupt
from ihoi_ros.bag_play import message_class
from ihoi_ros.compressed_image import compressed_image_to_rgb
from ihoi_ros.depth_pairing import DepthPairer
from ihoi_ros.image_conversion import camera_info_to_intrinsics, image_to_rgb
from ihoi_ros.interface import (OUTPUT_TOPICS, PARAMETER_SPECS, PARAMETERS, NodeSettings,
                                ParameterSpec, camera_info_topic_for, parameter_problem)
from ihoi_ros.result_messages import ResultMessages, result_messages
from ihoi_ros.worker import StageStats, ThrottledWarnings, window_summary

SHUTDOWN_TIMEOUT_S = 2.0  # the worker is joined within this on destroy_node()
QOS_CHECK_PERIOD_S = 0.5  # qos auto: how often the image topic's publishers are looked up
RELIABLE_INPUT_QOS = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)


def parameter_descriptor(spec: ParameterSpec) -> ParameterDescriptor:
    """The ROS descriptor of a parameter declared in interface.NodeSettings."""
    descriptor = ParameterDescriptor(description=spec.description, read_only=spec.read_only)
    if spec.choices:
        descriptor.additional_constraints = f'one of {", ".join(map(str, spec.choices))}'
    if spec.range and spec.type is int:
        descriptor.integer_range = [IntegerRange(from_value=spec.range[0],
                                                 to_value=spec.range[1])]
    elif spec.range:
        descriptor.floating_point_range = [FloatingPointRange(from_value=spec.range[0],
                                                              to_value=spec.range[1])]
    return descriptor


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
            for spec in PARAMETERS:
                self.declare_parameter(spec.name, spec.default, parameter_descriptor(spec))
        except (ParameterException, ValueError, TypeError) as error:
            raise StartupError(f'invalid parameter: {error}') from None
        self.settings = NodeSettings(**{spec.name: self.get_parameter(spec.name).value
                                        for spec in PARAMETERS})
        self.add_post_set_parameters_callback(self._apply_parameters)
        self._owns_pipeline = pipeline is None
        self.pipeline = start_pipeline(self.settings) if pipeline is None else pipeline
        video_config = self.settings.pipeline_settings().video_config()
        # Track ids, smoothing and fusion: the state of this node's one camera stream.
        self.video = VideoPipeline(self.pipeline, video_config) if video_config.tracks else None
        self.stats = StageStats()
        self._queue = FrameQueue(self.settings.fresh_frames,
                                 on_drop=lambda: self.stats.count('dropped'))
        self._warnings = ThrottledWarnings(period_s=5.0)
        self._camera_intrinsics = None  # of the last usable CameraInfo
        self._marker_ids = 1  # Marker ids the last frame used (a later frame deletes the rest)
        self._closing = False
        self._publishers_by_topic = {  # interface.OUTPUT_TOPICS' name: publisher
            topic.name: self.create_publisher(message_class(topic.msgtype), f'~/{topic.name}',
                                              QoSProfile(depth=topic.depth))
            for topic in OUTPUT_TOPICS}
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._image_sub = self._subscribe_image(self.settings.qos == 'reliable')
        self._qos_timer = None
        if self.settings.qos == 'auto':  # best-effort until the publishers are known
            self._qos_timer = self.create_timer(QOS_CHECK_PERIOD_S, self._match_image_publishers)
            self._match_image_publishers()  # nodes of this process are known already
        self.camera_info_topic = self.settings.camera_info_topic or camera_info_topic_for(
            self.resolve_topic_name(self.settings.image_topic))
        if self.camera_info_topic != 'none':
            camera_info_qos = (RELIABLE_INPUT_QOS if self.settings.qos == 'reliable'
                               else qos_profile_sensor_data)  # best-effort takes any publisher
            self.create_subscription(CameraInfo, self.camera_info_topic, self._on_camera_info,
                                     camera_info_qos)
        self._depth = None  # RGB only
        if self.settings.depth_topic:  # depth_pairing.py: nearest stamp within the tolerance
            self._depth = DepthPairer(self.settings.depth_tolerance_s, self.settings.depth_scale,
                                      wait_s=self.settings.depth_wait_s)
            self.create_subscription(Image, self.settings.depth_topic, self._depth.add,
                                     qos_profile_sensor_data)
        self.create_timer(self.settings.diagnostics_period_s, self._report)
        self._worker = threading.Thread(target=self._work, name='ihoi_worker', daemon=True)
        self._worker.start()
        self.get_logger().info(f'listening on {self._image_sub.topic_name}, publishing on '
                               f'{self.get_fully_qualified_name()}/*')

    def _subscribe_image(self, reliable: bool):
        """The image subscription: Image, or CompressedImage on <remapped image>/compressed as
        image_transport's `compressed`; lost messages are counted."""
        qos = RELIABLE_INPUT_QOS if reliable else qos_profile_sensor_data
        image_type, topic = Image, self.settings.image_topic
        if self.settings.image_transport == 'compressed':
            image_type, topic = CompressedImage, f'{self.resolve_topic_name(topic)}/compressed'
        return self.create_subscription(
            image_type, topic, self._on_image, qos,
            event_callbacks=SubscriptionEventCallbacks(message_lost=self._on_message_lost))

    def _match_image_publishers(self) -> None:
        """qos auto: once the image topic has publishers, subscribe reliably if all of them are.

        A best-effort subscription matches reliable publishers too; a reliable one gets large
        frames from a reliable publisher, which retransmits the fragments that were lost.
        """
        publishers = self.get_publishers_info_by_topic(self._image_sub.topic_name)
        if not publishers:
            return
        self._qos_timer.cancel()  # decided once, as rosbag2 does
        if all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in publishers):
            self.destroy_subscription(self._image_sub)
            self._image_sub = self._subscribe_image(reliable=True)
            self.get_logger().info(f'{self._image_sub.topic_name} has reliable publishers: '
                                   'subscribed reliably')

    @property
    def image_reliability(self) -> ReliabilityPolicy:
        """The reliability of the image subscription now."""
        return self._image_sub.qos_profile.reliability

    def _on_image(self, msg: Image | CompressedImage) -> None:
        self.stats.count('received')
        self._queue.put(msg)

    def _on_message_lost(self, status) -> None:
        """Frames the middleware saw go missing in transport (/diagnostics: lost_total)."""
        self.stats.count('lost', status.total_count_change)

    def _on_camera_info(self, msg: CameraInfo) -> None:
        try:
            self._camera_intrinsics = camera_info_to_intrinsics(msg)
        except InputError as error:
            using = ('the last good CameraInfo' if self._camera_intrinsics is not None else
                     'the fx, fy, cx, cy parameters or the default intrinsics')
            self._warn(f'{error}: ignored, frames use {using}')

    def _work(self) -> None:
        while not self._queue.closed:
            item = self._queue.take(timeout=0.5)
            if item is None:
                continue
            try:
                self._process(*item)
            except Exception as error:  # noqa: BLE001 (one failing frame must not stop the node)
                self.stats.count('errors')
                self.get_logger().debug(traceback.format_exc())
                self._warn(f'frame skipped, processing failed: {type(error).__name__}: {error}',
                           f'processing failed: {type(error).__name__}')

    def _process(self, msg: Image | CompressedImage, received_s: float) -> None:
        """Run the pipeline on one frame and publish; a bad frame is skipped with a warning."""
        settings, start_s = self.settings, time.perf_counter()
        timings_ms = {'queue_wait': (start_s - received_s) * 1e3}
        to_rgb = compressed_image_to_rgb if isinstance(msg, CompressedImage) else image_to_rgb
        try:
            image_rgb = to_rgb(msg, settings.max_image_pixels)
            intrinsics = self._intrinsics(settings, image_rgb.shape[1], image_rgb.shape[0])
            timings_ms['convert'] = (time.perf_counter() - start_s) * 1e3
            depth = self._depth_for(msg.header)
            depth_kw = {} if depth is None else {'depth': depth}
            stamp_s = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            result = self.video(image_rgb, intrinsics, stamp_s, **depth_kw) if self.video else \
                self.pipeline(image_rgb, intrinsics, **depth_kw)
        except InputError as error:
            self.stats.count('bad')
            self._warn(f'frame skipped: {error}', error.kind)
            return
        if getattr(result, 'depth_status', 'none') not in ('none', 'ok'):
            self.stats.count('depth_fallback')  # refused by the pipeline (e.g. its size)
        # counted before publishing: whoever waits for the answer reads it settled
        self.stats.count('depth_placed', sum(hand.depth_used for hand in result.hands))
        publish_start_s = time.perf_counter()
        overlay = None
        debug_image_pub = self._publishers_by_topic['debug_image']
        if settings.publish_debug_image and debug_image_pub.get_subscription_count():
            # costly (docs/realtime.md): drawn only while something subscribes
            overlay = draw_overlay(image_rgb, result)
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

    def _depth_for(self, header):
        """The frame's depth image, or None (RGB only; a missing or unusable one is counted
        as depth_fallback on /diagnostics and warned about per cause)."""
        if self._depth is None:
            return None
        try:
            return self._depth.depth_for(header)
        except InputError as error:
            self.stats.count('depth_fallback')
            self._warn(f'frame runs RGB-only: {error}', error.kind)
            return None

    def _publish(self, messages: ResultMessages) -> None:
        for topic in OUTPUT_TOPICS:
            publisher = self._publishers_by_topic[topic.name]
            for message in topic.messages_in(messages):
                publisher.publish(message)

    def _intrinsics(self, settings: NodeSettings, width: int, height: int) -> CameraIntrinsics:
        """The last usable CameraInfo's intrinsics, else the parameters' (0 = default)."""
        if self._camera_intrinsics is not None:
            return self._camera_intrinsics
        return CameraIntrinsics.from_values(width, height, settings.fx, settings.fy,
                                            settings.cx, settings.cy)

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
        if (counts.get('bad') or counts.get('errors') or counts.get('lost')
                or not counts.get('received')):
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
        changes = {p.name: p.value for p in parameters if p.name in PARAMETER_SPECS}
        self.settings = replace(self.settings, **changes)
        if 'hand' in changes and self.pipeline.config.hand != changes['hand']:
            self.pipeline.config = replace(self.pipeline.config, hand=changes['hand'])

    def destroy_node(self) -> None:
        """Stop the worker (joined within SHUTDOWN_TIMEOUT_S), then the node."""
        self._closing = True
        self._queue.close(drop_waiting=True)
        self._worker.join(timeout=SHUTDOWN_TIMEOUT_S)
        if self.video is not None:
            self.video.close(SHUTDOWN_TIMEOUT_S)  # object_async's thread, after its frame
        if self._worker.is_alive():
            self.get_logger().warning(
                f'worker still busy after {SHUTDOWN_TIMEOUT_S} s; leaving it (daemon thread)')
        elif self._owns_pipeline and hasattr(self.pipeline, 'close'):
            self.pipeline.close()
        super().destroy_node()

    @property
    def worker_alive(self) -> bool:
        return self._worker.is_alive()


def start_pipeline(settings: NodeSettings):
    """ihoi_core's Pipeline for these settings; StartupError (one line) when it cannot be built."""
    try:
        return build_pipeline(settings.pipeline_settings())
    except Exception as error:  # noqa: BLE001 (missing weights, MediaPipe: one line, no traceback)
        raise StartupError(f'cannot start the pipeline: {type(error).__name__}: {error}') from None


def main(args=None) -> int:
    """Run the node until Ctrl-C or an external shutdown (exit code 0), 1 when it cannot start.

    A Ctrl-C at any moment exits without a traceback. Before spin it is only noted (see
    ihoi_ros/__init__.py) and checked between the start's steps; rclpy's own handler, installed
    by rclpy.init, also shuts the context down, which ends spin. The shutdown is not cut short by
    a second Ctrl-C (the worker is joined within SHUTDOWN_TIMEOUT_S).
    """
    signal.signal(signal.SIGINT, note_interrupt)
    if interrupt_requested():
        return 0
    executor = node = None
    try:
        rclpy.init(args=args)
        # The executor exists before the node says it is listening: a Ctrl-C while rclpy.spin()
        # would still be building one left a traceback from the half-built executor.
        executor = SingleThreadedExecutor()
        node = IhoiNode()
        if not interrupt_requested():
            executor.add_node(node)
            executor.spin()
    except ExternalShutdownException:
        pass
    except StartupError as error:
        if interrupt_requested() or not rclpy.ok():
            return 0
        rclpy.logging.get_logger('ihoi_node').error(str(error))
        return 1
    except Exception:  # noqa: BLE001 (rclpy's errors once a Ctrl-C shut the context down)
        if rclpy.ok() and not interrupt_requested():
            raise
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
