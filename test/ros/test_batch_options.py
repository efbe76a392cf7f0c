"""`ihoi batch`: chunks of a long bag give what one task gives; `ihoi bag`'s depth and video
options reach the workers (depth_status, depth_used and track_id in the table).

The stand-in pipeline is test_batch's (a frame whose first pixel is v has v // 100 hands), and
it leaves one file per frame it ran in `calls`, so a test sees which frames a rerun redid.
"""
import io
import json
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rclpy.serialization import serialize_message
from sensor_msgs.msg import Image

from test_bag import IMAGE_TOPIC, SIZE, read_bag, write_input_bag
from test_batch import FACES, CountedHands, frames, ray_env, read_rows  # noqa: F401 (a fixture)
from ihoi_core.types import HandObject, ObjectMesh
from ihoi_core.video import VideoConfig
from ihoi_ros.bag_io import BagWriter
from ihoi_ros.batch import BatchConfig, bag_name, batch_config, run_batch
from ihoi_ros.cli import full_parser

DEPTH_TOPIC = '/cam/aligned_depth_to_color/image_raw'
# hands (and objects) per frame 1, 0, 2 | 1, 0, 2 | 1: each chunk of 3 starts after a frame
# with 2 objects, so its first frame must DELETE the Marker 1, as in a whole-bag run
VALUES = [150, 0, 250, 120, 20, 251, 151]
POISON = 20  # the value the poisoned stand-in fails on (frame 4, in chunk 1)


class LoggedHands(CountedHands):
    """CountedHands with an object for every hand, which logs each frame's value, may fail on
    one, and reports its depth."""

    def __init__(self, calls: str, poison_file: str):
        super().__init__()
        self.calls, self.poison_file = Path(calls), Path(poison_file) if poison_file else None

    def __call__(self, image_rgb, intrinsics, depth=None):
        v = int(image_rgb[0, 0, 0])
        (self.calls / f'{v}-{uuid.uuid4().hex}').touch()
        if v == POISON and self.poison_file is not None and self.poison_file.exists():
            raise RuntimeError('poisoned frame')
        result = super().__call__(image_rgb, intrinsics)
        result.objects = [HandObject(hand, ObjectMesh(hand.c_mesh_vertices + 0.01, FACES), 'ok')
                          for hand in result.hands]
        if depth is not None:  # the depth the worker paired and scaled, at the first pixel
            result.depth_status = f'{float(depth.depth_m[0, 0]):.3f}'
            for hand in result.hands:
                hand.depth_used = True
        return result


@dataclass(frozen=True)
class LoggedHandsFactory:
    calls: str
    poison_file: str = ''
    tracks: bool = False

    def __call__(self):
        return LoggedHands(self.calls, self.poison_file)

    def video_config(self):
        return VideoConfig(tracks=self.tracks)


def called_values(calls: Path) -> list[int]:
    values = sorted(int(path.name.split('-')[0]) for path in calls.iterdir())
    for path in calls.iterdir():
        path.unlink()
    return values


def without_chunk(rows: list[dict]) -> list[dict]:
    return [{key: value for key, value in row.items() if key != 'chunk'} for row in rows]


def read_messages(path: Path) -> dict[str, list]:
    """topic -> [(bag time, message)], deserialized: CDR's padding bytes are not content."""
    from rclpy.serialization import deserialize_message
    from rosbags.rosbag2 import Reader

    from ihoi_ros.bag_play import message_class
    messages = {}
    with Reader(path) as reader:
        for connection, bag_ns, data in reader.messages():
            message = deserialize_message(bytes(data), message_class(connection.msgtype))
            messages.setdefault(connection.topic, []).append((bag_ns, message))
    return messages


def frame_files(folder: Path) -> dict[str, bytes]:
    """Every per-frame file of an export folder, by its path in the folder."""
    return {str(path.relative_to(folder)): path.read_bytes()
            for path in sorted(folder.glob('[0-9]*/*'))}


def test_a_chunked_bag_gives_what_one_task_gives_and_resumes_per_chunk(tmp_path, ray_env):
    bag = tmp_path / 'in' / 'long'
    write_input_bag(bag, 'sqlite3', 'raw', frames(VALUES))
    name = bag_name(bag)
    calls = tmp_path / 'calls'
    calls.mkdir()
    whole = tmp_path / 'whole'
    result = run_batch(BatchConfig(inputs=(str(bag),), output=str(whole), workers=2),
                       LoggedHandsFactory(str(calls)), stream=io.StringIO())
    assert result.exit_code == 0
    assert called_values(calls) == sorted(VALUES)

    # chunks of 3 frames; the one with frame 4 fails: the others are kept, the bag fails
    poison = tmp_path / 'poison'
    poison.touch()
    chunked = tmp_path / 'chunked'
    config = BatchConfig(inputs=(str(bag),), output=str(chunked), workers=2, chunk_frames=3)
    factory = LoggedHandsFactory(str(calls), str(poison))
    result = run_batch(config, factory, stream=io.StringIO())
    assert [record['status'] for record in result.records] == ['failed']
    assert result.records[0]['error'].startswith('chunk 1: RuntimeError: poisoned frame')
    chunks = chunked / 'bags' / name / 'chunks'
    assert [json.loads((chunks / f'{chunk:04d}' / 'done.json').read_text())['status']
            for chunk in range(3)] == ['complete', 'failed', 'complete']
    # chunk 0: frames 0-2; chunk 1: 2 (its lead-in), 3 and 4 (failed); chunk 2: 5 (lead-in), 6
    assert called_values(calls) == sorted(VALUES[:5] + [VALUES[2], VALUES[5], VALUES[6]])

    # the rerun redoes chunk 1 only (with its lead-in frame), then joins the three
    poison.unlink()
    result = run_batch(config, factory, stream=io.StringIO())
    assert result.exit_code == 0
    assert called_values(calls) == sorted([VALUES[2], *VALUES[3:6]])
    assert not chunks.exists()

    one, split = whole / 'bags' / name, chunked / 'bags' / name
    rows = read_rows(split / 'frames.parquet')
    assert without_chunk(rows) == without_chunk(read_rows(one / 'frames.parquet'))
    assert [row['chunk'] for row in rows] == [row['frame'] // 3 for row in rows]
    assert len(rows) == sum(max(v // 100, 1) for v in VALUES)
    assert all(row['track_id'] is None for row in rows)  # tracks off
    assert without_chunk(read_rows(chunked / 'frames.parquet')) == without_chunk(
        read_rows(whole / 'frames.parquet'))
    # the output bag, message for message (the Marker DELETEs at the chunk borders included)
    assert read_messages(split / 'bag') == read_messages(one / 'bag')
    assert frame_files(split / 'frames') == frame_files(one / 'frames')
    assert len(frame_files(one / 'frames')) > 2 * len(VALUES)
    keys = ('status', 'frames', 'frames_total', 'with_hand', 'with_object', 'bad_frames',
            'messages_copied')
    summaries = [json.loads((folder / 'frames' / 'summary.json').read_text())
                 for folder in (split, one)]
    assert [{key: summary[key] for key in keys} for summary in summaries] == [
        {key: summaries[1][key] for key in keys}] * 2
    records = [json.loads((folder / 'done.json').read_text()) for folder in (split, one)]
    keys = ('status', 'frames', 'frames_total', 'with_hand', 'with_object', 'rows')
    assert {key: records[0][key] for key in keys} == {key: records[1][key] for key in keys}
    assert records[0]['chunks'] == 3 and records[0]['frames'] == len(VALUES)


def write_depth_bag(path: Path, tmp_path: Path) -> None:
    """Frames 150, 250, 120, 0; depth (16UC1) 100, 200, none, 400 units, the last 30 ms off."""
    stamps = write_input_bag(tmp_path / 'rgb', 'sqlite3', 'raw', frames([150, 250, 120, 0]))
    source = read_bag(tmp_path / 'rgb')
    writer = BagWriter(path, 'sqlite3')
    writer.add_topic(IMAGE_TOPIC, 'sensor_msgs/msg/Image')
    writer.add_topic(DEPTH_TOPIC, 'sensor_msgs/msg/Image')
    for index, (bag_ns, data) in enumerate(source[IMAGE_TOPIC]):
        if index != 2:
            depth = Image(height=SIZE[1], width=SIZE[0], encoding='16UC1', step=SIZE[0] * 2,
                          data=np.full((SIZE[1], SIZE[0]), 100 * (index + 1),
                                       np.uint16).tobytes())
            sec, nanosec = stamps[index]['stamp']
            depth.header.stamp.sec, depth.header.stamp.nanosec = sec, nanosec + (
                30_000_000 if index == 3 else 0)
            writer.write(DEPTH_TOPIC, bag_ns - 10, serialize_message(depth))
        writer.write(IMAGE_TOPIC, bag_ns, data)
    writer.close()


def test_depth_and_track_options_reach_the_workers(tmp_path, ray_env):
    bag = tmp_path / 'in' / 'rgbd'
    write_depth_bag(bag, tmp_path)
    calls = tmp_path / 'calls'
    calls.mkdir()
    output = tmp_path / 'out'
    result = run_batch(BatchConfig(inputs=(str(bag),), output=str(output), workers=2,
                                   depth_topic=DEPTH_TOPIC, depth_scale=0.002,
                                   depth_tolerance_s=0.05),
                       LoggedHandsFactory(str(calls), tracks=True), stream=io.StringIO())
    assert [record['status'] for record in result.records] == ['complete']
    assert '1 frames ran RGB-only: depth stale' in result.records[0]['notes']
    rows = read_rows(output / 'frames.parquet')
    assert [(row['frame'], row['hand_index'], row['depth_status'], row['depth_used'])
            for row in rows] == [
        (0, 0, '0.200', True), (1, 0, '0.400', True), (1, 1, '0.400', True),
        (2, 0, 'none', False), (3, -1, '0.800', None)]
    hands = [row for row in rows if row['hand_index'] >= 0]
    assert hands[0]['track_id'] == 0
    assert all(isinstance(row['track_id'], int) for row in hands)
    assert rows[1]['track_id'] != rows[2]['track_id']  # two hands, two tracks
    assert rows[-1]['track_id'] is None  # no hand


def test_the_command_line_passes_the_bag_depth_chunk_and_video_options(tmp_path):
    from ihoi_core.cli import pipeline_settings
    args = full_parser().parse_args([
        'batch', 'in', '-o', 'out', '--depth-topic', DEPTH_TOPIC, '--depth-scale', '0.002',
        '--depth-tolerance-s', '0.05', '--chunk-frames', '300', '--chunk-lead-in', '5',
        '--no-tracks', '--smoothing-beta', '0.5', '--image-topic', IMAGE_TOPIC])
    config = batch_config(args)
    assert (config.depth_topic, config.depth_scale, config.depth_tolerance_s) == (
        DEPTH_TOPIC, 0.002, 0.05)
    assert (config.chunk_frames, config.chunk_lead_in, config.image_topic) == (
        300, 5, IMAGE_TOPIC)
    settings = pipeline_settings(args)
    assert (settings.tracks, settings.smoothing_beta) == (False, 0.5)
    assert not settings.video_config().tracks


def test_a_worker_keeps_its_pipeline_with_fusion_and_rebuilds_it_only_for_mediapipe_tracking():
    from ihoi_core.settings import PipelineSettings
    from ihoi_ros.batch import PipelineFactory
    assert PipelineFactory(PipelineSettings(fuse_object=True)).reusable
    assert PipelineFactory(PipelineSettings()).reusable
    assert not PipelineFactory(PipelineSettings(tracking=True)).reusable
