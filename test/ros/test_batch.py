"""`ihoi batch` on a local Ray with 2 workers: every row of the tables, failures, resume.

The pipeline is a stand-in (the tests are about the batch, not the model): a frame whose first
pixel is v has v // 100 hands with values derived from v and the hand index. Ray's workers import
this module by name, so test/ros goes on their PYTHONPATH. Every Ray process of a test carries a
marker in its environment, by which the test checks that none is left afterwards.
"""
import io
import json
import os
import signal
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import trimesh

from test_bag import SIZE, START_NS, _truncate, write_input_bag
from ros_testing import read_both_ways
from ihoi_core.table import COLUMNS, JOINTS, KEYPOINTS, NO_HAND, NOT_CHOSEN
from ihoi_core.types import CameraIntrinsics, HandObject, HandResult, ObjectMesh, PipelineResult
from ihoi_ros.bag_io import BagWriter
from ihoi_ros.batch import (BatchConfig, BatchInputError, bag_name, find_bags, run_batch)

REPO = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
FACES = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], np.int32)
MARKER_VARIABLE = 'IHOI_BATCH_TEST_MARKER'


def hand_values(v: int, k: int) -> dict:
    """What the stand-in gives hand k of a frame with first pixel v."""
    return {'articulation': np.full((15, 3), v / 1000 + k / 100, np.float32),
            'c_T_w': np.diag([1.0, 1.0, 1.0, 1.0]) + np.eye(4, k=3) * (0.1 * k + 0.5),
            'c_keypoints': np.linspace([0, 0, 0.5], [0.1, 0.1, 0.6], KEYPOINTS) + [0.1 * k, 0, 0],
            'keypoints_2d': np.linspace([10, 10], [40, 40], KEYPOINTS) + 50 * k + v,
            'scale': 1.0 + v / 1000, 'side': 'right' if k == 0 else 'left'}


class CountedHands:
    """v // 100 hands; every hand but the second of two gets a tetrahedron object."""

    config = None

    def __init__(self, delay_s: float = 0.0):
        self.delay_s = delay_s

    def __call__(self, image_rgb, intrinsics):
        time.sleep(self.delay_s)
        h, w = image_rgb.shape[:2]
        v = int(image_rgb[0, 0, 0])
        result = PipelineResult(intrinsics or CameraIntrinsics.default_for(w, h),
                                timings_ms={'total': 0.0})
        for k in range(v // 100):
            values = hand_values(v, k)
            result.hands.append(HandResult(
                values['side'], 0.9, values['articulation'], values['scale'], values['c_T_w'],
                values['keypoints_2d'], values['c_keypoints'], 1.5,
                values['c_keypoints'][:4].astype(np.float32), FACES))
        chosen = result.hands[:1] if len(result.hands) == 2 else result.hands
        result.objects = [HandObject(hand, ObjectMesh(hand.c_mesh_vertices + 0.01, FACES), 'ok')
                          for hand in chosen]
        return result


@dataclass(frozen=True)
class CountedHandsFactory:
    """Builds CountedHands in a worker and leaves one file per build in `builds`."""

    builds: str
    delay_s: float = 0.0

    def __call__(self):
        (Path(self.builds) / f'{os.getpid()}-{uuid.uuid4().hex}').touch()
        return CountedHands(self.delay_s)


def frames(values) -> list[np.ndarray]:
    return [np.full((SIZE[1], SIZE[0], 3), v, np.uint8) for v in values]


def write_no_image_bag(path: Path) -> None:
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String
    writer = BagWriter(path, 'sqlite3')
    writer.add_topic('/notes', 'std_msgs/msg/String')
    writer.write('/notes', START_NS, serialize_message(String(data='no camera here')))
    writer.close()


@pytest.fixture
def ray_env(monkeypatch):
    """Workers import this module; every Ray process gets the marker; none may survive."""
    marker = uuid.uuid4().hex
    monkeypatch.setenv('PYTHONPATH', os.pathsep.join([str(REPO), str(HERE)]))
    monkeypatch.setenv(MARKER_VARIABLE, marker)
    yield marker
    deadline = time.monotonic() + 10.0  # a killed process may take a moment to be reaped
    while processes_with(marker) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert processes_with(marker) == [], 'Ray processes left running'


def processes_with(marker: str) -> list[int]:
    """Processes (other than this one) whose environment holds the marker."""
    found = []
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            if f'{MARKER_VARIABLE}={marker}'.encode() in (entry / 'environ').read_bytes():
                found.append(int(entry.name))
        except OSError:
            continue
    return found


def read_rows(path: Path) -> list[dict]:
    return pq.read_table(str(path)).to_pylist()


def test_three_bags_one_damaged_one_without_images_on_two_workers(tmp_path, ray_env):
    inputs = tmp_path / 'in'
    written = {'good': write_input_bag(inputs / 'good', 'sqlite3', 'raw', frames([0, 150, 250])),
               'mcap': write_input_bag(inputs / 'nested' / 'mcap', 'mcap', 'raw',
                                       frames([120, 20]))}
    damaged = write_input_bag(inputs / 'damaged', 'sqlite3', 'raw',
                              frames([10 * i for i in range(8)]))
    _truncate(inputs / 'damaged', 0.6)
    write_no_image_bag(inputs / 'no_image')
    builds = tmp_path / 'builds'
    builds.mkdir()
    output = tmp_path / 'out'
    result = run_batch(BatchConfig(inputs=(str(inputs),), output=str(output), workers=2),
                       CountedHandsFactory(str(builds)), stream=io.StringIO())

    names = {bag.name: bag_name(bag) for bag in find_bags([str(inputs)])}
    assert sorted(names) == ['damaged', 'good', 'mcap', 'no_image']
    records = {record['bag']: record for record in result.records}
    assert {name: records[names[name]]['status'] for name in names} == {
        'good': 'complete', 'mcap': 'complete', 'damaged': 'partial', 'no_image': 'failed'}
    assert result.exit_code == 1 and not result.interrupted
    failed = records[names['no_image']]['error']
    assert 'no Image or CompressedImage topic' in failed
    assert '/notes (std_msgs/msg/String)' in failed
    assert 'is damaged' in records[names['damaged']]['error']
    # the model was built once per worker process, not once per bag
    pids = {int(build.name.split('-')[0]) for build in builds.iterdir()}
    assert len(list(builds.iterdir())) == len(pids) <= 2
    assert pids >= {record['worker_pid'] for record in result.records}

    # every row of the good bags, against what the stand-in gave each frame
    for key, values in (('good', [0, 150, 250]), ('mcap', [120, 20])):
        name = names[key]
        rows = read_rows(output / 'bags' / name / 'frames.parquet')
        expected = [(frame, k) for frame, v in enumerate(values)
                    for k in (range(v // 100) if v >= 100 else [NO_HAND])]
        assert [(row['frame'], row['hand_index']) for row in rows] == expected
        assert records[name]['frames'] == len(values) and records[name]['rows'] == len(rows)
        for row in rows:
            frame, k = row['frame'], row['hand_index']
            stamp = written[key][frame]['stamp']
            assert set(row) == set(COLUMNS) and row['bag'] == name
            assert row['stamp_ns'] == stamp[0] * 10**9 + stamp[1]
            assert row['bag_time_ns'] == written[key][frame]['bag_ns']
            if k == NO_HAND:
                assert (row['chunk'], row['depth_status']) == (0, 'none')
                assert all(row[column] is None for column in COLUMNS
                           if column not in ('bag', 'chunk', 'frame', 'stamp_ns',
                                             'bag_time_ns', 'hand_index', 'depth_status'))
                continue
            hand = hand_values(values[frame], k)
            assert row['side'] == hand['side']
            assert len(row['joint_angles']) == JOINTS
            np.testing.assert_allclose(row['joint_angles'], hand['articulation'].reshape(-1),
                                       rtol=1e-6)
            np.testing.assert_allclose(row['c_T_w'], hand['c_T_w'].reshape(-1), rtol=1e-6)
            np.testing.assert_allclose(row['keypoints_3d'], hand['c_keypoints'].reshape(-1),
                                       rtol=1e-6)
            np.testing.assert_allclose(row['keypoints_2d'], hand['keypoints_2d'].reshape(-1),
                                       rtol=1e-6)
            assert row['scale'] == pytest.approx(hand['scale'])
            assert row['reprojection_error_px'] == pytest.approx(1.5)
            folder = f'bags/{name}/frames/{frame:06d}'
            if k == 1:  # the second of two hands got no object
                assert (row['object_status'], row['object_mesh'], row['hand_mesh']) == (
                    NOT_CHOSEN, None, None)
                continue
            assert row['object_status'] == 'ok'
            assert (row['object_mesh'], row['hand_mesh']) == (f'{folder}/object.ply',
                                                              f'{folder}/hand.ply')
            mesh = trimesh.load(output / row['object_mesh'], process=False)
            np.testing.assert_allclose(mesh.vertices, hand['c_keypoints'][:4] + 0.01, atol=1e-6)

    # the good bags' output bags: every topic with rosbags' strict reader and with rclpy
    for key, values in (('good', [0, 150, 250]), ('mcap', [120, 20])):
        messages = read_both_ways(output / 'bags' / names[key] / 'bag')
        assert len(messages['/ihoi_node/hand_joint_states']) == sum(v >= 100 for v in values)

    # the damaged bag: a no-hand row per frame before the damage, nothing lost
    kept = records[names['damaged']]['frames']
    assert 2 <= kept < 8
    rows = read_rows(output / 'bags' / names['damaged'] / 'frames.parquet')
    assert [(row['frame'], row['hand_index'], row['stamp_ns']) for row in rows] == [
        (i, NO_HAND, damaged[i]['stamp'][0] * 10**9 + damaged[i]['stamp'][1])
        for i in range(kept)]
    # the dataset table: the finished bags' rows in input order
    dataset = read_rows(output / 'frames.parquet')
    order = [names[key] for key in ('damaged', 'good', 'mcap')]  # sorted input paths
    assert [row['bag'] for row in dataset] == [
        name for name in order for _ in read_rows(output / 'bags' / name / 'frames.parquet')]
    assert result.rows == len(dataset) == 4 + 2 + kept


_INTERRUPTED_RUN = '''
import io, signal, sys
signal.signal(signal.SIGINT, signal.default_int_handler)  # Ctrl-C raises, whatever the parent
# process left SIGINT as (a background job starts its children with it ignored)
from test_batch import CountedHandsFactory
from ihoi_ros.batch import BatchConfig, run_batch
result = run_batch(BatchConfig(inputs=(sys.argv[1],), output=sys.argv[2], workers=2),
                   CountedHandsFactory(sys.argv[3], delay_s=0.3), stream=io.StringIO())
print('exit', result.exit_code, ','.join(r['status'] for r in result.records), flush=True)
'''


def test_ctrl_c_keeps_finished_bags_and_a_rerun_does_only_the_rest(tmp_path, ray_env):
    inputs = tmp_path / 'in'
    for index in range(5):
        write_input_bag(inputs / f'bag{index}', 'sqlite3', 'raw', frames([150] * 4))
    builds = tmp_path / 'builds'
    builds.mkdir()
    output = tmp_path / 'out'
    driver = subprocess.Popen([sys.executable, '-c', _INTERRUPTED_RUN, str(inputs), str(output),
                               str(builds)], cwd=REPO, stdout=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not list(output.glob('bags/*/done.json')) and time.monotonic() < deadline:
        time.sleep(0.1)
    driver.send_signal(signal.SIGINT)  # Ctrl-C, once the first bag is done
    out, _ = driver.communicate(timeout=120)
    assert out.startswith('exit 130 '), out
    finished = {path.parent.name for path in output.glob('bags/*/done.json')}
    assert 1 <= len(finished) < 5, out
    assert all(json.loads((output / 'bags' / name / 'done.json').read_text())['status']
               == 'complete' for name in finished)
    assert len(read_rows(output / 'frames.parquet')) == 4 * len(finished)

    before = {name: (output / 'bags' / name / 'done.json').read_text() for name in finished}
    for build in builds.iterdir():
        build.unlink()
    result = run_batch(BatchConfig(inputs=(str(inputs),), output=str(output), workers=2),
                       CountedHandsFactory(str(builds)), stream=io.StringIO())
    assert result.exit_code == 0 and result.skipped == len(finished)
    assert [record['status'] for record in result.records] == ['complete'] * 5
    # the finished bags were not redone: their done records are the first run's
    assert {name: (output / 'bags' / name / 'done.json').read_text()
            for name in finished} == before
    assert len(read_rows(output / 'frames.parquet')) == 4 * 5
    for name in {bag_name(bag) for bag in find_bags([str(inputs)])}:
        assert [row['frame'] for row in read_rows(output / 'bags' / name / 'frames.parquet')
                ] == [0, 1, 2, 3]

def test_bad_inputs_and_a_foreign_output_folder_are_refused_before_any_work(tmp_path, capsys):
    from ihoi_ros.cli import main
    assert main(['batch', str(tmp_path / 'missing'), '-o', str(tmp_path / 'out')]) == 2
    assert 'missing: no such file or folder' in capsys.readouterr().err
    (tmp_path / 'empty').mkdir()
    assert main(['batch', str(tmp_path / 'empty'), '-o', str(tmp_path / 'out')]) == 2
    assert 'holds no rosbag2' in capsys.readouterr().err.strip().splitlines()[-1]
    assert not (tmp_path / 'out').exists()
    write_input_bag(tmp_path / 'in', 'sqlite3', 'raw', frames([0]))
    foreign = tmp_path / 'foreign'
    foreign.mkdir()
    (foreign / 'notes.txt').write_text('mine')
    with pytest.raises(BatchInputError, match='is not an ihoi batch output'):
        run_batch(BatchConfig(inputs=(str(tmp_path / 'in'),), output=str(foreign)))
    assert [p.name for p in foreign.iterdir()] == ['notes.txt']
    write_input_bag(tmp_path / 'other_bag', 'sqlite3', 'raw', frames([0]))
    assert main(['batch', str(tmp_path / 'in'), '-o', str(tmp_path / 'other_bag')]) == 2
    assert 'not an ihoi batch output' in capsys.readouterr().err
    assert sorted(p.name for p in (tmp_path / 'other_bag').iterdir()) == [
        'metadata.yaml', 'other_bag.db3']


def test_the_docs_list_every_column_of_the_table():
    text = (REPO / 'docs' / 'batch.md').read_text()
    listed = [line.split('|')[1].strip().strip('`') for line in text.splitlines()
              if line.startswith('| `')]
    assert [name for name in listed if name in COLUMNS] == list(COLUMNS)
