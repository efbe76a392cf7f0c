"""rclpy messages to CDR bytes that every reader accepts, rosbags' strict deserializer included.

`rclpy.serialization.serialize_message` (rclpy 7.1.6 with rmw_fastrtps) returns the size that the
type support estimated, not the size written: where an empty sequence of 8-byte values follows a
field that ends 4 bytes off an 8-byte boundary (a JointState's empty `velocity` and `effort`),
the estimate counts alignment padding that Fast CDR does not write, and the buffer ends in that
many bytes of uninitialised memory. rclpy and the C++ readers ignore them; rosbags rejects the
message ("CDR message size mismatch"). Messages that went over the wire are exact already.
"""
from __future__ import annotations

import struct


def msgtype_of(message) -> str:
    """The ROS type name of an rclpy message, e.g. 'sensor_msgs/msg/JointState'."""
    package, kind = type(message).__module__.split('.')[:2]
    return f'{package}/{kind}/{type(message).__name__}'


def serialize(message) -> bytes:
    """`message` (an rclpy message) as CDR, cut to the length its fields encode to."""
    from rclpy.serialization import serialize_message
    return exact_cdr(serialize_message(message), msgtype_of(message))


def exact_cdr(data: bytes, msgtype: str) -> bytes:
    """`data` without the bytes after the end of its `msgtype` message, as rosbags decodes it.

    Costs a rosbags deserialization (about 50 us for a 45-joint JointState, 7 us for an Image,
    but 17 ms for a 15k-point Marker: for markers built here it is not needed, see
    result_messages.py). Unknown types and undecodable data are returned unchanged.
    """
    from ihoi_ros.bag_io import jazzy_typestore
    store = jazzy_typestore()
    if msgtype not in store.types or len(data) < 4 or data[:2] not in (b'\x00\x00', b'\x00\x01'):
        return data
    msgdef = store.get_msgdef(msgtype)
    decode = msgdef.deserialize_cdr_le if data[1] == 1 else msgdef.deserialize_cdr_be
    try:
        _, end = decode(memoryview(data)[4:], 0, msgdef.cls, store)
    except Exception:  # noqa: BLE001 (not ours to judge here: the reader reports bad data)
        return data
    return data[:4 + end]


def cdr_header_stamp(data: bytes) -> tuple[int, int]:
    """(sec, nanosec) of a serialized message that starts with a std_msgs/Header."""
    endian = '<' if data[1] == 1 else '>'  # encapsulation: CDR_LE = 00 01, CDR_BE = 00 00
    return struct.unpack_from(f'{endian}iI', data, 4)
