"""Constants and helpers the ROS tests share (the fixtures are in conftest.py)."""
import os
from pathlib import Path

from rclpy.serialization import deserialize_message
from rosbags.rosbag2 import Reader

from ihoi_ros.bag_io import jazzy_typestore
from ihoi_ros.bag_play import message_class

DOMAIN_ID = 100 + os.getpid() % 100  # per test process, so parallel runs do not cross-talk


def read_both_ways(path: Path) -> dict[str, list]:
    """topic -> [rclpy message]; fails on the first message that either reader rejects or on
    which the two disagree (header stamp)."""
    store, messages = jazzy_typestore(), {}
    with Reader(path) as reader:
        for connection, _, data in reader.messages():
            strict = store.deserialize_cdr(data, connection.msgtype)  # raises on stray bytes
            message = deserialize_message(bytes(data), message_class(connection.msgtype))
            if hasattr(strict, 'header'):
                assert (strict.header.stamp.sec, strict.header.stamp.nanosec) == \
                    (message.header.stamp.sec, message.header.stamp.nanosec), connection.topic
            messages.setdefault(connection.topic, []).append(message)
    return messages
