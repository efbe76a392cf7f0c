"""`ihoi bag`, `ihoi play` and the demo over real rosbag2 files (sqlite3 and MCAP, via rosbags).

The output bags are read back with rosbags' own Reader and rclpy's deserializer, not with the code
under test. Frames with a hand use the sample render (ihoi_core/assets/sample_hand.png) or, until
it exists, a development photo; frames without one are blank.
"""
import json
import math
import os
import struct
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import rclpy
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.rosbag2 import CompressionFormat, CompressionMode, Reader, StoragePlugin, Writer
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, JointState
from std_msgs.msg import String
from visualization_msgs.msg import Marker

from ros_testing import DOMAIN_ID
from ihoi_core.hand_model import ARTICULATION_NAMES
from ihoi_core.image_io import read_image_rgb
from ihoi_core.pipeline import Pipeline
from ihoi_core.types import CameraIntrinsics, InputError, ObjectMesh, PipelineResult
from ihoi_ros.bag_io import BagError, BagReader, BagWriter, jazzy_typestore
from ihoi_ros.bag_play import BagPlayer
from ihoi_ros.bag_process import BagProcessConfig, process_bag
from ihoi_ros.compressed_image import compressed_image_to_rgb, rgb_to_compressed_fields
from ihoi_ros.cdr import cdr_header_stamp
from ihoi_ros.demo import cdr_marker_array_stamp, marker_action, run_demo

REPO = Path(__file__).resolve().parents[2]
DEV_IMAGES = REPO.parent / 'shared' / 'dev_images'
SAMPLE_IMAGE = REPO / 'ihoi_core' / 'assets' / 'sample_hand.png'
DEV_PHOTO = DEV_IMAGES / 'ihoi_demo_test.jpg'
SIZE = (320, 240)  # width, height of the test frames
START_NS = 1_700_000_000 * 10**9
IMAGE_TOPIC = '/cam/image_raw'
INFO_TOPIC = '/cam/camera_info'
NODE = '/ihoi_node'


class _Tetrahedron:
    """Object stage stand-in: a small tetrahedron at the wrist, so object markers get an ADD."""

    def reconstruct(self, image_rgb, intrinsics, hand):
        c_vertices = (hand.c_keypoints[0] + np.array(
            [[0, 0, 0], [0.03, 0, 0], [0, 0.03, 0], [0, 0, 0.03]])).astype(np.float32)
        return ObjectMesh(c_vertices, np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])), 'ok'


class _NoHands:
    """A pipeline that finds nothing, instantly (for tests about the bag, not the pipeline)."""

    config = None

    def __call__(self, image_rgb, intrinsics):
        h, w = image_rgb.shape[:2]
        return PipelineResult(intrinsics or CameraIntrinsics.default_for(w, h),
                              timings_ms={'total': 0.0})


class _CountedHands:
    """A pipeline that sees (first pixel // 100) hands, each holding a tetrahedron (policy all)."""

    config = None

    def __call__(self, image_rgb, intrinsics):
        from ihoi_core.types import HandObject, HandResult
        h, w = image_rgb.shape[:2]
        result = PipelineResult(intrinsics or CameraIntrinsics.default_for(w, h),
                                timings_ms={'total': 0.0})
        faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], np.int32)
        for k in range(int(image_rgb[0, 0, 0]) // 100):
            c_T_w = np.eye(4)
            c_T_w[:3, 3] = (0.1 * k, 0.0, 0.5)
            keypoints = np.linspace([0, 0, 0.5], [0.1, 0.1, 0.6], 21) + [0.1 * k, 0, 0]
            c_vertices = keypoints[:4].astype(np.float32)
            result.hands.append(HandResult('right', 0.9, np.zeros((15, 3)), 1.0, c_T_w,
                                           np.linspace([10, 10], [40, 40], 21) + 50 * k,
                                           keypoints, 1.0, c_vertices, faces))
        objects = [HandObject(hand, ObjectMesh(hand.c_mesh_vertices + 0.01, faces), 'ok')
                   for hand in result.hands]
        result.objects = objects
        return result


@pytest.fixture(scope='module')
def hand_rgb():
    path = SAMPLE_IMAGE if SAMPLE_IMAGE.is_file() else DEV_PHOTO
    if not path.is_file():
        pytest.skip('no hand image: neither the sample render nor ../shared/dev_images')
    image = read_image_rgb(str(path))
    h, w = image.shape[:2]
    scale = min(SIZE[0] / w, SIZE[1] / h)
    resized = cv2.resize(image, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_AREA)
    canvas = np.full((SIZE[1], SIZE[0], 3), 128, np.uint8)
    top, left = (SIZE[1] - resized.shape[0]) // 2, (SIZE[0] - resized.shape[1]) // 2
    canvas[top:top + resized.shape[0], left:left + resized.shape[1]] = resized
    return canvas


@pytest.fixture(scope='module')
def pipeline(hand_rgb):
    pipe = Pipeline(object_model=_Tetrahedron())
    assert pipe(hand_rgb).hand is not None, 'MediaPipe does not see the test hand image'
    yield pipe
    pipe.close()


def frames_with_hands(hand_rgb):
    """(image, has a hand) per frame: hand, grey, hand shifted by 4 px, black."""
    return [(hand_rgb, True), (np.full_like(hand_rgb, 128), False),
            (np.roll(hand_rgb, 4, axis=1), True), (np.zeros_like(hand_rgb), False)]


def image_message(rgb, kind: str):
    if kind == 'raw':  # bgr8 with 4 bytes of row padding, as some drivers send
        height, width = rgb.shape[:2]
        rows = np.concatenate([rgb[:, :, ::-1].reshape(height, -1),
                               np.zeros((height, 4), np.uint8)], axis=1)
        return Image(height=height, width=width, encoding='bgr8', step=rows.shape[1],
                     data=rows.tobytes())
    return CompressedImage(**rgb_to_compressed_fields(rgb, kind))


CALIBRATED_K = [300.0, 0.0, SIZE[0] / 2, 0.0, 300.0, SIZE[1] / 2, 0.0, 0.0, 1.0]


def write_input_bag(path: Path, storage: str, kind: str, images, info_ks=None) -> list[dict]:
    """A camera-like bag: CameraInfo + image per frame, and a String; returns what was written.

    `info_ks`: the CameraInfo's k per frame (default: CALIBRATED_K in every frame).
    """
    topic = IMAGE_TOPIC if kind == 'raw' else f'{IMAGE_TOPIC}/compressed'
    writer = BagWriter(path, storage)
    writer.add_topic(INFO_TOPIC, 'sensor_msgs/msg/CameraInfo')
    writer.add_topic(topic, 'sensor_msgs/msg/Image' if kind == 'raw' else
                     'sensor_msgs/msg/CompressedImage')
    writer.add_topic('/notes', 'std_msgs/msg/String')
    writer.write('/notes', START_NS - 1, serialize_message(String(data='recorded by a test')))
    frames = []
    for index, rgb in enumerate(images):
        bag_ns = START_NS + index * 10**8
        info = CameraInfo(width=SIZE[0], height=SIZE[1],
                          k=CALIBRATED_K if info_ks is None else info_ks[index])
        info.header.stamp.sec, info.header.stamp.nanosec = 1000 + index, 5000 + index
        info.header.frame_id = 'test_camera'
        image = image_message(rgb, kind)
        image.header = info.header
        data = serialize_message(image)
        writer.write(INFO_TOPIC, bag_ns, serialize_message(info))
        writer.write(topic, bag_ns + 1000, data)
        frames.append({'stamp': (1000 + index, 5000 + index), 'bag_ns': bag_ns + 1000,
                       'data': data, 'topic': topic})
    writer.close()
    return frames


def read_bag(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    """topic -> [(bag time, CDR)] with rosbags' Reader, independent of the code under test."""
    messages = {}
    with Reader(path) as reader:
        for connection, bag_ns, data in reader.messages():
            messages.setdefault(connection.topic, []).append((bag_ns, bytes(data)))
    return messages


def custom_data(path: Path) -> dict:
    with Reader(path) as reader:
        return dict(reader.storage.metadata.custom or {})


def stamps(messages, cls) -> list[tuple[int, int]]:
    headers = [deserialize_message(data, cls).header for _, data in messages]
    return [(h.stamp.sec, h.stamp.nanosec) for h in headers]


@pytest.mark.parametrize('storage,kind', [('sqlite3', 'raw'), ('mcap', 'raw'),
                                          ('sqlite3', 'jpeg'), ('mcap', 'png')])
def test_round_trip_one_marker_per_frame_one_joint_state_per_hand(tmp_path, pipeline, hand_rgb,
                                                                  storage, kind):
    frames = frames_with_hands(hand_rgb)
    written = write_input_bag(tmp_path / 'in', storage, kind, [f for f, _ in frames])
    export = tmp_path / 'files' if storage == 'sqlite3' else ''
    mesh_format = 'glb' if kind == 'png' else 'ply'
    summary = process_bag(BagProcessConfig(str(tmp_path / 'in'), str(tmp_path / 'out'),
                                           export_dir=str(export), mesh_format=mesh_format),
                          pipeline)
    hands = [has_hand for _, has_hand in frames]
    assert summary.status == 'complete', summary.error
    assert (summary.frames, summary.with_hand, summary.with_object) == (4, 2, 2)
    assert summary.camera_info_topic == INFO_TOPIC
    out = read_bag(tmp_path / 'out')
    input_stamps = [f['stamp'] for f in written]
    image_bag_ns = [f['bag_ns'] for f in written]
    # the input, unchanged
    assert [d for _, d in out[written[0]['topic']]] == [f['data'] for f in written]
    assert len(out[INFO_TOPIC]) == 4 and len(out['/notes']) == 1
    # one Marker per frame on each marker topic, DELETE where there is no hand (or object)
    for topic in (f'{NODE}/hand_mesh', f'{NODE}/object_mesh'):
        assert [t for t, _ in out[topic]] == image_bag_ns, topic
        markers = [deserialize_message(d, Marker) for _, d in out[topic]]
        assert [(m.header.stamp.sec, m.header.stamp.nanosec) for m in markers] == input_stamps
        assert [m.action == Marker.ADD for m in markers] == hands, topic
        assert all(m.header.frame_id == 'test_camera' for m in markers)
        assert all(len(m.points) > 0 and len(m.points) % 3 == 0
                   for m in markers if m.action == Marker.ADD)
    # one JointState (and keypoints, wrist pose) per frame with a hand, stamped like its image
    hand_stamps = [s for s, has_hand in zip(input_stamps, hands) if has_hand]
    assert stamps(out[f'{NODE}/hand_joint_states'], JointState) == hand_stamps
    joint_state = deserialize_message(out[f'{NODE}/hand_joint_states'][0][1], JointState)
    assert list(joint_state.name) == list(ARTICULATION_NAMES)
    assert np.all(np.isfinite(joint_state.position))
    assert len(out[f'{NODE}/hand_keypoints']) == len(out[f'{NODE}/wrist_pose']) == 2
    debug = [deserialize_message(d, Image) for _, d in out[f'{NODE}/debug_image']]
    assert [(d.width, d.height, d.encoding) for d in debug] == [(*SIZE, 'rgb8')] * 4
    assert custom_data(tmp_path / 'out')['ihoi.status'] == 'complete'
    if export:
        for index, has_hand in enumerate(hands):
            folder = export / f'{index:06d}'
            result = json.loads((folder / 'result.json').read_text())
            assert (result['stamp']['sec'], result['stamp']['nanosec']) == input_stamps[index]
            assert (result['hand'] is not None) == has_hand
            assert (folder / f'hand.{mesh_format}').is_file() == has_hand
            assert (folder / f'object.{mesh_format}').is_file() == has_hand
            assert cv2.imread(str(folder / 'overlay.png')).shape == (SIZE[1], SIZE[0], 3)
        assert json.loads((export / 'summary.json').read_text())['with_hand'] == 2


def _truncate(bag: Path, share: float) -> None:
    storage_file = next(p for p in bag.iterdir() if p.suffix in ('.db3', '.mcap'))
    os.truncate(storage_file, int(storage_file.stat().st_size * share))


@pytest.mark.parametrize('storage', ['sqlite3', 'mcap'])
def test_truncated_bag_names_the_damage_and_keeps_the_frames_before_it(tmp_path, storage):
    images = [np.full((SIZE[1], SIZE[0], 3), 10 * i, np.uint8) for i in range(8)]
    written = write_input_bag(tmp_path / 'in', storage, 'raw', images)
    _truncate(tmp_path / 'in', 0.6)
    summary = process_bag(BagProcessConfig(str(tmp_path / 'in'), str(tmp_path / 'out'),
                                           image_topic=IMAGE_TOPIC), _NoHands())
    assert summary.status == 'partial'
    assert 'is damaged: message' in summary.error and 'cannot be read' in summary.error
    assert summary.notes and 'cannot be opened normally' in summary.notes[0]
    out = read_bag(tmp_path / 'out')  # opens: closed properly despite the error
    kept = len(out[IMAGE_TOPIC])
    assert 2 <= kept < 8 and summary.frames == kept
    assert [d for _, d in out[IMAGE_TOPIC]] == [f['data'] for f in written[:kept]]
    assert stamps(out[f'{NODE}/hand_mesh'], Marker) == [f['stamp'] for f in written[:kept]]
    assert custom_data(tmp_path / 'out')['ihoi.status'] == 'partial'


def test_cli_exit_code_and_message_on_a_truncated_bag(tmp_path, capsys):
    from ihoi_ros.cli import main
    images = [np.full((SIZE[1], SIZE[0], 3), 10 * i, np.uint8) for i in range(6)]
    write_input_bag(tmp_path / 'in', 'sqlite3', 'raw', images)
    _truncate(tmp_path / 'in', 0.7)
    code = main(['bag', str(tmp_path / 'in'), '-o', str(tmp_path / 'out'), '--checkpoint',
                 'none', '--no-debug-image'])
    printed = capsys.readouterr()
    assert code == 1
    assert 'partial:' in printed.out and 'error: bag' in printed.out and 'is damaged' in \
        printed.out
    assert read_bag(tmp_path / 'out')[f'{NODE}/hand_mesh']


def test_cli_bag_with_tracking_finds_the_hand_frames(tmp_path, hand_rgb, capsys):
    from ihoi_ros.cli import main
    frames = frames_with_hands(hand_rgb) + frames_with_hands(hand_rgb)
    write_input_bag(tmp_path / 'in', 'mcap', 'raw', [f for f, _ in frames])
    assert main(['bag', str(tmp_path / 'in'), '-o', str(tmp_path / 'out'), '--checkpoint',
                 'none', '--no-debug-image', '--max-hands', '1', '--tracking',
                 '--no-tracks']) == 0
    out = read_bag(tmp_path / 'out')
    markers = [deserialize_message(d, Marker) for _, d in out[f'{NODE}/hand_mesh']]
    assert [m.action == Marker.ADD for m in markers] == [has_hand for _, has_hand in frames]
    # With track ids (the default), a frame also deletes the ids of hands that left.
    assert main(['bag', str(tmp_path / 'in'), '-o', str(tmp_path / 'tracked'), '--checkpoint',
                 'none', '--no-debug-image', '--max-hands', '1', '--tracking']) == 0
    added = {}
    for stamp, data in read_bag(tmp_path / 'tracked')[f'{NODE}/hand_mesh']:
        added[stamp] = added.get(stamp, False) or \
            deserialize_message(data, Marker).action == Marker.ADD
    assert list(added.values()) == [has_hand for _, has_hand in frames]


def test_mcap_without_its_summary_yields_every_zstd_chunk_then_an_error(tmp_path):
    store = jazzy_typestore()
    writer = Writer(tmp_path / 'in', version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    writer.open()
    connection = writer.add_connection(IMAGE_TOPIC, 'sensor_msgs/msg/Image', typestore=store)
    rng = np.random.default_rng(0)
    for index in range(12):  # ~230 kB each: several zstd chunks of 1 MiB
        image = image_message(rng.integers(0, 30, (SIZE[1], SIZE[0], 3), dtype=np.uint8), 'raw')
        image.header.stamp.sec = index
        writer.write(connection, START_NS + index, serialize_message(image))
    writer.close()
    mcap = tmp_path / 'in' / 'in.mcap'
    footer = mcap.read_bytes()[-37:]
    summary_start = struct.unpack_from('<Q', footer, 9)[0]
    os.truncate(mcap, summary_start)  # as if the recorder died before writing its summary
    seen = []
    with BagReader(tmp_path / 'in') as reader:
        assert reader.recovery and reader.topics[IMAGE_TOPIC].count == 12
        with pytest.raises(BagError, match='MCAP summary'):
            for message in reader.messages():
                seen.append(deserialize_message(message.data, Image).header.stamp.sec)
    assert seen == list(range(12))


def test_undeserializable_message_is_named_and_frames_before_it_are_kept(tmp_path):
    images = [np.full((SIZE[1], SIZE[0], 3), 50, np.uint8)] * 4
    written = write_input_bag(tmp_path / 'in', 'mcap', 'raw', images)
    good = read_bag(tmp_path / 'in')
    rebuilt = BagWriter(tmp_path / 'bad', 'mcap')
    for topic, msgtype in ((INFO_TOPIC, 'sensor_msgs/msg/CameraInfo'),
                           (IMAGE_TOPIC, 'sensor_msgs/msg/Image')):
        rebuilt.add_topic(topic, msgtype)
    order = sorted((t, topic, d) for topic in (INFO_TOPIC, IMAGE_TOPIC) for t, d in good[topic])
    for bag_ns, topic, data in order:
        if topic == IMAGE_TOPIC and bag_ns == written[2]['bag_ns']:
            data = data[:40]  # the third image: cut inside its data
        rebuilt.write(topic, bag_ns, data)
    rebuilt.close()
    summary = process_bag(BagProcessConfig(str(tmp_path / 'bad'), str(tmp_path / 'out')),
                          _NoHands())
    assert summary.status == 'partial' and summary.frames == 2
    assert f'({IMAGE_TOPIC} at bag time {written[2]["bag_ns"]} ns) cannot be deserialized' in \
        summary.error
    out = read_bag(tmp_path / 'out')
    assert len(out[IMAGE_TOPIC]) == len(out[f'{NODE}/hand_mesh']) == 2


def test_bad_frame_stops_the_run_or_is_skipped_with_delete_markers(tmp_path):
    images = [np.full((SIZE[1], SIZE[0], 3), 50, np.uint8)] * 3
    write_input_bag(tmp_path / 'in', 'sqlite3', 'jpeg', images)
    bag = read_bag(tmp_path / 'in')
    rebuilt = BagWriter(tmp_path / 'bad', 'sqlite3')
    rebuilt.add_topic(f'{IMAGE_TOPIC}/compressed', 'sensor_msgs/msg/CompressedImage')
    for index, (bag_ns, data) in enumerate(bag[f'{IMAGE_TOPIC}/compressed']):
        message = deserialize_message(data, CompressedImage)
        if index == 1:
            message.data = b'\xff\xd8\xff\xe0' + bytes(60)  # valid CDR, not a decodable jpeg
        rebuilt.write(f'{IMAGE_TOPIC}/compressed', bag_ns, serialize_message(message))
    rebuilt.close()
    stopped = process_bag(BagProcessConfig(str(tmp_path / 'bad'), str(tmp_path / 'out1')),
                          _NoHands())
    assert stopped.status == 'partial' and stopped.frames == 1
    assert 'frame 2 (message 2' in stopped.error and '--skip-bad-frames' in stopped.error
    skipped = process_bag(BagProcessConfig(str(tmp_path / 'bad'), str(tmp_path / 'out2'),
                                           skip_bad_frames=True), _NoHands())
    assert skipped.status == 'complete' and (skipped.frames, skipped.bad_frames) == (3, 1)
    out = read_bag(tmp_path / 'out2')
    markers = [deserialize_message(d, Marker) for _, d in out[f'{NODE}/hand_mesh']]
    assert [m.action for m in markers] == [Marker.DELETE] * 3
    assert len(out[f'{NODE}/debug_image']) == 2  # nothing to show for the bad frame


def test_other_hands_get_marker_ids_and_meshes_and_leave_no_stale_marker(tmp_path):
    images = [np.full((SIZE[1], SIZE[0], 3), value, np.uint8) for value in (200, 100, 0)]
    write_input_bag(tmp_path / 'in', 'sqlite3', 'raw', images)  # 2 hands, then 1, then 0
    summary = process_bag(BagProcessConfig(str(tmp_path / 'in'), str(tmp_path / 'out'),
                                           export_dir=str(tmp_path / 'files')), _CountedHands())
    assert summary.status == 'complete' and summary.with_object == 2
    out = read_bag(tmp_path / 'out')
    for topic in (f'{NODE}/hand_mesh', f'{NODE}/object_mesh'):
        markers = [deserialize_message(d, Marker) for _, d in out[topic]]
        assert [(m.header.stamp.sec, m.id, m.action) for m in markers] == [
            (1000, 1, Marker.ADD), (1000, 0, Marker.ADD),  # id 0 last in each frame
            (1001, 1, Marker.DELETE), (1001, 0, Marker.ADD),  # the second hand left
            (1002, 0, Marker.DELETE)], topic
    assert len(out[f'{NODE}/hand_joint_states']) == 2  # the chosen hand's only
    assert stamps(out[f'{NODE}/right/hand_joint_states'], JointState) == [(1000, 5000),
                                                                         (1001, 5001)]
    assert f'{NODE}/left/hand_joint_states' not in out  # no left hand was seen
    files = tmp_path / 'files'
    assert sorted(p.name for p in (files / '000000').glob('*.ply')) == [
        'hand.ply', 'hand_1.ply', 'object.ply', 'object_1.ply']
    assert sorted(p.name for p in (files / '000001').glob('*.ply')) == ['hand.ply', 'object.ply']
    other = json.loads((files / '000000' / 'result.json').read_text())['other_objects']
    assert other == [{'hand_index': 1, 'handedness': 'right', 'object_status': 'ok',
                      'object_mesh': {'vertices': 4, 'faces': 4}}]


def test_rerun_refuses_existing_output_and_overwrite_replaces_it(tmp_path):
    images = [np.full((SIZE[1], SIZE[0], 3), 50, np.uint8)] * 2
    write_input_bag(tmp_path / 'in', 'sqlite3', 'raw', images)
    config = BagProcessConfig(str(tmp_path / 'in'), str(tmp_path / 'out'),
                              export_dir=str(tmp_path / 'files'))
    assert process_bag(config, _NoHands()).status == 'complete'
    before = (tmp_path / 'out' / 'metadata.yaml').read_text()
    with pytest.raises(FileExistsError, match='--overwrite'):
        process_bag(config, _NoHands())
    assert (tmp_path / 'out' / 'metadata.yaml').read_text() == before
    replace = BagProcessConfig(**{**config.__dict__, 'overwrite': True})
    assert process_bag(replace, _NoHands()).frames == 2
    assert len(read_bag(tmp_path / 'out')[f'{NODE}/hand_mesh']) == 2  # one run, not two
    assert sorted(p.name for p in (tmp_path / 'files').iterdir()) == [
        '000000', '000001', 'run.json', 'summary.json']
    (tmp_path / 'mine').mkdir()
    (tmp_path / 'mine' / 'thesis.tex').write_text('precious')
    with pytest.raises(FileExistsError, match='not deleting'):
        process_bag(BagProcessConfig(str(tmp_path / 'in'), str(tmp_path / 'mine'),
                                     overwrite=True), _NoHands())
    assert (tmp_path / 'mine' / 'thesis.tex').read_text() == 'precious'
    with pytest.raises(FileExistsError, match='no run.json'):  # both checked before deleting
        process_bag(BagProcessConfig(**{**replace.__dict__, 'export_dir': str(tmp_path / 'mine')}),
                    _NoHands())
    assert (tmp_path / 'out' / 'metadata.yaml').is_file()
    with pytest.raises(ValueError, match='overwrite the input'):
        process_bag(BagProcessConfig(str(tmp_path / 'in'), str(tmp_path / 'in'),
                                     overwrite=True), _NoHands())


def test_topic_choice_errors_name_the_candidates(tmp_path):
    write_input_bag(tmp_path / 'in', 'mcap', 'raw', [np.zeros((SIZE[1], SIZE[0], 3), np.uint8)])
    with pytest.raises(ValueError, match=f'image topics: {IMAGE_TOPIC}'):
        process_bag(BagProcessConfig(str(tmp_path / 'in'), str(tmp_path / 'out'),
                                     image_topic='/nope'), _NoHands())
    with pytest.raises(ValueError, match='not an Image'):
        process_bag(BagProcessConfig(str(tmp_path / 'in'), str(tmp_path / 'out'),
                                     image_topic='/notes'), _NoHands())
    assert not (tmp_path / 'out').exists()



class _Recording(_NoHands):
    """_NoHands that records the intrinsics of every frame."""

    def __init__(self):
        self.intrinsics = []

    def __call__(self, image_rgb, intrinsics):
        self.intrinsics.append(intrinsics)
        return super().__call__(image_rgb, intrinsics)

    def close(self):
        pass


def test_reconstruct_bag_and_node_give_the_same_intrinsics_for_the_same_flags(
        tmp_path, context, monkeypatch):
    """--fx 615 alone (fx:=615.0 for the node): fx = fy = 615, centred, in all three."""
    import ihoi_core.cli
    import ihoi_ros.cli
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from ihoi_ros.node import IhoiNode
    rgb = np.full((SIZE[1], SIZE[0], 3), 90, np.uint8)
    seen = {}
    for tool in ('reconstruct', 'bag'):
        recording = seen[tool] = _Recording()
        monkeypatch.setattr(ihoi_core.cli if tool == 'reconstruct' else ihoi_ros.cli,
                            'build_pipeline', lambda args, recording=recording: recording)
    cv2.imwrite(str(tmp_path / 'frame.png'), rgb)
    assert ihoi_core.cli.main(['reconstruct', str(tmp_path / 'frame.png'), '-o',
                               str(tmp_path / 'out'), '--fx', '615']) == 0
    write_input_bag(tmp_path / 'in', 'mcap', 'raw', [rgb])
    assert ihoi_ros.cli.main(['bag', str(tmp_path / 'in'), '-o', str(tmp_path / 'out_bag'),
                              '--camera-info-topic', '', '--fx', '615']) == 0
    seen['node'] = _Recording()
    node = IhoiNode(pipeline=seen['node'], context=context, parameter_overrides=[
        Parameter('fx', value=615.0), Parameter('camera_info_topic', value='none'),
        Parameter('qos', value='reliable')])
    probe = rclpy.create_node('probe', context=context)
    publisher = probe.create_publisher(Image, 'image', 10)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(probe)
    try:
        deadline = time.monotonic() + 20.0
        while not publisher.get_subscription_count() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        publisher.publish(image_message(rgb, 'raw'))
        while not seen['node'].intrinsics and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.shutdown()
        node.destroy_node()
        probe.destroy_node()
    expected = CameraIntrinsics(615.0, 615.0, SIZE[0] / 2, SIZE[1] / 2, *SIZE)
    assert {tool: recording.intrinsics for tool, recording in seen.items()} == \
        {tool: [expected] for tool in seen}


def test_uncalibrated_camera_info_in_a_bag_falls_back_with_one_note(tmp_path):
    """K all zeros, then a good K, then NaN: no frame is bad; the NaN keeps the good one."""
    images = [np.full((SIZE[1], SIZE[0], 3), 90, np.uint8)] * 4
    nan_k = [math.nan] + CALIBRATED_K[1:]
    write_input_bag(tmp_path / 'in', 'sqlite3', 'raw', images,
                    info_ks=[[0.0] * 9, [0.0] * 9, CALIBRATED_K, nan_k])
    recording = _Recording()
    summary = process_bag(BagProcessConfig(str(tmp_path / 'in'), str(tmp_path / 'out'),
                                           fx=500.0), recording)
    assert summary.status == 'complete' and summary.frames == 4 and summary.bad_frames == 0
    assert [i.fx for i in recording.intrinsics] == [500.0, 500.0, 300.0, 300.0]
    notes = [note for note in summary.notes if 'CameraInfo ignored' in note]
    assert len(notes) == 2 and 'uncalibrated' in notes[0] and 'non-finite' in notes[1]


def test_play_publishes_with_recorded_timing_and_decompresses(tmp_path, context, hand_rgb):
    from rclpy.executors import SingleThreadedExecutor
    written = write_input_bag(tmp_path / 'in', 'mcap', 'png', [hand_rgb] * 3)
    node = rclpy.create_node('player', context=context)
    listener = rclpy.create_node('listener', context=context)
    received = {'compressed': [], 'image': []}
    subscriptions = [
        listener.create_subscription(CompressedImage, f'{IMAGE_TOPIC}/compressed',
                                     received['compressed'].append, 10, raw=True),
        listener.create_subscription(Image, IMAGE_TOPIC, received['image'].append, 10)]
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(listener)
    player = BagPlayer(node, tmp_path / 'in', rate=2.0, decompress=True)
    try:
        deadline = time.monotonic() + 10
        while not all(s.get_publisher_count() for s in subscriptions) \
                and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert sorted(player.wait_for_subscribers(0.2)) == [INFO_TOPIC, '/notes']
        start_s = time.monotonic()
        assert player.play_once() == 3 * 2 + 1  # images, camera infos, the note
        assert time.monotonic() - start_s >= 0.2 / 2.0 - 0.01  # 0.2 s recorded, at rate 2
        deadline = time.monotonic() + 10
        while len(received['image']) < 3 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
    finally:
        player.close()
        node.destroy_node()
        listener.destroy_node()
    assert [bytes(d) for d in received['compressed']] == [f['data'] for f in written]
    assert [(m.header.stamp.sec, m.header.stamp.nanosec) for m in received['image']] == \
        [f['stamp'] for f in written]
    decoded = np.frombuffer(bytes(received['image'][0].data), np.uint8).reshape(SIZE[1], SIZE[0],
                                                                                3)
    np.testing.assert_array_equal(decoded, hand_rgb)  # png: lossless
    assert received['image'][0].encoding == 'rgb8'


def test_demo_plays_to_the_live_node_and_records_everything(tmp_path, hand_rgb):
    frames = frames_with_hands(hand_rgb)[:2]
    write_input_bag(tmp_path / 'in', 'mcap', 'jpeg', [f for f, _ in frames])
    summary = run_demo(tmp_path / 'in', tmp_path / 'demo', domain_id=DOMAIN_ID)
    assert [r['hand'] for r in summary['frames']] == [True, False]
    assert all(r['answered'] for r in summary['frames'])
    sheet = cv2.imread(str(tmp_path / 'demo' / 'contact_sheet.png'))
    assert sheet is not None and sheet.shape[1] == 4 * 240
    out = read_bag(tmp_path / 'demo' / 'bag')
    assert stamps(out[f'{NODE}/hand_mesh'], Marker) == [(1000, 5000), (1001, 5001)]
    assert len(out[f'{NODE}/hand_joint_states']) == 1
    assert len(out[f'{IMAGE_TOPIC}/compressed']) == 2


@pytest.mark.skipif(not (DEV_IMAGES / 'ihoi_docs_demo_06.jpg').is_file(),
                    reason='no two-hand photo in ../shared/dev_images')
def test_demo_records_every_marker_of_a_two_hand_frame(tmp_path):
    image = read_image_rgb(str(DEV_IMAGES / 'ihoi_docs_demo_06.jpg'))
    write_input_bag(tmp_path / 'in', 'mcap', 'jpeg', [image])
    run_demo(tmp_path / 'in', tmp_path / 'demo', domain_id=DOMAIN_ID, checkpoint='none')
    out = read_bag(tmp_path / 'demo' / 'bag')
    markers = [deserialize_message(d, Marker) for _, d in out[f'{NODE}/hand_mesh']]
    assert sorted((m.id, m.action) for m in markers) == [(0, Marker.ADD), (1, Marker.ADD)]
    assert len(out[f'{NODE}/left/hand_joint_states']) == 1
    assert len(out[f'{NODE}/right/hand_joint_states']) == 1


def test_cdr_peeks_agree_with_rclpy():
    marker = Marker(ns='hand_odd_length', id=3, action=Marker.DELETE)
    marker.header.frame_id, marker.header.stamp.sec, marker.header.stamp.nanosec = 'cam', 7, 9
    data = serialize_message(marker)
    assert cdr_header_stamp(data) == (7, 9) and marker_action(data) == Marker.DELETE
    marker.action, marker.header.frame_id = Marker.ADD, 'a_longer_frame'
    assert marker_action(serialize_message(marker)) == Marker.ADD
    from visualization_msgs.msg import MarkerArray
    assert cdr_marker_array_stamp(serialize_message(MarkerArray(markers=[marker]))) == (7, 9)
    assert cdr_marker_array_stamp(serialize_message(MarkerArray())) is None


def test_compressed_image_conversion_and_its_errors():
    rgb = np.random.default_rng(1).integers(0, 256, (12, 16, 3), dtype=np.uint8)
    png = CompressedImage(**rgb_to_compressed_fields(rgb, 'png'))
    np.testing.assert_array_equal(compressed_image_to_rgb(png), rgb)
    smooth = np.repeat(np.linspace(0, 255, 16, dtype=np.uint8)[None, :, None], 12, 0).repeat(3, 2)
    jpeg = CompressedImage(**rgb_to_compressed_fields(smooth, 'jpeg', quality=95))
    assert np.abs(compressed_image_to_rgb(jpeg).astype(int) - smooth).max() < 12
    bad = {'depth': CompressedImage(format='16UC1; compressedDepth png', data=png.data),
           'unknown': CompressedImage(format='webp', data=png.data),
           'not a jpeg': CompressedImage(format='jpeg', data=png.data),
           'cut short': CompressedImage(format='jpeg', data=bytes(jpeg.data)[:30]),
           'empty': CompressedImage(format='png', data=b'')}
    for name, message in bad.items():
        with pytest.raises(InputError):
            compressed_image_to_rgb(message)
    with pytest.raises(InputError, match='too large'):
        compressed_image_to_rgb(png, max_pixels=100)
