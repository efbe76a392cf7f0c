"""`make demo`: a short bundled sequence played to the live node, its outputs recorded.

    python -m ihoi_ros.demo --output out/demo
    python -m ihoi_ros.demo --output out/mine --images my_photos/*.jpg    # your own images
    python -m ihoi_ros.demo --output out/mine --bag my_bag --image-topic /cam/image_raw/compressed

In one process (real rclpy, no ROS install): the real `IhoiNode`, a player publishing the bag
(`BagPlayer`, CompressedImage decoded to Image as the node expects) and a recorder subscribed to
the node's output topics. The player sends a frame, waits for the node's answer, then sends the
next, so the live node's latest-frame queue drops nothing. Written to the output folder: `bag/`
(a rosbag2 with the input topics and the node's outputs, stamped with the input's time: open it in
Foxglove), `frames/NNNNNN.png` (the node's debug image per frame), `summary.json` (per frame
also each hand's track id and side, from ~/hand_tracks) and `contact_sheet.png`. The end of
the output says plainly in which frames MediaPipe saw a hand.
"""
from __future__ import annotations

import argparse
import json
import shutil
import struct
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np

from ihoi_ros.bag_io import BagError, BagReader, BagWriter
from ihoi_ros.bag_process import COMPRESSED_TYPE, choose_topics
from ihoi_ros.cdr import cdr_header_stamp
from ihoi_ros.interface import NODE_NAME, OUTPUT_TOPICS
from ihoi_ros.make_demo_sequence import DEMO_SEQUENCE, DEPTH_TOPIC, SequenceConfig, camera_path

OUTPUT_ENTRIES = ('bag', 'frames', 'summary.json', 'contact_sheet.png', 'input.mcap')
_MARKER_DELETE = 2


def cdr_marker_array_stamp(data: bytes) -> tuple[int, int] | None:
    """The stamp of a serialized MarkerArray's first Marker, or None for an empty array."""
    endian = '<' if data[1] == 1 else '>'
    if struct.unpack_from(f'{endian}I', data, 4)[0] == 0:
        return None
    return struct.unpack_from(f'{endian}iI', data, 8)


def marker_action(data: bytes) -> int:
    """The `action` of a serialized visualization_msgs/Marker, without deserializing its points."""
    endian = '<' if data[1] == 1 else '>'
    pos = 8  # after the encapsulation header and header.stamp, counted from the start of CDR
    for _ in range(2):  # header.frame_id, ns: uint32 length (with NUL), bytes; 4-aligned
        pos = _align(pos, 4)
        length = struct.unpack_from(f'{endian}I', data, 4 + pos)[0]
        pos += 4 + length
    pos = _align(pos, 4)
    return struct.unpack_from(f'{endian}iii', data, 4 + pos)[2]  # id, type, action


def _align(pos: int, size: int) -> int:
    return (pos + size - 1) // size * size


QUIET_S = 0.05  # a frame's answer is complete once no message of it came for this long


class Recorder:
    """Subscribes (raw CDR) to the node's outputs and groups them by the input stamp."""

    def __init__(self, context, node_name: str = NODE_NAME):
        import rclpy
        from rclpy.qos import QoSProfile

        from ihoi_ros.bag_play import message_class
        self.node = rclpy.create_node('ihoi_demo_recorder', context=context)
        self._lock = threading.Condition()
        self._by_stamp: dict[tuple[int, int], dict[str, list[bytes]]] = {}  # in arrival order
        self.topics = {f'/{node_name}/{topic.name}': topic.msgtype for topic in OUTPUT_TOPICS}
        self.subscriptions = [
            self.node.create_subscription(message_class(msgtype), topic,
                                          lambda data, topic=topic: self._on_message(topic, data),
                                          QoSProfile(depth=20), raw=True)
            for topic, msgtype in self.topics.items()]
        self._answer_topics = {t for t in self.topics if t.endswith(('hand_mesh', 'object_mesh',
                                                                      'debug_image'))}

    def _on_message(self, topic: str, data: bytes) -> None:
        if self.topics[topic] == 'visualization_msgs/msg/MarkerArray':
            stamp = cdr_marker_array_stamp(data)
            if stamp is None:  # no hand in that frame: nothing to file it under
                return
        else:
            stamp = cdr_header_stamp(data)
        with self._lock:
            frame = self._by_stamp.setdefault(stamp, {})
            frame.setdefault(topic, []).append(bytes(data))  # several Markers with two hands
            self._lock.notify_all()

    def matched(self) -> bool:
        return all(s.get_publisher_count() > 0 for s in self.subscriptions)

    def wait_answer(self, stamp: tuple[int, int], timeout_s: float) -> dict[str, list[bytes]]:
        """The node's messages for the frame with `stamp` (once its markers and debug image came;
        whatever came after `timeout_s` otherwise). Removes them from the recorder."""
        def received() -> int:
            return sum(len(m) for m in self._by_stamp.get(stamp, {}).values())

        with self._lock:
            self._lock.wait_for(lambda: self._answer_topics <= set(self._by_stamp.get(stamp, ())),
                                timeout_s)
            # Topics do not arrive in publishing order: take the frame once 50 ms pass without
            # another of its messages (waiting releases the lock, so they can come in).
            while True:
                count = received()
                if not self._lock.wait_for(lambda: received() > count, QUIET_S):
                    return self._by_stamp.pop(stamp, {})


def _frame_record(index: int, answer: dict[str, list[bytes]], frames_dir: Path) -> dict:
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Image
    from visualization_msgs.msg import MarkerArray

    from ihoi_ros.image_conversion import image_to_rgb
    record = {'frame': index, 'answered': bool(answer), 'overlay': ''}
    # A frame's last Marker on each topic is the chosen hand's (result_messages.py).
    hand = next((d[-1] for t, d in answer.items() if t.endswith('/hand_mesh')), None)
    obj = next((d[-1] for t, d in answer.items() if t.endswith('/object_mesh')), None)
    record['hand'] = hand is not None and marker_action(hand) != _MARKER_DELETE
    record['object'] = obj is not None and marker_action(obj) != _MARKER_DELETE
    # The track id and side of each hand (~/hand_tracks, the chosen hand first).
    tracks = next((d[-1] for t, d in answer.items() if t.endswith('/hand_tracks')), None)
    record['tracks'] = [] if tracks is None else [
        [m.id, m.text] for m in deserialize_message(tracks, MarkerArray).markers]
    debug = next((d[-1] for t, d in answer.items() if t.endswith('/debug_image')), None)
    if debug is not None:
        overlay = image_to_rgb(deserialize_message(debug, Image))
        path = frames_dir / f'{index:06d}.png'
        cv2.imwrite(str(path), overlay[:, :, ::-1])
        record['overlay'] = str(path)
    return record


def contact_sheet(records: list[dict], path: Path, columns: int = 4,
                  thumb_width: int = 240) -> np.ndarray:
    """A grid of the overlays, each captioned with what the node found; written to `path`."""
    thumbs = []
    for record in records:
        image = cv2.imread(record['overlay']) if record['overlay'] else None
        if image is None:
            image = np.full((180, 240, 3), 60, np.uint8)
        height = round(image.shape[0] * thumb_width / image.shape[1])
        thumb = cv2.resize(image, (thumb_width, height), interpolation=cv2.INTER_AREA)
        caption = np.full((22, thumb_width, 3), 30, np.uint8)
        if not record['answered']:
            text, color = 'no answer', (160, 160, 160)
        elif record['hand']:
            text, color = 'hand' + (' + object' if record['object'] else ''), (80, 220, 80)
        else:
            text, color = 'no hand seen', (80, 80, 240)
        cv2.putText(caption, f"#{record['frame']}  {text}", (6, 16), cv2.FONT_HERSHEY_SIMPLEX,
                    0.5, color, 1, cv2.LINE_AA)
        thumbs.append(np.vstack([thumb, caption]))
    cell_h = max(t.shape[0] for t in thumbs)
    thumbs = [np.pad(t, ((0, cell_h - t.shape[0]), (0, 0), (0, 0))) for t in thumbs]
    thumbs += [np.zeros_like(thumbs[0])] * (-len(thumbs) % columns)
    rows = [np.hstack(thumbs[i:i + columns]) for i in range(0, len(thumbs), columns)]
    sheet = np.vstack(rows)
    cv2.imwrite(str(path), sheet)
    return sheet


def _steps(totals: list[int]) -> list[int]:
    """Per-frame increments of a running count read after each frame."""
    return [int(step) for step in np.diff([0, *totals])]


def run_demo(bag_path: Path, output: Path, image_topic: str = '', checkpoint: str = '',
             timeout_s: float = 60.0, domain_id: int | None = None) -> dict:
    """Play `bag_path` to a live IhoiNode in this process; write the outputs under `output`."""
    import rclpy
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.parameter import Parameter

    from ihoi_ros.bag_play import BagPlayer, decompressed_topic
    from ihoi_ros.node import IhoiNode
    with BagReader(bag_path) as reader:
        topics = reader.topics
    depth_topic = DEPTH_TOPIC if DEPTH_TOPIC in topics else ''  # the bundled sequence's
    image_topic, info_topic = choose_topics(
        {name: t for name, t in topics.items() if name != depth_topic}, image_topic, None)
    compressed = topics[image_topic].msgtype == COMPRESSED_TYPE
    node_image_topic = decompressed_topic(image_topic) if compressed else image_topic
    frames_dir = output / 'frames'
    frames_dir.mkdir(parents=True)
    context = rclpy.Context()
    init_args = {} if domain_id is None else {'domain_id': domain_id}
    rclpy.init(context=context, **init_args)
    writer = BagWriter(output / 'bag', 'mcap')
    # the node's counts of frames run RGB-only and of hands placed by depth, after each frame
    nodes, records, depth_fallbacks, depth_placed = [], [], [], []
    executor = MultiThreadedExecutor(context=context)
    try:
        node = IhoiNode(context=context, parameter_overrides=[
            Parameter('image_topic', value=node_image_topic),
            Parameter('camera_info_topic', value=info_topic or 'none'),
            Parameter('qos', value='reliable'),
            Parameter('checkpoint', value=checkpoint),
            Parameter('depth_topic', value=depth_topic)])
        recorder = Recorder(context)
        player_node = rclpy.create_node('ihoi_demo_player', context=context)
        nodes = [node, recorder.node, player_node]
        player = BagPlayer(player_node, bag_path, topics=[
            t for t in (image_topic, info_topic, depth_topic) if t], decompress=compressed)
        for topic_node in nodes:
            executor.add_node(topic_node)
        threading.Thread(target=executor.spin, daemon=True).start()
        wanted = [node_image_topic] + [t for t in (info_topic, depth_topic) if t]
        unmatched = player.wait_for_subscribers(10.0, wanted)
        deadline = time.monotonic() + 10.0
        while not recorder.matched() and time.monotonic() < deadline:
            time.sleep(0.05)
        if unmatched or not recorder.matched():
            raise RuntimeError(f'the node did not connect within 10 s (unmatched: {unmatched})')

        def after_publish(message):
            topic = message.topic
            if not writer.has_topic(topic.name):
                writer.add_topic(topic.name, topic.msgtype, topic.msgdef, topic.digest)
            writer.write(topic.name, message.timestamp_ns, message.data)
            if topic.name != image_topic:
                return
            answer = recorder.wait_answer(cdr_header_stamp(message.data), timeout_s)
            depth_fallbacks.append(node.stats.totals['depth_fallback'])  # counted before the
            depth_placed.append(node.stats.totals['depth_placed'])  # node published the answer
            for out_topic, messages in sorted(answer.items()):
                writer.add_topic(out_topic, recorder.topics[out_topic])
                for data in messages:
                    writer.write(out_topic, message.timestamp_ns, data)
            records.append(_frame_record(len(records), answer, frames_dir))
            mark = 'hand' if records[-1]['hand'] else 'no hand'
            print(f'frame {len(records) - 1}: {mark}', file=sys.stderr)

        try:
            player.play_once(after_publish=after_publish)
        finally:
            player.close()
    finally:
        executor.shutdown(timeout_sec=2.0)
        for topic_node in reversed(nodes):
            topic_node.destroy_node()
        rclpy.try_shutdown(context=context)
        writer.close({'ihoi.tool': 'ihoi_ros.demo', 'ihoi.input': str(bag_path)})
    if depth_topic:  # per frame: paired with a depth (no fallback), hands it placed
        for record, fallbacks, placed in zip(records, _steps(depth_fallbacks),
                                             _steps(depth_placed)):
            record['depth'], record['depth_placed'] = fallbacks == 0, placed
    summary = {'input': str(bag_path), 'image_topic': image_topic, 'depth_topic': depth_topic,
               'with_depth': sum(r.get('depth', False) for r in records),
               'depth_placed': sum(r.get('depth_placed', 0) > 0 for r in records),
               'frames': records,
               'with_hand': sum(r['hand'] for r in records),
               'with_object': sum(r['object'] for r in records),
               'track_ids': sorted({t[0] for r in records for t in r['tracks']})}
    (output / 'summary.json').write_text(json.dumps(summary, indent=1))
    if records:
        contact_sheet(records, output / 'contact_sheet.png')
    return summary


def report(summary: dict, bundled: bool, output: Path) -> str:
    """Plain words on what the node (MediaPipe) saw."""
    records = summary['frames']
    seen = [r['frame'] for r in records if r['hand']]
    missed = [r['frame'] for r in records if not r['hand']]
    lines = [f'demo: {len(records)} frames of {summary["input"]} played to the live ihoi_node']
    if not records:
        return lines[0] + ': no frames'
    if seen:
        lines.append(f'MediaPipe saw a hand in {len(seen)} of {len(records)} frames'
                     + (f'; it saw none in frames {", ".join(map(str, missed))}' if missed
                        else ''))
        if bundled and missed:
            blurred = [i for i, p in enumerate(camera_path(SequenceConfig())) if p[3]]
            lines.append(f'(frames {", ".join(map(str, blurred))} of the bundled sequence are '
                         'out of focus on purpose: no hand is visible there)')
    else:
        lines.append(f'MediaPipe could NOT see a hand in any of the {len(records)} frames. '
                     'Synthetic renders are not always detected; run the demo on your own '
                     'images or bag instead:\n'
                     '  python -m ihoi_ros.demo --output out/mine --images photo1.jpg ...\n'
                     '  python -m ihoi_ros.demo --output out/mine --bag BAG --image-topic T')
    if summary.get('depth_topic'):
        rest = len(records) - summary['with_depth']
        lines.append(f'RGB-D: {summary["with_depth"]} of {len(records)} frames were paired '
                     f'with their aligned depth on {summary["depth_topic"]}'
                     + (f' ({rest} ran RGB-only)' if rest else '') + '; the depth placed the '
                     f'hand in metres in {summary.get("depth_placed", 0)} of them and its seen '
                     'surface goes into the object (docs/rgbd.md)')
    else:
        lines.append('RGB only: the bag has no aligned depth topic')
    if summary.get('track_ids'):
        lines.append(f'track ids (Marker ids, ~/hand_tracks): '
                     f'{", ".join(map(str, summary["track_ids"]))}')
    lines.append(f'object meshes: {summary["with_object"]} frames'
                 + ('' if summary['with_object'] else ' (no object model weights installed: '
                    'hands only)'))
    lines.append(f'recorded: {output / "bag"} (rosbag2, MCAP), {output / "frames"}/, '
                 f'{output / "summary.json"}')
    lines.append(f'contact sheet: {output / "contact_sheet.png"}')
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='python -m ihoi_ros.demo',
                                     description=__doc__.split('\n\n')[0])
    parser.add_argument('--output', default='out/demo', help='folder for everything written')
    source = parser.add_mutually_exclusive_group()
    source.add_argument('--bag', default='', help='a rosbag2 of yours instead of the bundled one')
    source.add_argument('--images', nargs='+', default=None, help='or image files, one a frame')
    parser.add_argument('--image-topic', default='', help='with --bag: the image topic')
    parser.add_argument('--checkpoint', default='',
                        help="object model weights ('' = the shipped ones, 'none' = hands only)")
    parser.add_argument('--timeout', type=float, default=60.0,
                        help='seconds to wait for the node to answer one frame')
    args = parser.parse_args(argv)
    output = Path(args.output)
    for entry in OUTPUT_ENTRIES:  # a re-run replaces what an earlier demo wrote, nothing else
        target = output / entry
        if target.is_dir():
            shutil.rmtree(target)
        elif target.exists():
            target.unlink()
    output.mkdir(parents=True, exist_ok=True)
    if args.images:
        from ihoi_ros.make_demo_sequence import image_frames, write_sequence
        config = SequenceConfig(width=640, height=480)
        bag = write_sequence(output / 'input.mcap', image_frames(args.images, config), config)
    else:
        bag = Path(args.bag) if args.bag else DEMO_SEQUENCE
    if not bag.exists():
        print(f'error: {bag} not found' + (' (rebuild it: python -m '
                                          'ihoi_ros.make_demo_sequence)' if not args.bag else ''),
              file=sys.stderr)
        return 1
    try:
        summary = run_demo(bag, output, args.image_topic, args.checkpoint, args.timeout)
    except (BagError, ValueError, RuntimeError) as error:  # StartupError is a RuntimeError
        print(f'demo: error: {error}', file=sys.stderr)
        return 1
    print(report(summary, bundled=not (args.bag or args.images), output=output))
    return 0


if __name__ == '__main__':
    sys.exit(main())
