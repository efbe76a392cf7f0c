"""Large camera images from another process: how many reach ihoi_node, and how many are lost.

    python -m ihoi_ros.transport_check                       # raw 720p and 1080p, 12 cases
    python -m ihoi_ros.transport_check --sizes 1280x720 --publishers best_effort --frames 20
    python -m ihoi_ros.transport_check --transports compressed     # jpeg CompressedImages
    python -m ihoi_ros.transport_check --profile off --node-profile config/fastdds_udp_input.xml
    python -m ihoi_ros.transport_check --sizes 640x480 --publishers best_effort --profile off \
        --rate 30 --frames 300 --node-param checkpoint:=ihoi_core/weights/ihoi_sdf.pt  # e2e

Starts `python -m ihoi_ros.node` (hands only, no debug image, /diagnostics every 0.5 s) in one
process and, per case, a publisher of rgb8 Images (or jpeg CompressedImages) in another, with or
without the Fast DDS large-data profile (config/fastdds_large_data.xml) in the publisher's
environment. The node's process gets that profile too unless --node-profile says otherwise (the
launch file's default). A case takes about 8 s (50 frames at 10 Hz). Per case it
prints the frames sent and, from the node's /diagnostics totals, the frames the node received,
processed and dropped from its latest-frame queue, the frames lost unseen (sent - received) and
the message-lost events the node's subscription reported, and the end-to-end latency of the
frames the node answered: from publishing the image to receiving the frame's ~/object_mesh
Marker, in the publisher's process, and the node's own (image received to frame published,
the median over its 0.5 s /diagnostics windows of each window's median and p90).
`--node-param` runs the object stage (`checkpoint:=` a weights file) or changes any other node
parameter.
"""
from __future__ import annotations

import argparse
import json
import os
import struct
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

PROFILE_ENV = 'FASTRTPS_DEFAULT_PROFILES_FILE'  # Fast DDS 2.x reads its XML profiles from here
PUBLISHERS = ('reliable', 'best_effort')
NODES = ('best_effort', 'reliable', 'auto')  # the node's image subscription (its qos parameter)
TRANSPORTS = ('raw', 'compressed')  # rgb8 Images, or jpeg CompressedImages on TOPIC/compressed
TOPIC = '/transport_check/image'
_COUNTERS = ('received', 'processed', 'dropped', 'bad', 'errors', 'lost')
NODE_NAME = f'ihoi_transport_check_{os.getpid()}'  # whose /diagnostics count (not another's)
_GRACE_S = 1.5  # after the publisher sees the node: the node's side of discovery completes


def large_data_profile() -> Path:
    """config/fastdds_large_data.xml: in the source tree, else in the installed share folder."""
    source = Path(__file__).resolve().parents[1] / 'config' / 'fastdds_large_data.xml'
    if source.is_file():
        return source
    from ament_index_python.packages import get_package_share_directory
    return Path(get_package_share_directory('ihoi_ros')) / 'config' / 'fastdds_large_data.xml'


@dataclass(frozen=True)
class Case:
    """One stream: frames of `width` x `height` rgb8 at `rate_hz` from a separate process."""

    width: int
    height: int
    publisher: str = 'best_effort'  # the publisher's reliability: reliable or best_effort
    node: str = 'best_effort'  # the node's qos parameter: best_effort, reliable or auto
    profile: bool = False  # the publisher process loads the large-data profile
    transport: str = 'raw'  # raw or compressed (jpeg, quality 90)
    frames: int = 20
    rate_hz: float = 10.0


@dataclass(frozen=True)
class Outcome:
    """What happened to one case's frames, by the node's own counters."""

    case: Case
    sent: int
    received: int
    processed: int
    dropped: int  # replaced in the node's latest-frame queue before the worker took them
    lost_events: int  # the subscription's message-lost events (total_count_change summed)
    error: str = ''
    answered: int = 0  # frames whose ~/object_mesh came back to the publisher
    latency_ms_median: float = float('nan')  # image published -> its ~/object_mesh received
    latency_ms_p90: float = float('nan')
    # the node's own end_to_end (image received -> frame published), from its /diagnostics:
    # the median over the stream's windows of each window's median and p90
    node_e2e_ms_median: float = float('nan')
    node_e2e_ms_p90: float = float('nan')
    # each stage of the node's /diagnostics (queue_wait, detect, object, ...): the median over
    # the stream's windows of each window's median, ms
    node_stages_ms: dict = field(default_factory=dict)

    @property
    def lost_unseen(self) -> int:
        return self.sent - self.received

    @property
    def accounted(self) -> float:
        """Share of the frames sent that the node processed or counted as dropped."""
        return (self.processed + self.dropped) / self.sent if self.sent else 0.0


def node_command(node: str, transport: str = 'raw', topic: str = TOPIC,
                 node_params: dict[str, str] | None = None) -> list[str]:
    """`python -m ihoi_ros.node` with hands only, one hand, no debug image, fast diagnostics;
    `node_params` override or add parameters."""
    params = {'checkpoint': 'none', 'image_topic': topic, 'camera_info_topic': 'none',
              'max_hands': '1', 'publish_debug_image': 'false', 'diagnostics_period_s': '0.5',
              'qos': node, 'image_transport': transport, **(node_params or {})}
    return [sys.executable, '-m', 'ihoi_ros.node', '--ros-args', '-r', f'__node:={NODE_NAME}',
            *[arg for name, value in params.items() for arg in ('-p', f'{name}:={value}')]]


def run_cases(cases: list[Case], node_profile: Path | None = None, domain_id: int | None = None,
              log=None, node_params: dict[str, str] | None = None) -> list[Outcome]:
    """Each case against one node process per subscription reliability, in order.

    `node_profile`: the Fast DDS profile file of the node's process (None: Fast DDS defaults).
    """
    domain_id = 1 + os.getpid() % 49 if domain_id is None else domain_id
    outcomes = {}
    for node in NODES:
        for transport in TRANSPORTS:
            todo = [case for case in cases if (case.node, case.transport) == (node, transport)]
            if todo:
                for case, outcome in zip(todo, _run_node_cases(todo, node_profile, domain_id,
                                                              log, node_params)):
                    outcomes[case] = outcome
    return [outcomes[case] for case in cases]


def _run_node_cases(cases: list[Case], node_profile: Path | None, domain_id: int,
                    log, node_params: dict[str, str] | None = None) -> list[Outcome]:
    """`cases` (all with one node QoS and transport) against one node process."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id))
    env.pop(PROFILE_ENV, None)
    if node_profile is not None:
        env[PROFILE_ENV] = str(node_profile)
    with tempfile.TemporaryFile('w+') as node_log:
        process = subprocess.Popen(node_command(cases[0].node, cases[0].transport,
                                                node_params=node_params), env=env,
                                   stdout=node_log,
                                   stderr=subprocess.STDOUT)
        try:
            outcomes = []
            for case in cases:
                outcomes.append(publish_in_process(case, domain_id))
                if log is not None:
                    log(format_row(outcomes[-1]))
                    stages = outcomes[-1].node_stages_ms
                    if stages:
                        log('    node stages, median ms: ' + ', '.join(
                            f'{stage} {ms:.1f}' for stage, ms in stages.items()))
                if process.poll() is not None:
                    raise RuntimeError(f'the node exited ({process.returncode})')
            return outcomes
        except RuntimeError as error:
            node_log.seek(0)
            raise RuntimeError(f'{error}; node log:\n{node_log.read()[-3000:]}') from None
        finally:
            process.terminate()
            try:
                process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


def publish_in_process(case: Case, domain_id: int, timeout_s: float = 60.0) -> Outcome:
    """Run `case`'s publisher in a new process (its own Fast DDS profile); its Outcome."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id))
    env.pop(PROFILE_ENV, None)
    if case.profile:
        env[PROFILE_ENV] = str(large_data_profile())
    command = [sys.executable, '-m', 'ihoi_ros.transport_check', '--publish',
               json.dumps(asdict(case)), '--node-name', NODE_NAME]
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=timeout_s)
    lines = [line for line in done.stdout.splitlines() if line.startswith('{')]
    if done.returncode != 0 or not lines:
        raise RuntimeError(f'the publisher failed ({done.returncode}): {done.stderr[-2000:]}')
    return Outcome(case=case, **json.loads(lines[-1]))


def publish(case: Case, node_name: str, connect_timeout_s: float = 30.0,
            settle_timeout_s: float = 10.0) -> dict:
    """The publisher's side of a case (this process): send the frames, read the node's totals.

    Returns Outcome's fields but `case`: the node's counters are the change of its /diagnostics
    totals from before the first frame to when they stop changing after the last.
    """
    import numpy as np
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.duration import Duration
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import CompressedImage, Image
    from visualization_msgs.msg import Marker

    from ihoi_ros.compressed_image import rgb_to_compressed_fields
    from ihoi_ros.image_conversion import rgb_to_image_fields
    rclpy.init()
    node = rclpy.create_node('ihoi_transport_check')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    totals = []  # (time, {counter: total}) per diagnostics message of the node
    windows = []  # (time, {'<stage>_ms_median' / '_ms_p90': ms}) per latency window of the node

    def on_diagnostics(msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == f'{node_name}: pipeline':
                values = {kv.key: kv.value for kv in status.values}
                totals.append((time.monotonic(), {c: int(values.get(f'{c}_total', 0))
                                                  for c in _COUNTERS}))
                if 'end_to_end_ms_median' in values:  # the node's own: arrival to published
                    windows.append((time.monotonic(), {
                        key: float(value) for key, value in values.items()
                        if key.endswith(('_ms_median', '_ms_p90'))}))

    def spin_for(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))

    reliability = (ReliabilityPolicy.RELIABLE if case.publisher == 'reliable' else
                   ReliabilityPolicy.BEST_EFFORT)
    sent_s, answered_s = {}, {}  # by frame index (the stamp's nanosec)

    def on_object_mesh(raw: bytes) -> None:  # the CDR header's stamp: no Python copy of the mesh
        sec, index = struct.unpack_from('<iI', raw, 4)
        if sec == 1 and index in sent_s:
            answered_s.setdefault(index, time.perf_counter())

    try:
        node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 10)
        node.create_subscription(Marker, f'/{node_name}/object_mesh', on_object_mesh,
                                 QoSProfile(depth=50), raw=True)
        frame_rgb = camera_frame(case.width, case.height)
        if case.transport == 'compressed':
            topic, message = f'{TOPIC}/compressed', CompressedImage(
                **rgb_to_compressed_fields(frame_rgb, 'jpeg', 90))
        else:
            topic, message = TOPIC, Image(**rgb_to_image_fields(frame_rgb))
        publisher = node.create_publisher(type(message), topic,
                                          QoSProfile(depth=5, reliability=reliability))
        message.header.frame_id = 'transport_check'
        deadline = time.monotonic() + connect_timeout_s
        while not (publisher.get_subscription_count() and totals):
            if time.monotonic() > deadline:
                return _failed(f'no node on {topic} within {connect_timeout_s:g} s (a '
                               'reliable publisher does not match a best-effort subscription '
                               'the other way round: check the QoS)')
            spin_for(0.1)
        spin_for(_GRACE_S)
        before = totals[-1][1]
        start_s = time.monotonic()
        for index in range(case.frames):
            spin_for(max(0.0, start_s + index / case.rate_hz - time.monotonic()))
            message.header.stamp.sec, message.header.stamp.nanosec = 1, index
            sent_s[index] = time.perf_counter()
            publisher.publish(message)
        if case.publisher == 'reliable':
            publisher.wait_for_all_acked(Duration(seconds=settle_timeout_s))
        last_s = time.monotonic()
        after = _settled(totals, last_s, spin_for, settle_timeout_s)
        counts = {c: after[c] - before[c] for c in _COUNTERS}
        latencies = [(answered_s[i] - sent_s[i]) * 1e3 for i in answered_s]
        streamed = [w for t, w in windows if start_s < t <= last_s]
        stages = dict.fromkeys(key[:-len('_ms_median')] for w in streamed for key in w
                               if key.endswith('_ms_median'))

        def over_windows(key: str) -> float:  # the median of a window figure over the stream
            return float(np.median([w[key] for w in streamed if key in w]))
        return {'sent': case.frames, 'received': counts['received'],
                'processed': counts['processed'], 'dropped': counts['dropped'],
                'lost_events': counts['lost'], 'answered': len(latencies),
                **({'latency_ms_median': float(np.median(latencies)),
                    'latency_ms_p90': float(np.percentile(latencies, 90))} if latencies else {}),
                **({'node_e2e_ms_median': over_windows('end_to_end_ms_median'),
                    'node_e2e_ms_p90': over_windows('end_to_end_ms_p90')} if streamed else {}),
                'node_stages_ms': {stage: over_windows(f'{stage}_ms_median') for stage in stages}}
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


def _settled(totals: list, last_s: float, spin_for, timeout_s: float) -> dict:
    """The node's totals once two reports after `last_s` agree and its queue is empty."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        spin_for(0.1)
        recent = [t for s, t in totals if s > last_s]
        if len(recent) >= 2 and recent[-1] == recent[-2] and recent[-1]['received'] == sum(
                recent[-1][c] for c in ('processed', 'dropped', 'bad', 'errors')):
            return recent[-1]
    return totals[-1][1]


def _failed(error: str) -> dict:
    return {'sent': 0, 'received': 0, 'processed': 0, 'dropped': 0, 'lost_events': 0,
            'error': error}


def camera_frame(width: int, height: int):
    """The sample hand render scaled to fill `width` x `height` (seeded noise without it)."""
    import cv2
    import numpy as np
    sample = Path(__file__).resolve().parents[1] / 'ihoi_core' / 'assets' / 'sample_hand.png'
    image = cv2.imread(str(sample))
    if image is None:
        return np.random.default_rng(0).integers(0, 256, (height, width, 3), np.uint8)
    return np.ascontiguousarray(cv2.resize(image, (width, height))[:, :, ::-1])


HEADER = (f'{"size":>9} {"images":<10} {"publisher":<11} {"node sub":<11} {"profile":<7} '
          f'{"sent":>4} '
          f'{"received":>8} {"processed":>9} {"dropped":>7} {"lost unseen":>11} '
          f'{"lost events":>11} {"e2e ms p50/p90":>14} {"node e2e ms":>11}')


def format_row(outcome: Outcome) -> str:
    case = outcome.case
    if outcome.error:
        return f'{case.width}x{case.height} {case.transport} {case.publisher} {case.node}: ' \
               f'{outcome.error}'
    return (f'{f"{case.width}x{case.height}":>9} {case.transport:<10} {case.publisher:<11} '
            f'{case.node:<11} '
            f'{"on" if case.profile else "off":<7} {outcome.sent:>4} {outcome.received:>8} '
            f'{outcome.processed:>9} {outcome.dropped:>7} {outcome.lost_unseen:>11} '
            f'{outcome.lost_events:>11} '
            f'{f"{outcome.latency_ms_median:.0f}/{outcome.latency_ms_p90:.0f}":>14} '
            f'{f"{outcome.node_e2e_ms_median:.0f}/{outcome.node_e2e_ms_p90:.0f}":>11}')


def all_cases(sizes: list[tuple[int, int]], publishers: list[str], profiles: list[bool],
              transports: list[str], frames: int, rate_hz: float) -> list[Case]:
    """Every transport x size x publisher x profile; a reliable publisher also against a
    reliable node."""
    cases = []
    for transport in transports:
        for width, height in sizes:
            for publisher in publishers:
                nodes = ['best_effort'] + (['reliable'] if publisher == 'reliable' else [])
                for node in nodes:
                    for profile in profiles:
                        cases.append(Case(width, height, publisher, node, profile, transport,
                                          frames, rate_hz))
    return cases


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='python -m ihoi_ros.transport_check',
                                     description=__doc__.split('\n\n')[0])
    parser.add_argument('--sizes', nargs='+', default=['1280x720', '1920x1080'],
                        help='WIDTHxHEIGHT of the rgb8 frames')
    parser.add_argument('--publishers', nargs='+', choices=PUBLISHERS, default=list(PUBLISHERS))
    parser.add_argument('--transports', nargs='+', choices=TRANSPORTS, default=['raw'],
                        help='raw rgb8 Images and/or jpeg CompressedImages (image_transport '
                             'compressed)')
    parser.add_argument('--profile', choices=('both', 'on', 'off'), default='both',
                        help="the large-data profile in the publisher's process")
    parser.add_argument('--node-profile', default='large_data',
                        help="the node process's Fast DDS profile file: 'large_data' (the "
                             "launch file's default), 'none' or a path")
    parser.add_argument('--frames', type=int, default=50)
    parser.add_argument('--rate', type=float, default=10.0, help='Hz')
    parser.add_argument('--node-param', action='append', default=[], metavar='NAME:=VALUE',
                        help="a node parameter, e.g. 'checkpoint:=ihoi_core/weights/ihoi_sdf.pt' "
                             '(the object stage); repeatable')
    parser.add_argument('--json', default='', help='also write the outcomes to this file')
    parser.add_argument('--publish', default='', help=argparse.SUPPRESS)  # one case's publisher
    parser.add_argument('--node-name', default='', help=argparse.SUPPRESS)  # ... of this node
    args = parser.parse_args(argv)
    if args.publish:
        print(json.dumps(publish(Case(**json.loads(args.publish)), args.node_name)))
        return 0
    sizes = [tuple(int(v) for v in size.lower().split('x')) for size in args.sizes]
    profiles = {'both': [False, True], 'on': [True], 'off': [False]}[args.profile]
    cases = all_cases(sizes, args.publishers, profiles, args.transports, args.frames,
                      args.rate)
    node_profile = {'large_data': large_data_profile(), 'none': None}.get(
        args.node_profile, Path(args.node_profile))
    if any(':=' not in item for item in args.node_param):
        parser.error('--node-param takes NAME:=VALUE')
    node_params = dict(item.split(':=', 1) for item in args.node_param)
    print(f'{len(cases)} cases, {args.frames} frames each at {args.rate:g} Hz; node profile: '
          f'{node_profile}')
    print(HEADER)
    try:
        outcomes = run_cases(cases, node_profile=node_profile,
                             log=lambda line: print(line, flush=True), node_params=node_params)
    except (RuntimeError, subprocess.TimeoutExpired) as error:
        print(f'transport_check: error: {error}', file=sys.stderr)
        return 1
    if args.json:
        Path(args.json).write_text(json.dumps(
            [dict(asdict(o), lost_unseen=o.lost_unseen) for o in outcomes], indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
