"""Soak test: the node with the real pipeline under a steady image stream, in one process.

    python -m ihoi_ros.soak --seconds 600 --rate 30 --json soak.json

Publishes one image at `--rate` Hz, watches ~/debug_image (so the overlay is drawn), measures
end-to-end latency (publish -> ~/hand_mesh, which the node publishes for every processed frame,
ADD or DELETE), samples the process's RSS once a second, and prints and writes RSS and latency
percentiles at the start and at the end, plus the dropped-frame count. Memory flat and latency
not growing = the start and end figures agree.
"""
from __future__ import annotations

import argparse
import json
import os
import struct
import sys
import time
from pathlib import Path

import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from sensor_msgs.msg import Image, JointState
from visualization_msgs.msg import Marker

from ihoi_core.image_io import read_image_rgb
from ihoi_core.types import InputError
from ihoi_ros.image_conversion import rgb_to_image_fields
from ihoi_ros.node import IhoiNode, StartupError

DEFAULT_IMAGE = Path(__file__).resolve().parents[1] / 'ihoi_core' / 'assets' / 'sample_hand.png'
WARM_UP_S = 5.0  # first seconds left out of the 'start' figures (model loading, caches)


def rss_mb() -> float:
    """Resident set size of this process, MiB (Linux /proc)."""
    with open('/proc/self/status') as status:
        for line in status:
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    return float('nan')


def percentiles(values_ms: list[float]) -> dict:
    if not values_ms:
        return {'count': 0}
    p50, p90, p99 = np.percentile(values_ms, [50, 90, 99])
    return {'count': len(values_ms), 'p50_ms': round(float(p50), 1),
            'p90_ms': round(float(p90), 1), 'p99_ms': round(float(p99), 1),
            'max_ms': round(float(max(values_ms)), 1)}


class Feeder:
    """Publishes the image at a fixed rate and times each frame's answer on ~/hand_mesh."""

    def __init__(self, context, image_rgb: np.ndarray, rate_hz: float, node_name='ihoi_node'):
        self.node = rclpy.create_node('ihoi_soak_feeder', context=context)
        self.fields = rgb_to_image_fields(image_rgb)
        self.publisher = self.node.create_publisher(Image, 'image', QoSProfile(depth=5))
        qos = QoSProfile(depth=50)
        self.mesh_sub = self.node.create_subscription(  # raw: no Python copy of the mesh
            Marker, f'/{node_name}/hand_mesh', self._on_mesh, qos, raw=True)
        self.node.create_subscription(JointState, f'/{node_name}/hand_joint_states',
                                      self._on_joint_state, qos)
        self.debug_images = 0  # watched, so the node draws its overlay as under RViz
        self.node.create_subscription(Image, f'/{node_name}/debug_image', self._on_debug_image,
                                      qos, raw=True)
        self.sent_s: dict[tuple[int, int], float] = {}
        self.answers: list[tuple[float, float]] = []  # (seconds since start, latency ms)
        self.published = self.with_hand = 0
        self.start_s = time.perf_counter()
        self.node.create_timer(1.0 / rate_hz, self._publish)

    def _publish(self) -> None:
        self.published += 1
        message = Image(**self.fields)
        message.header.frame_id = 'soak_camera'
        message.header.stamp.sec, message.header.stamp.nanosec = self.published, 0
        self.sent_s[(self.published, 0)] = time.perf_counter()
        if len(self.sent_s) > 1000:  # frames dropped by the node never get an answer
            for key in sorted(self.sent_s)[:500]:
                del self.sent_s[key]
        self.publisher.publish(message)

    def _on_mesh(self, data: bytes) -> None:
        now = time.perf_counter()
        stamp = struct.unpack_from('<iI', data, 4)  # after the 4-byte CDR encapsulation
        sent = self.sent_s.pop(stamp, None)
        if sent is not None:
            self.answers.append((now - self.start_s, (now - sent) * 1e3))

    def _on_joint_state(self, _msg: JointState) -> None:
        self.with_hand += 1

    def _on_debug_image(self, _data: bytes) -> None:
        self.debug_images += 1


def run(args) -> dict:
    image_rgb = read_image_rgb(args.image)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=args.domain_id)
    rss_before_mb = rss_mb()
    node = IhoiNode(context=context, parameter_overrides=[
        Parameter('checkpoint', value=args.checkpoint),
        Parameter('diagnostics_period_s', value=args.diagnostics_period_s)])
    feeder = Feeder(context, image_rgb, args.rate)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(feeder.node)
    rss_samples, next_sample_s = [], 0.0
    try:
        while (elapsed_s := time.perf_counter() - feeder.start_s) < args.seconds:
            executor.spin_once(timeout_sec=0.05)
            if elapsed_s >= next_sample_s:
                rss_samples.append((elapsed_s, rss_mb()))
                next_sample_s += 1.0
    finally:
        executor.shutdown()
        stop_s = time.perf_counter()
        node.destroy_node()
        shutdown_s = time.perf_counter() - stop_s
        worker_joined = not node.worker_alive
        feeder.node.destroy_node()
        rclpy.try_shutdown(context=context)
    window_s = min(60.0, (args.seconds - WARM_UP_S) / 3.0)
    start_ms = [ms for t, ms in feeder.answers if WARM_UP_S <= t < WARM_UP_S + window_s]
    end_ms = [ms for t, ms in feeder.answers if t >= args.seconds - window_s]
    rss_start = [mb for t, mb in rss_samples if WARM_UP_S <= t < WARM_UP_S + window_s]
    rss_end = [mb for t, mb in rss_samples if t >= args.seconds - window_s]
    totals = node.stats.totals
    return {
        'image': str(args.image), 'image_size': list(image_rgb.shape[1::-1]),
        'seconds': args.seconds, 'rate_hz': args.rate, 'window_s': round(window_s, 1),
        'frames_published': feeder.published, 'frames_received': totals['received'],
        'frames_processed': totals['processed'], 'frames_dropped': totals['dropped'],
        'frames_bad': totals['bad'], 'frames_failed': totals['errors'],
        'frames_with_hand': feeder.with_hand, 'debug_images': feeder.debug_images,
        'processed_hz': round(totals['processed'] / args.seconds, 2),
        'rss_mb_before_node': round(rss_before_mb, 1),
        'rss_mb_start': round(float(np.median(rss_start)), 1) if rss_start else None,
        'rss_mb_end': round(float(np.median(rss_end)), 1) if rss_end else None,
        'rss_mb_max': round(max(mb for _, mb in rss_samples), 1),
        'latency_start': percentiles(start_ms), 'latency_end': percentiles(end_ms),
        'shutdown_s': round(shutdown_s, 3), 'worker_joined': worker_joined,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--seconds', type=float, default=600.0, help='how long to stream')
    parser.add_argument('--rate', type=float, default=30.0, help='images per second')
    parser.add_argument('--image', default=str(DEFAULT_IMAGE), help='the image to stream')
    parser.add_argument('--checkpoint', default='',
                        help="object model weights: '' = shipped ones, 'none' = hands only")
    parser.add_argument('--json', default='soak.json', help='where to write the figures')
    parser.add_argument('--domain-id', type=int, default=100 + os.getpid() % 100,
                        help='ROS_DOMAIN_ID (default: from the pid, to stay apart)')
    parser.add_argument('--diagnostics-period-s', type=float, default=5.0)
    args = parser.parse_args(argv)
    if args.seconds <= WARM_UP_S + 3:
        parser.error(f'--seconds must exceed {WARM_UP_S + 3:g}')
    try:
        figures = run(args)
    except (StartupError, OSError, InputError) as error:
        print(f'soak: {error}', file=sys.stderr)
        return 1
    Path(args.json).write_text(json.dumps(figures, indent=2) + '\n')
    print(json.dumps(figures, indent=2))
    print(f'written to {args.json}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
