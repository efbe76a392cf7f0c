"""PipelineResult -> the node's ROS messages, every header a copy of the input image's.

Nothing published carries a NaN: a hand or mesh with non-finite values is dropped (and reported in
`ResultMessages.problems`) instead. Mesh markers are returned already serialized (CDR bytes, which
`Publisher.publish` and rosbags writers take as they are): building a Marker's points one
geometry_msgs/Point at a time is far too slow for meshes of thousands of
triangles; the byte splice below is not. rclpy's serialization of a Marker is exact (no stray bytes
at the end, unlike a JointState's: see cdr.py), because its only sequence of 8-byte values,
`points`, starts on an 8-byte boundary; the splice keeps it so.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, PoseArray, PoseStamped
from rclpy.serialization import serialize_message
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from ihoi_core.geometry import quaternion_xyzw_from_matrix
from ihoi_core.hand_model import ARTICULATION_NAMES
from ihoi_core.pipeline import choose_hand
from ihoi_core.types import HandResult, ObjectMesh, PipelineResult
from ihoi_ros.image_conversion import rgb_to_image_fields

HAND_MARKER_NS = 'hand'
OBJECT_MARKER_NS = 'object'
TRACK_MARKER_NS = 'track'
SIDES = ('left', 'right')  # the per-side topics: ~/left/..., ~/right/...
HAND_COLOR_RGBA = (0.92, 0.72, 0.58, 1.0)
OBJECT_COLOR_RGBA = (0.25, 0.6, 0.95, 1.0)


@dataclass
class ResultMessages:
    """What one processed frame publishes. None = publish nothing on that topic."""

    joint_state: JointState | None  # the 45 articulation angles of the chosen hand
    keypoints: PoseArray | None  # 21 keypoints, camera frame, orientation unused (identity)
    wrist_pose: PoseStamped | None  # c_T_w of the chosen hand
    hand_marker: bytes  # serialized Marker id 0: TRIANGLE_LIST (ADD) or DELETE when no hand
    object_marker: bytes  # serialized Marker id 0: TRIANGLE_LIST (ADD) or DELETE when no object
    debug_image: Image | None  # overlay, rgb8, when one was given
    problems: list[str] = field(default_factory=list)  # why a hand or mesh was not published
    # Hand policy 'all': the other hands and their objects as Markers id 1, 2, ... on the same
    # topics (hand k's object has id k), then DELETEs of the ids an earlier frame used and this
    # one does not. Publish them before id 0, so that a frame's last Marker on each topic is the
    # chosen hand's.
    other_hand_markers: list[bytes] = field(default_factory=list)
    other_object_markers: list[bytes] = field(default_factory=list)
    # Ids this frame used (pass as `marker_ids` with the next frame): a count (ids 0, 1, ...)
    # for untracked hands, the tuple of ids for tracked ones (Marker id = track id).
    marker_ids: int | tuple[int, ...] = 1
    object_meshes: int = 0  # object meshes published (ADD markers) in this frame
    # By side, whatever the hand policy: the largest fitted left and right hand (for two-handed
    # set-ups, e.g. bimanual demonstrations), on ~/left/... and ~/right/...; None when that side
    # was not seen.
    left_joint_state: JointState | None = None
    left_keypoints: PoseArray | None = None
    left_wrist_pose: PoseStamped | None = None
    right_joint_state: JointState | None = None
    right_keypoints: PoseArray | None = None
    right_wrist_pose: PoseStamped | None = None
    # One TEXT_VIEW_FACING Marker per hand (id = its Marker id: the track id, else its place in
    # this list; text = side; pose = wrist), the chosen hand first, then the others largest
    # first, so the first of each side is the per-side topics' hand.
    hand_tracks: MarkerArray | None = None


def copy_header(header) -> Header:
    """A new std_msgs/Header with the stamp and frame_id of any header-like object."""
    stamp = Time(sec=int(header.stamp.sec), nanosec=int(header.stamp.nanosec))
    return Header(stamp=stamp, frame_id=str(header.frame_id))


def result_messages(header, result: PipelineResult, debug_image_rgb: np.ndarray | None = None,
                    marker_ids: int | tuple[int, ...] = 1) -> ResultMessages:
    """All messages for `result`, stamped with a copy of the input image's `header`.

    `marker_ids`: the Marker ids the previous frame used (its `ResultMessages.marker_ids`);
    the ones this frame does not use get a DELETE, so no stale mesh stays in RViz. A hand with
    a track id has it as its Marker id.
    """
    problems = []
    hand = _publishable_hand(result.hand, problems)
    object_mesh = _publishable_mesh(result.object_mesh, problems)
    chosen_id = _marker_id(result.hand, 0)
    other_hand_markers, other_object_markers, other_meshes, used_ids = _other_markers(
        header, result, marker_ids, problems)
    return ResultMessages(
        joint_state=joint_state(header, hand) if hand is not None else None,
        keypoints=keypoints_pose_array(header, hand) if hand is not None else None,
        wrist_pose=wrist_pose(header, hand) if hand is not None else None,
        hand_marker=hand_marker_bytes(header, hand, chosen_id),
        object_marker=object_marker_bytes(header, object_mesh, chosen_id),
        debug_image=debug_image(header, debug_image_rgb) if debug_image_rgb is not None else None,
        problems=problems, other_hand_markers=other_hand_markers,
        other_object_markers=other_object_markers, marker_ids=used_ids,
        object_meshes=sum(m is not None and len(m.faces) > 0
                          for m in [object_mesh, *other_meshes]),
        hand_tracks=hand_tracks(header, result),
        **_by_side(header, result, problems))


def used_marker_ids(marker_ids: int | tuple[int, ...]) -> list[int]:
    """The ids a ResultMessages.marker_ids stands for, ascending."""
    return list(range(marker_ids)) if isinstance(marker_ids, int) else sorted(marker_ids)


def _marker_id(hand: HandResult | None, untracked_id: int) -> int:
    """A hand's Marker id: its track id, else its place (0 the chosen hand, k the k-th other)."""
    return untracked_id if hand is None or hand.track_id is None else int(hand.track_id)


def hand_tracks(header, result: PipelineResult) -> MarkerArray:
    """~/hand_tracks: each hand's id and side at its wrist (see ResultMessages)."""
    chosen = [item.hand for item in result.objects[:1]]
    others = sorted((h for h in result.hands if not any(h is c for c in chosen)),
                    key=lambda h: -h.box_size_px)
    markers = []
    for place, hand in enumerate([*chosen, *others]):
        if hand_problem(hand):
            continue
        pose = wrist_pose(header, hand).pose
        marker = Marker(header=copy_header(header), ns=TRACK_MARKER_NS,
                        id=_marker_id(hand, place),
                        type=Marker.TEXT_VIEW_FACING, action=Marker.ADD, pose=pose,
                        text=hand.handedness, color=ColorRGBA(r=1.0, g=1.0, b=1.0, a=1.0))
        marker.scale.z = 0.03  # text height, metres
        markers.append(marker)
    return MarkerArray(markers=markers)


def _other_markers(header, result: PipelineResult, marker_ids: int | tuple[int, ...],
                   problems: list[str]):
    """Hand and object Markers of the other hands (id 1, 2, ... or their track ids), then
    DELETEs of the ids in marker_ids this frame does not use; the other hands' publishable
    meshes; and the ids this frame uses (a count when untracked, see ResultMessages)."""
    hand_markers, object_markers, meshes = [], [], []
    ids = [_marker_id(item.hand, k) for k, item in enumerate(result.objects)] or [0]
    for marker_id, item in zip(ids[1:], result.other_objects):
        other_hand = _publishable_hand(item.hand, problems, f' (id {marker_id})')
        other_mesh = _publishable_mesh(item.mesh, problems, f' (id {marker_id})')
        hand_markers.append(hand_marker_bytes(header, other_hand, marker_id))
        object_markers.append(object_marker_bytes(header, other_mesh, marker_id))
        meshes.append(other_mesh)
    for marker_id in used_marker_ids(marker_ids):
        if marker_id not in ids:
            hand_markers.append(delete_marker_bytes(header, HAND_MARKER_NS, marker_id))
            object_markers.append(delete_marker_bytes(header, OBJECT_MARKER_NS, marker_id))
    tracked = any(item.hand.track_id is not None for item in result.objects)
    return hand_markers, object_markers, meshes, tuple(sorted(ids)) if tracked else len(ids)


def _by_side(header, result: PipelineResult, problems: list[str]) -> dict:
    """ResultMessages' left_* and right_* fields: the largest publishable hand of each side."""
    messages = {}
    reported = [result.hand, *(item.hand for item in result.other_objects)]  # checked already
    for side in SIDES:
        hand = choose_hand(result.hands, side)
        hand = _publishable_hand(hand, [] if any(hand is h for h in reported) else problems,
                                 f' ({side})')
        if hand is not None:
            messages[f'{side}_joint_state'] = joint_state(header, hand)
            messages[f'{side}_keypoints'] = keypoints_pose_array(header, hand)
            messages[f'{side}_wrist_pose'] = wrist_pose(header, hand)
    return messages


def _publishable_hand(hand: HandResult | None, problems: list[str],
                      which: str = '') -> HandResult | None:
    """`hand`, or None (with the reason appended to `problems`) when it cannot be published."""
    if hand is not None and (problem := hand_problem(hand)):
        problems.append(f'hand{which} not published: {problem}')
        return None
    return hand


def _publishable_mesh(mesh: ObjectMesh | None, problems: list[str],
                      which: str = '') -> ObjectMesh | None:
    if mesh is not None and (problem := mesh_problem(mesh.c_vertices, mesh.faces)):
        problems.append(f'object mesh{which} not published: {problem}')
        return None
    return mesh


def hand_problem(hand: HandResult) -> str:
    """Why `hand` cannot be published ('' when it can)."""
    for name in ('articulation', 'c_T_w', 'c_keypoints'):
        if not np.all(np.isfinite(getattr(hand, name))):
            return f'non-finite {name}'
    if np.asarray(hand.articulation).size != len(ARTICULATION_NAMES):
        return f'articulation has {np.asarray(hand.articulation).size} values, expected 45'
    if np.asarray(hand.c_keypoints).shape != (21, 3):
        return f'c_keypoints has shape {np.asarray(hand.c_keypoints).shape}, expected (21, 3)'
    c_R_w = np.asarray(hand.c_T_w, dtype=np.float64)[:3, :3]
    if not np.allclose(c_R_w @ c_R_w.T, np.eye(3), atol=1e-4) or np.linalg.det(c_R_w) <= 0:
        return 'c_T_w rotation is not a rotation matrix'
    return mesh_problem(hand.c_mesh_vertices, hand.mesh_faces)


def mesh_problem(c_vertices: np.ndarray, faces: np.ndarray) -> str:
    """Why a mesh cannot be published ('' when it can; an empty mesh is published as DELETE)."""
    c_vertices, faces = np.asarray(c_vertices), np.asarray(faces)
    if c_vertices.ndim != 2 or c_vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        return f'mesh shapes {c_vertices.shape} and {faces.shape}, expected (V, 3) and (F, 3)'
    if not np.all(np.isfinite(c_vertices)):
        return 'non-finite mesh vertices'
    if faces.size and (faces.min() < 0 or faces.max() >= len(c_vertices)):
        return 'mesh face indices out of range'
    return ''


def joint_state(header, hand: HandResult) -> JointState:
    """The 45 articulation angles (radians, right-hand model) named like 'index_mcp_x'."""
    positions = np.asarray(hand.articulation, dtype=np.float64).reshape(-1)
    return JointState(header=copy_header(header), name=list(ARTICULATION_NAMES),
                      position=positions.tolist())


def keypoints_pose_array(header, hand: HandResult) -> PoseArray:
    """The 21 fitted keypoints (MediaPipe order) in the camera frame; orientations identity."""
    poses = []
    for x, y, z in np.asarray(hand.c_keypoints, dtype=np.float64).tolist():
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = x, y, z
        poses.append(pose)
    return PoseArray(header=copy_header(header), poses=poses)


def wrist_pose(header, hand: HandResult) -> PoseStamped:
    """The wrist frame in the camera frame (c_T_w)."""
    c_T_w = np.asarray(hand.c_T_w, dtype=np.float64)
    message = PoseStamped(header=copy_header(header))
    position, orientation = message.pose.position, message.pose.orientation
    position.x, position.y, position.z = c_T_w[:3, 3].tolist()
    orientation.x, orientation.y, orientation.z, orientation.w = \
        quaternion_xyzw_from_matrix(c_T_w[:3, :3]).tolist()
    return message


def hand_marker_bytes(header, hand: HandResult | None, marker_id: int = 0) -> bytes:
    """The hand surface as a serialized TRIANGLE_LIST Marker, or a DELETE when there is none."""
    if hand is None:
        return delete_marker_bytes(header, HAND_MARKER_NS, marker_id)
    return triangle_marker_bytes(header, HAND_MARKER_NS, hand.c_mesh_vertices, hand.mesh_faces,
                                 HAND_COLOR_RGBA, marker_id)


def object_marker_bytes(header, object_mesh: ObjectMesh | None, marker_id: int = 0) -> bytes:
    """The object surface as a serialized TRIANGLE_LIST Marker, or a DELETE when there is none."""
    if object_mesh is None:
        return delete_marker_bytes(header, OBJECT_MARKER_NS, marker_id)
    return triangle_marker_bytes(header, OBJECT_MARKER_NS, object_mesh.c_vertices,
                                 object_mesh.faces, OBJECT_COLOR_RGBA, marker_id)


def delete_marker_bytes(header, ns: str, marker_id: int = 0) -> bytes:
    """A serialized DELETE Marker for (ns, marker_id), so no stale geometry stays in RViz."""
    marker = Marker(header=copy_header(header), ns=ns, id=marker_id, action=Marker.DELETE)
    return serialize_message(marker)


def triangle_marker_bytes(header, ns: str, c_vertices: np.ndarray, faces: np.ndarray,
                          color_rgba: tuple[float, float, float, float],
                          marker_id: int = 0) -> bytes:
    """A serialized TRIANGLE_LIST Marker of a mesh, camera frame; an empty mesh gives a DELETE.

    The Marker is serialized without points and the points are spliced in as one float64 block
    (little-endian CDR: a uint32 count, then x, y, z per triangle corner).
    """
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(faces) == 0:
        return delete_marker_bytes(header, ns, marker_id)
    c_corners = np.asarray(c_vertices, dtype='<f8')[faces].reshape(-1, 3)  # (3F, 3)
    red, green, blue, alpha = (float(c) for c in color_rgba)
    marker = Marker(header=copy_header(header), ns=ns, id=marker_id, type=Marker.TRIANGLE_LIST,
                    action=Marker.ADD, color=ColorRGBA(r=red, g=green, b=blue, a=alpha))
    marker.pose.orientation.w = 1.0
    marker.scale.x = marker.scale.y = marker.scale.z = 1.0
    empty = serialize_message(marker)
    count_at = _points_count_offset(marker.header.frame_id, ns)  # after the encapsulation
    offset = 4 + count_at + 4  # where the points start in `empty`'s bytes
    # The count always lands 4 bytes before an 8-byte boundary (pose and scale are doubles), so
    # the float64 block follows it with no padding. Anything else: build the points the slow way.
    if (empty[:2] != b'\x00\x01' or (count_at + 4) % 8 != 0
            or empty[offset - 4:offset] != b'\x00\x00\x00\x00'):
        marker.points = [Point(x=x, y=y, z=z) for x, y, z in c_corners.tolist()]
        return serialize_message(marker)
    return b''.join((empty[:offset - 4], struct.pack('<I', len(c_corners)),
                     np.ascontiguousarray(c_corners).tobytes(), empty[offset:]))


def debug_image(header, image_rgb: np.ndarray) -> Image:
    """An rgb8 Image of `image_rgb` (H, W, 3) uint8."""
    return Image(header=copy_header(header), **rgb_to_image_fields(image_rgb))


def _points_count_offset(frame_id: str, ns: str) -> int:
    """Where Marker.points' uint32 count lies in its CDR, after the 4-byte encapsulation header.

    Every field after `points` aligns to at most 4 bytes, so inserting 4-byte-multiple blocks
    there leaves the tail's bytes valid.
    """
    pos = 8  # header.stamp: int32 sec, uint32 nanosec
    pos += 4 + len(frame_id.encode()) + 1  # header.frame_id: uint32 length, bytes, NUL
    pos = _align(pos, 4) + 4 + len(ns.encode()) + 1  # ns
    pos = _align(pos, 4) + 3 * 4  # id, type, action
    pos = _align(pos, 8) + 10 * 8  # pose (7 doubles), scale (3 doubles)
    pos = _align(pos, 4) + 4 * 4 + 8  # color (4 floats), lifetime (int32, uint32)
    pos += 1  # frame_locked
    return _align(pos, 4)


def _align(pos: int, size: int) -> int:
    return (pos + size - 1) // size * size
