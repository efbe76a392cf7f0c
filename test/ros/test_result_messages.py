"""PipelineResult -> ROS messages: names, shapes, header copies, DELETE markers, no NaN."""
from types import SimpleNamespace

import numpy as np
import pytest
from geometry_msgs.msg import Point
from rclpy.serialization import deserialize_message, serialize_message
from visualization_msgs.msg import Marker

from ihoi_core.geometry import axis_angle_to_matrix_np, make_transform
from ihoi_core.hand_model import ARTICULATION_NAMES
from ihoi_core.types import CameraIntrinsics, HandObject, HandResult, ObjectMesh, PipelineResult
from ihoi_ros.result_messages import copy_header, result_messages, triangle_marker_bytes

HEADER = SimpleNamespace(stamp=SimpleNamespace(sec=17, nanosec=999), frame_id='camera_optical')


def _hand(rng: np.random.Generator) -> HandResult:
    c_T_w = make_transform(axis_angle_to_matrix_np(rng.normal(size=3)), [0.05, -0.02, 0.6])
    c_vertices = rng.normal(0.0, 0.05, (30, 3)).astype(np.float32) + [0, 0, 0.6]
    faces = rng.integers(0, 30, (40, 3)).astype(np.int32)
    return HandResult('left', 0.8, rng.normal(0, 0.3, (15, 3)), 1.1, c_T_w,
                      rng.uniform(0, 200, (21, 2)), rng.normal(0, 0.05, (21, 3)) + [0, 0, 0.6],
                      2.0, c_vertices, faces)


def _result(hand=None, object_mesh=None) -> PipelineResult:
    objects = [HandObject(hand, object_mesh, 'ok' if object_mesh else 'no object model')]
    return PipelineResult(CameraIntrinsics.default_for(64, 48), [hand] if hand else [],
                          objects if hand else [])


def _marker(data: bytes) -> Marker:
    return deserialize_message(data, Marker)


def test_every_message_copies_the_header_and_has_the_right_shape():
    rng = np.random.default_rng(0)
    hand = _hand(rng)
    object_mesh = ObjectMesh(rng.normal(0, 0.03, (12, 3)).astype(np.float32) + [0, 0, 0.5],
                             rng.integers(0, 12, (20, 3)).astype(np.int32))
    overlay = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    messages = result_messages(HEADER, _result(hand, object_mesh), overlay)
    assert messages.problems == []
    hand_marker, object_marker = _marker(messages.hand_marker), _marker(messages.object_marker)
    for msg in (messages.joint_state, messages.keypoints, messages.wrist_pose, hand_marker,
                object_marker, messages.debug_image):
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (17, 999)
        assert msg.header.frame_id == 'camera_optical'
    assert list(messages.joint_state.name) == list(ARTICULATION_NAMES)
    np.testing.assert_allclose(messages.joint_state.position, hand.articulation.reshape(-1))
    np.testing.assert_allclose([[p.position.x, p.position.y, p.position.z]
                                for p in messages.keypoints.poses], hand.c_keypoints)
    assert all(p.orientation.w == 1.0 for p in messages.keypoints.poses)
    position = messages.wrist_pose.pose.position
    np.testing.assert_allclose([position.x, position.y, position.z], hand.c_T_w[:3, 3])
    q = messages.wrist_pose.pose.orientation
    np.testing.assert_allclose(_rotation_from_quaternion(q.x, q.y, q.z, q.w), hand.c_T_w[:3, :3],
                               atol=1e-9)
    for marker, vertices, faces in ((hand_marker, hand.c_mesh_vertices, hand.mesh_faces),
                                    (object_marker, object_mesh.c_vertices, object_mesh.faces)):
        assert (marker.type, marker.action) == (Marker.TRIANGLE_LIST, Marker.ADD)
        np.testing.assert_array_equal(_points(marker), vertices[faces].reshape(-1, 3))
        assert (marker.scale.x, marker.pose.orientation.w, marker.color.a) == (1.0, 1.0, 1.0)
    assert hand_marker.ns != object_marker.ns
    image = messages.debug_image
    assert (image.encoding, image.width, image.height, image.step) == ('rgb8', 64, 48, 192)
    np.testing.assert_array_equal(np.frombuffer(bytes(image.data), np.uint8).reshape(48, 64, 3),
                                  overlay)


def test_no_hand_gives_delete_markers_and_nothing_else():
    messages = result_messages(HEADER, _result())
    assert messages.joint_state is None and messages.keypoints is None
    assert messages.wrist_pose is None and messages.debug_image is None
    for data in (messages.hand_marker, messages.object_marker):
        marker = _marker(data)
        assert marker.action == Marker.DELETE and len(marker.points) == 0
        assert (marker.header.stamp.sec, marker.header.frame_id) == (17, 'camera_optical')


@pytest.mark.parametrize('field, index, problem', [
    ('articulation', (3, 1), 'non-finite articulation'), ('c_T_w', (0, 3), 'non-finite c_T_w'),
    ('c_keypoints', (20, 2), 'non-finite c_keypoints'),
    ('c_mesh_vertices', (5, 0), 'non-finite mesh vertices')])
def test_a_hand_with_nan_is_not_published(field, index, problem):
    hand = _hand(np.random.default_rng(1))
    getattr(hand, field)[index] = np.nan
    messages = result_messages(HEADER, _result(hand))
    assert messages.joint_state is None and messages.keypoints is None
    assert _marker(messages.hand_marker).action == Marker.DELETE
    assert messages.problems == [f'hand not published: {problem}']


def test_bad_object_mesh_and_bad_rotation_are_refused():
    rng = np.random.default_rng(2)
    hand = _hand(rng)
    hand.c_T_w[:3, :3] *= 2.0
    object_mesh = ObjectMesh(np.zeros((4, 3), np.float32), np.array([[0, 1, 4]], np.int32))
    messages = result_messages(HEADER, _result(hand, object_mesh))
    assert messages.problems == ['hand not published: c_T_w rotation is not a rotation matrix',
                                 'object mesh not published: mesh face indices out of range']
    assert _marker(messages.object_marker).action == Marker.DELETE


def test_empty_object_mesh_is_a_delete():
    empty = ObjectMesh(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32))
    messages = result_messages(HEADER, _result(_hand(np.random.default_rng(3)), empty))
    assert _marker(messages.object_marker).action == Marker.DELETE


@pytest.mark.parametrize('frame_id', ['', 'c', 'cam', 'camera_optical_frame', 'abcdefgh'])
@pytest.mark.parametrize('ns', ['', 'h', 'hand', 'object'])
def test_spliced_marker_equals_rclpy_serialization(frame_id, ns, monkeypatch):
    """Every alignment case of the points block: same message as building Points one by one."""
    import ihoi_ros.result_messages as module
    monkeypatch.setattr(module, 'Point', None)  # the splice must not need the slow path
    rng = np.random.default_rng(len(frame_id) * 10 + len(ns))
    c_vertices, faces = rng.normal(size=(9, 3)), rng.integers(0, 9, (5, 3))
    header = SimpleNamespace(stamp=SimpleNamespace(sec=3, nanosec=4), frame_id=frame_id)
    spliced = triangle_marker_bytes(header, ns, c_vertices, faces, (0.1, 0.2, 0.3, 0.4), 7)
    reference = Marker(header=copy_header(header), ns=ns, id=7, type=Marker.TRIANGLE_LIST,
                       action=Marker.ADD)
    reference.pose.orientation.w = 1.0
    reference.scale.x = reference.scale.y = reference.scale.z = 1.0
    reference.color.r, reference.color.g, reference.color.b, reference.color.a = \
        0.1, 0.2, 0.3, 0.4
    reference.points = [Point(x=x, y=y, z=z) for x, y, z in c_vertices[faces].reshape(-1, 3)]
    assert _marker(spliced) == _marker(serialize_message(reference))
    assert len(spliced) == len(serialize_message(reference))


def _points(marker: Marker) -> np.ndarray:
    return np.array([[p.x, p.y, p.z] for p in marker.points])


def _rotation_from_quaternion(x, y, z, w) -> np.ndarray:
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def test_unexpected_layout_falls_back_to_building_points(monkeypatch):
    import ihoi_ros.result_messages as module
    rng = np.random.default_rng(4)
    c_vertices, faces = rng.normal(size=(9, 3)), rng.integers(0, 9, (5, 3))
    fast = triangle_marker_bytes(HEADER, 'hand', c_vertices, faces, (1.0, 1.0, 1.0, 1.0))
    monkeypatch.setattr(module, '_points_count_offset', lambda frame_id, ns: 6)
    slow = triangle_marker_bytes(HEADER, 'hand', c_vertices, faces, (1.0, 1.0, 1.0, 1.0))
    assert _marker(slow) == _marker(fast)
    np.testing.assert_array_equal(_points(_marker(slow)), c_vertices[faces].reshape(-1, 3))


def test_other_hands_get_marker_ids_and_a_later_frame_deletes_them():
    rng = np.random.default_rng(4)
    hand, other = _hand(rng), _hand(rng)
    meshes = [ObjectMesh(rng.normal(0, 0.03, (12, 3)).astype(np.float32) + [0, 0, 0.5],
                         rng.integers(0, 12, (20, 3)).astype(np.int32)) for _ in range(2)]
    result = _result(hand, meshes[0])
    result.hands.append(other)
    result.objects.append(HandObject(other, meshes[1], 'ok'))
    messages = result_messages(HEADER, result)
    assert messages.problems == [] and messages.marker_ids == 2 and messages.object_meshes == 2
    assert [_marker(m).id for m in (messages.hand_marker, messages.object_marker)] == [0, 0]
    (hand_1,), (object_1,) = messages.other_hand_markers, messages.other_object_markers
    hand_1, object_1 = _marker(hand_1), _marker(object_1)
    assert (hand_1.id, hand_1.ns, hand_1.action) == (1, 'hand', Marker.ADD)
    assert (object_1.id, object_1.ns, object_1.action) == (1, 'object', Marker.ADD)
    np.testing.assert_array_equal(_points(hand_1), other.c_mesh_vertices[other.mesh_faces]
                                  .reshape(-1, 3))
    np.testing.assert_array_equal(_points(object_1), meshes[1].c_vertices[meshes[1].faces]
                                  .reshape(-1, 3))
    # The next frame sees one hand: ids 1 and 2 (used two frames back) are deleted.
    later = result_messages(HEADER, _result(hand, meshes[0]), marker_ids=3)
    assert later.marker_ids == 1
    assert [(_marker(m).id, _marker(m).action) for m in later.other_object_markers] == \
        [(1, Marker.DELETE), (2, Marker.DELETE)]
    assert [_marker(m).ns for m in later.other_hand_markers] == ['hand', 'hand']


def test_a_bad_other_hand_is_refused_with_its_id():
    rng = np.random.default_rng(5)
    hand, other = _hand(rng), _hand(rng)
    other.c_T_w[0, 3] = np.nan
    result = _result(hand)
    result.objects.append(HandObject(other, None, 'empty level set'))
    messages = result_messages(HEADER, result)
    assert messages.problems == ['hand (id 1) not published: non-finite c_T_w']
    assert messages.object_meshes == 0
    assert _marker(messages.other_hand_markers[0]).action == Marker.DELETE
    assert _marker(messages.hand_marker).action == Marker.ADD


def test_each_side_gets_its_largest_hand_whatever_the_policy():
    rng = np.random.default_rng(6)
    left, small_left, right = _hand(rng), _hand(rng), _hand(rng)
    right.handedness = 'right'
    small_left.keypoints_2d = left.keypoints_2d * 0.5  # a smaller box
    result = _result(right)  # the policy chose the right hand and reconstructed nothing else
    result.hands += [small_left, left]
    messages = result_messages(HEADER, result)
    np.testing.assert_allclose(messages.right_joint_state.position, right.articulation.reshape(-1))
    np.testing.assert_allclose(messages.left_joint_state.position, left.articulation.reshape(-1))
    position = messages.left_wrist_pose.pose.position
    np.testing.assert_allclose([position.x, position.y, position.z], left.c_T_w[:3, 3])
    assert len(messages.left_keypoints.poses) == 21
    assert messages.left_joint_state.header.stamp.sec == 17
    only_right = result_messages(HEADER, _result(right))
    assert only_right.left_joint_state is None and only_right.left_wrist_pose is None
    right.c_T_w[0, 3] = np.nan  # reported once, not again for its side
    bad = result_messages(HEADER, _result(right))
    assert bad.problems == ['hand not published: non-finite c_T_w']
    assert bad.right_joint_state is None


def test_tracked_hands_have_their_track_ids_as_marker_ids_and_on_hand_tracks():
    from ihoi_ros.cdr import serialize
    rng = np.random.default_rng(8)
    hand, other, small = _hand(rng), _hand(rng), _hand(rng)
    hand.track_id, other.track_id, small.track_id = 7, 3, 9
    other.handedness = 'right'
    small.keypoints_2d = small.keypoints_2d * 0.2  # smaller than both
    result = _result(hand)
    result.hands += [small, other]
    result.objects.append(HandObject(other, None, 'no object model'))
    messages = result_messages(HEADER, result, marker_ids=(3, 5, 7))
    assert messages.marker_ids == (3, 7)
    assert _marker(messages.hand_marker).id == 7
    ids = [(_marker(m).id, _marker(m).action) for m in messages.other_hand_markers]
    assert ids == [(3, Marker.ADD), (5, Marker.DELETE)]  # 5 was used before and is gone
    tracks = messages.hand_tracks.markers
    assert [(m.id, m.text) for m in tracks] == [(7, 'left'), (3, 'right'), (9, 'left')]
    assert tracks[0].pose.position.z == pytest.approx(hand.c_T_w[2, 3])
    assert all(m.header.stamp.sec == 17 and m.header.frame_id == 'camera_optical'
               for m in tracks)
    assert len(serialize(messages.hand_tracks)) > 0
    untracked = result_messages(HEADER, _result(_hand(rng)))
    assert [m.id for m in untracked.hand_tracks.markers] == [0] and untracked.marker_ids == 1
    empty = result_messages(HEADER, _result())
    assert empty.hand_tracks.markers == []
