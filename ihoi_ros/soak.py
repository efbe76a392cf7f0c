"""Soak test: the node with the real pipeline under a mixed valid and invalid image stream.

    python -m ihoi_ros.soak --minutes 10 --json docs/eval/soak_600s.json

Publishes images at `--rate` Hz; every `--invalid-every`-th one is malformed (an unknown
encoding with a long random name, truncated data, a zero size, a huge claimed size, a `step`
shorter than a row, in turn). Watches ~/debug_image (so the overlay is drawn, as under RViz),
times each valid frame's answer on ~/hand_mesh (published for every processed frame, ADD or
DELETE), counts the node's warnings on /rosout, and samples the process's RSS once a second.
It reports, after `WARM_UP_S`, RSS and latency over the first and the last window, processed Hz,
dropped, bad and lost frames (published but never received), warnings per minute and the
shutdown time. Memory flat and latency not growing = the first and last figures agree.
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
from rcl_interfaces.msg import Log
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from sensor_msgs.msg import Image, JointState
from visualization_msgs.msg import Marker

from ihoi_core.image_io import read_image_rgb
from ihoi_core.types import InputError
from ihoi_ros.image_conversion import rgb_to_image_fields
from ihoi_ros.node import IhoiNode, StartupError

REPO = Path(__file__).resolve().parents[1]
DEFAULT_IMAGE = REPO / 'ihoi_core' / 'assets' / 'sample_hand.png'
WARM_UP_S = 5.0  # first seconds left out of the 'first' figures (model loading, caches)
INVALID_KINDS = ('encoding', 'truncated', 'zero size', 'huge', 'short step')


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


def invalid_image_fields(kind: str, valid: dict, rng: np.random.Generator) -> dict:
    """The fields of a malformed Image of `kind` (one of INVALID_KINDS), built from `valid`'s."""
    if kind == 'encoding':  # a different long name every time, as a hostile publisher sends
        return {**valid, 'encoding': 'x' * 1000 + rng.bytes(8).hex()}
    if kind == 'truncated':
        return {**valid, 'data': valid['data'][:len(valid['data']) // 2]}
    if kind == 'zero size':
        return {**valid, 'height': 0, 'width': 0, 'step': 0, 'data': b''}
    if kind == 'huge':  # claims 100000 x 100000 pixels with a few bytes of data
        return {**valid, 'height': 100000, 'width': 100000, 'step': 300000, 'data': bytes(16)}
    if kind == 'short step':
        return {**valid, 'step': valid['width']}
    raise ValueError(f'unknown invalid kind {kind!r}')


class Feeder:
    """Publishes the mixed stream at a fixed rate, times each valid frame's answer on
    ~/hand_mesh and counts the node's warnings on /rosout."""

    def __init__(self, context, image_rgb: np.ndarray, rate_hz: float, invalid_every: int,
                 node_name: str = 'ihoi_node', seed: int = 0):
        self.node = rclpy.create_node('ihoi_soak_feeder', context=context)
        self.node_name, self.invalid_every = node_name, invalid_every
        self.fields = rgb_to_image_fields(image_rgb)
        self.rng = np.random.default_rng(seed)
        self.publisher = self.node.create_publisher(Image, 'image', QoSProfile(depth=5))
        qos = QoSProfile(depth=50)
        self.mesh_sub = self.node.create_subscription(  # raw: no Python copy of the mesh
            Marker, f'/{node_name}/hand_mesh', self._on_mesh, qos, raw=True)
        self.node.create_subscription(JointState, f'/{node_name}/hand_joint_states',
                                      self._on_joint_state, qos)
        self.debug_images = 0  # watched, so the node draws its overlay as under RViz
        self.node.create_subscription(Image, f'/{node_name}/debug_image', self._on_debug_image,
                                      qos, raw=True)
        self.node.create_subscription(Log, '/rosout', self._on_log, QoSProfile(depth=100))
        self.sent_s: dict[tuple[int, int], float] = {}
        self.answers: list[tuple[float, float]] = []  # (seconds since start, latency ms)
        self.warnings: list[tuple[float, int]] = []  # (seconds since start, characters)
        self.published = self.published_invalid = self.with_hand = 0
        self.start_s = time.perf_counter()
        self.timer = self.node.create_timer(1.0 / rate_hz, self._publish)

    def _publish(self) -> None:
        self.published += 1
        invalid = self.invalid_every > 0 and self.published % self.invalid_every == 0
        if invalid:
            kind = INVALID_KINDS[(self.published // self.invalid_every) % len(INVALID_KINDS)]
            message = Image(**invalid_image_fields(kind, self.fields, self.rng))
            self.published_invalid += 1
        else:
            message = Image(**self.fields)
        message.header.frame_id = 'soak_camera'
        message.header.stamp.sec, message.header.stamp.nanosec = self.published, 0
        if not invalid:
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

    def _on_log(self, log: Log) -> None:
        if log.name == self.node_name and log.level >= Log.WARN:
            self.warnings.append((time.perf_counter() - self.start_s, len(log.msg)))


def run(args) -> dict:
    seconds = args.minutes * 60.0
    image_rgb = read_image_rgb(args.image)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=args.domain_id)
    rss_before_mb = rss_mb()
    node = IhoiNode(context=context, parameter_overrides=[
        Parameter('checkpoint', value=args.checkpoint),
        Parameter('qos', value='reliable'),  # as the feeder: qos auto would switch mid-stream
        Parameter('diagnostics_period_s', value=args.diagnostics_period_s)])
    feeder = Feeder(context, image_rgb, args.rate, args.invalid_every)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(feeder.node)
    rss_samples, next_sample_s = [], 0.0
    try:
        while (elapsed_s := time.perf_counter() - feeder.start_s) < seconds:
            executor.spin_once(timeout_sec=0.05)
            if elapsed_s >= next_sample_s:
                rss_samples.append((elapsed_s, rss_mb()))
                next_sample_s += 1.0
        feeder.timer.cancel()
        for _ in range(20):  # the last frames, answers and /rosout lines still on their way
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.shutdown()
        stop_s = time.perf_counter()
        node.destroy_node()
        shutdown_s = time.perf_counter() - stop_s
        worker_joined = not node.worker_alive
        feeder.node.destroy_node()
        rclpy.try_shutdown(context=context)
    return figures(args, seconds, image_rgb, feeder, node.stats.totals, rss_samples,
                   rss_before_mb, shutdown_s, worker_joined)


def figures(args, seconds: float, image_rgb, feeder: Feeder, totals, rss_samples,
            rss_before_mb: float, shutdown_s: float, worker_joined: bool) -> dict:
    """The soak's figures, as written to --json."""
    window_s = min(60.0, (seconds - WARM_UP_S) / 3.0)
    first_ms = [ms for t, ms in feeder.answers if WARM_UP_S <= t < WARM_UP_S + window_s]
    last_ms = [ms for t, ms in feeder.answers if t >= seconds - window_s]
    rss_first = [mb for t, mb in rss_samples if WARM_UP_S <= t < WARM_UP_S + window_s]
    rss_last = [mb for t, mb in rss_samples if t >= seconds - window_s]
    rss_first_mb = float(np.median(rss_first)) if rss_first else float('nan')
    rss_last_mb = float(np.median(rss_last)) if rss_last else float('nan')
    minutes = int(np.ceil(seconds / 60.0))
    per_minute = [sum(1 for t, _ in feeder.warnings if m * 60 <= t < (m + 1) * 60)
                  for m in range(minutes)]
    return {
        'command': 'python -m ihoi_ros.soak ' + ' '.join(sys.argv[1:]),
        'load_average_at_end': [round(v, 2) for v in os.getloadavg()],
        'cpu_count': os.cpu_count(),
        'image': _shown(Path(args.image)), 'image_size': list(image_rgb.shape[1::-1]),
        'seconds': seconds, 'rate_hz': args.rate, 'invalid_every': args.invalid_every,
        'invalid_kinds': list(INVALID_KINDS), 'window_s': round(window_s, 1),
        'warm_up_s': WARM_UP_S,
        'frames_published': feeder.published, 'frames_published_invalid': feeder.published_invalid,
        'frames_received': totals['received'], 'frames_processed': totals['processed'],
        'frames_dropped': totals['dropped'], 'frames_bad': totals['bad'],
        'frames_failed': totals['errors'],
        'frames_lost': feeder.published - totals['received'],
        'frames_with_hand': feeder.with_hand, 'debug_images': feeder.debug_images,
        'answers': len(feeder.answers),
        'processed_hz': round(totals['processed'] / seconds, 2),
        'warnings': len(feeder.warnings), 'warnings_per_minute': per_minute,
        'warning_chars_max': max((n for _, n in feeder.warnings), default=0),
        'rss_mb_before_node': round(rss_before_mb, 1),
        'rss_mb_first': round(rss_first_mb, 1), 'rss_mb_last': round(rss_last_mb, 1),
        'rss_growth_percent': round(100.0 * (rss_last_mb / rss_first_mb - 1.0), 2),
        'rss_mb_max': round(max(mb for _, mb in rss_samples), 1),
        'latency_first': percentiles(first_ms), 'latency_last': percentiles(last_ms),
        'shutdown_s': round(shutdown_s, 3), 'worker_joined': worker_joined,
    }


def _shown(path: Path) -> str:
    """`path` relative to the repository when inside it (records stay machine-independent)."""
    try:
        return str(path.resolve().relative_to(REPO))
    except ValueError:
        return str(path)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--minutes', type=float, default=10.0, help='how long to stream')
    parser.add_argument('--rate', type=float, default=30.0, help='images per second')
    parser.add_argument('--invalid-every', type=int, default=4,
                        help='every n-th image is malformed (0 = all valid)')
    parser.add_argument('--image', default=str(DEFAULT_IMAGE), help='the image to stream')
    parser.add_argument('--checkpoint', default='',
                        help="object model weights: '' = shipped ones, 'none' = hands only")
    parser.add_argument('--json', default='soak.json', help='where to write the figures')
    parser.add_argument('--domain-id', type=int, default=100 + os.getpid() % 100,
                        help='ROS_DOMAIN_ID (default: from the pid, to stay apart)')
    parser.add_argument('--diagnostics-period-s', type=float, default=5.0)
    args = parser.parse_args(argv)
    if args.minutes * 60.0 <= WARM_UP_S + 3:
        parser.error(f'--minutes must exceed {(WARM_UP_S + 3) / 60:.2f}')
    try:
        result = run(args)
    except (StartupError, OSError, InputError) as error:
        print(f'soak: {error}', file=sys.stderr)
        return 1
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(result, indent=2) + '\n')
    print(json.dumps(result, indent=2))
    print(f'written to {args.json}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
