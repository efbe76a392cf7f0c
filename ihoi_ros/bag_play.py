"""`ihoi play`: publish a rosbag2's messages with their recorded timing, through rclpy.

For testing ihoi_node where there is no `ros2 bag play` (the ROS 2 wheels have no ros2 CLI). The
recorded CDR bytes are published unchanged, so headers keep their recorded stamps. With
`decompress`, each CompressedImage topic `<t>/compressed` is also published decoded, as an rgb8
Image on `<t>`, since the node subscribes to sensor_msgs/Image. On a real ROS install
`ros2 bag play` works against the node as usual.
"""
from __future__ import annotations

import importlib
import sys
import threading
import time
from typing import Callable

from ihoi_ros.bag_io import BagError, BagMessage, BagReader
from ihoi_ros.worker import ThrottledWarnings

COMPRESSED_TYPE = 'sensor_msgs/msg/CompressedImage'


def message_class(msgtype: str):
    """The rclpy message class of 'pkg/msg/Name'; None when that package is not installed."""
    package, kind, name = msgtype.split('/')
    try:
        return getattr(importlib.import_module(f'{package}.{kind}'), name)
    except (ImportError, AttributeError):
        return None


def decompressed_topic(topic: str) -> str:
    """Where a CompressedImage topic's decoded Images go: '/cam/image_raw/compressed' ->
    '/cam/image_raw' (image_transport's naming), else '<topic>/decompressed'."""
    return topic[:-len('/compressed')] if topic.endswith('/compressed') else \
        f'{topic}/decompressed'


class BagPlayer:
    """Publishes a bag's messages from `node`, timed as recorded (scaled by 1 / rate)."""

    def __init__(self, node, path, rate: float = 1.0, topics: list[str] | None = None,
                 decompress: bool = False, qos_depth: int = 10):
        from rclpy.qos import QoSProfile
        if not rate > 0:
            raise ValueError(f'rate must be positive, got {rate}')
        self.node, self.rate, self.decompress = node, rate, decompress
        self.reader = BagReader(path)
        self.notes = [self.reader.recovery] if self.reader.recovery else []
        available = self.reader.topics
        if topics:
            missing = sorted(set(topics) - set(available))
            if missing:
                raise ValueError(f'not in the bag: {", ".join(missing)}; it has '
                                 f'{", ".join(sorted(available))}')
        self.publishers = {}
        self._image_publishers = {}
        qos = QoSProfile(depth=qos_depth)
        for name, topic in sorted(available.items()):
            if topics and name not in topics:
                continue
            cls = message_class(topic.msgtype)
            if cls is None:
                self.notes.append(f'{name} not played: no Python package for {topic.msgtype}')
                continue
            self.publishers[name] = node.create_publisher(cls, name, qos)
            if decompress and topic.msgtype == COMPRESSED_TYPE:
                from sensor_msgs.msg import Image
                self._image_publishers[name] = node.create_publisher(
                    Image, decompressed_topic(name), qos)
        self.published = 0
        self._warnings = ThrottledWarnings()

    def wait_for_subscribers(self, timeout_s: float, topics: list[str] | None = None,
                             grace_s: float | None = None) -> list[str]:
        """Wait until each topic (of `topics`, default all) has a subscriber; returns those
        still without one after `timeout_s`.

        A CompressedImage topic played with `decompress` counts as matched when its compressed
        or its decoded publisher is. With `grace_s`, stop waiting that long after the first topic
        matched (a bag usually holds topics nobody listens to). Across processes discovery takes
        a few hundred ms, and what is published before it completes is lost.
        """
        groups = {name: [pub] for name, pub in self.publishers.items()}
        for name, pub in self._image_publishers.items():
            groups[name].append(pub)
            groups[decompressed_topic(name)] = groups[name]
        if topics is not None:
            groups = {name: pubs for name, pubs in groups.items() if name in topics}
        deadline = time.monotonic() + timeout_s
        first_match_s = None
        while True:
            unmatched = [name for name, pubs in groups.items()
                         if not any(pub.get_subscription_count() for pub in pubs)]
            now = time.monotonic()
            if first_match_s is None and len(unmatched) < len(groups):
                first_match_s = now
            if not unmatched or now >= deadline or (
                    grace_s is not None and first_match_s is not None
                    and now - first_match_s >= grace_s):
                return unmatched
            time.sleep(0.05)

    def play_once(self, stop: threading.Event | None = None,
                  after_publish: Callable[[BagMessage], None] | None = None) -> int:
        """Publish the bag once; returns the messages published. BagError where it is damaged.

        `after_publish(message)` runs after each message (e.g. to wait for a node's answer);
        the time it takes shifts the rest of the playback.
        """
        stop = stop or threading.Event()
        first_bag_ns, start_s, count = None, time.monotonic(), 0
        for message in self.reader.messages(set(self.publishers)):
            if first_bag_ns is None:
                first_bag_ns = message.timestamp_ns
            due_s = start_s + (message.timestamp_ns - first_bag_ns) * 1e-9 / self.rate
            if stop.wait(max(0.0, due_s - time.monotonic())):
                break
            self._publish(message)
            count += 1
            if after_publish is not None:
                before_s = time.monotonic()
                after_publish(message)
                start_s += time.monotonic() - before_s
        self.published += count
        return count

    def _publish(self, message: BagMessage) -> None:
        name = message.topic.name
        self.publishers[name].publish(message.data)
        if name in self._image_publishers:
            from rclpy.serialization import deserialize_message
            from sensor_msgs.msg import CompressedImage, Image

            from ihoi_core.types import InputError
            from ihoi_ros.compressed_image import compressed_image_to_rgb
            from ihoi_ros.image_conversion import rgb_to_image_fields
            try:
                compressed = deserialize_message(message.data, CompressedImage)
                image_rgb = compressed_image_to_rgb(compressed)
            except InputError as error:
                self._warn(f'{name}: not decompressed: {error}', error.kind)
                return
            except Exception as error:  # noqa: BLE001 (rclpy raises its own deserialize errors)
                self._warn(f'{name}: not decompressed: message {message.index + 1} does not '
                           f'deserialize: {type(error).__name__}', 'compressed image cdr')
                return
            self._image_publishers[name].publish(
                Image(header=compressed.header, **rgb_to_image_fields(image_rgb)))

    def _warn(self, message: str, kind: str) -> None:
        text = self._warnings.filter(message, kind)
        if text is not None:
            self.node.get_logger().warning(text)

    def close(self) -> None:
        self.reader.close()


def play_main(path: str, rate: float = 1.0, loop: bool = False, topics: list[str] | None = None,
              decompress: bool = False, wait_s: float = 5.0) -> int:
    """`ihoi play`: 0 when played to the end (or stopped with Ctrl-C), 1 on a damaged bag."""
    import rclpy
    from rclpy.node import Node
    rclpy.init()
    node = Node('ihoi_player')
    player = None
    try:
        player = BagPlayer(node, path, rate, topics, decompress)
        for note in player.notes:
            print(f'note: {note}', file=sys.stderr)
        counts = {name: t.count for name, t in player.reader.topics.items()
                  if name in player.publishers}
        print('playing ' + ', '.join(f'{name} ({n if n is not None else "?"})'
                                     for name, n in counts.items()) + f' at rate {rate:g}',
              file=sys.stderr)
        unmatched = player.wait_for_subscribers(wait_s, grace_s=0.5)
        if unmatched:
            print(f'no subscriber (yet) on: {", ".join(sorted(unmatched))}', file=sys.stderr)
        start_s = time.monotonic()
        while True:
            player.play_once()
            if not loop:
                break
        print(f'published {player.published} messages in {time.monotonic() - start_s:.1f} s',
              file=sys.stderr)
        return 0
    except KeyboardInterrupt:
        return 0
    except BagError as error:
        print(f'ihoi play: error: {error}', file=sys.stderr)
        return 1
    finally:
        if player is not None:
            player.close()
        node.destroy_node()
        rclpy.try_shutdown()
