"""Hostile input and careless use: nothing foreign deleted, no crash, no log flood, damage named.

- `ihoi bag --overwrite` replaces its own output and refuses (and leaves untouched) a folder
  holding anything else;
- images claiming a huge size are refused from their header, before decoding, in
  `ihoi reconstruct`, `ihoi bag` and `ihoi play --decompress`;
- warnings stay few and short whatever the input's strings;
- a damaged MCAP header is named as such, and MCAP chunks carry checksums that find byte flips.
"""
import shutil
import struct
import zlib
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import rclpy
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import Reader, Writer
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import String
from test_bag import IMAGE_TOPIC, SIZE, START_NS, _NoHands, read_bag, write_input_bag
from test_node import FakePipeline, make_node

from ihoi_core.image_io import decode_image_rgb, encoded_size, read_image_rgb
from ihoi_core.types import InputError
from ihoi_ros.bag_io import BagError, BagReader, BagWriter, jazzy_typestore
from ihoi_ros.bag_play import BagPlayer
from ihoi_ros.bag_process import BagProcessConfig, process_bag
from ihoi_ros.compressed_image import compressed_image_to_rgb, rgb_to_compressed_fields
from ihoi_ros.image_conversion import image_to_rgb
from ihoi_ros.worker import ThrottledWarnings

REPO = Path(__file__).resolve().parents[2]
SAMPLE_IMAGE = REPO / 'ihoi_core' / 'assets' / 'sample_hand.png'


def png_claiming(width: int, height: int) -> bytes:
    """A small PNG whose IHDR claims width x height RGB pixels (its data holds a few rows)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack('>I', len(data)) + kind + data
                + struct.pack('>I', zlib.crc32(kind + data)))
    rows = zlib.compress(b'\x00' * (1 + 3 * min(width, 1000)) * 4, 9)
    return (b'\x89PNG\r\n\x1a\n' + chunk(b'IHDR', struct.pack('>IIBBBBB', width, height, 8, 2,
                                                              0, 0, 0))
            + chunk(b'IDAT', rows) + chunk(b'IEND', b''))


def jpeg_claiming(width: int, height: int) -> bytes:
    """A real 16x16 JPEG with its frame header (SOF0) edited to claim width x height."""
    ok, encoded = cv2.imencode('.jpg', np.full((16, 16, 3), 90, np.uint8))
    data = bytearray(encoded.tobytes())
    sof = data.index(b'\xff\xc0')
    data[sof + 5:sof + 9] = struct.pack('>HH', height, width)
    return bytes(data)


def tree(root: Path) -> dict[str, bytes | None]:
    """Every path under `root` -> its bytes (None for a folder): to see that nothing changed."""
    return {str(p.relative_to(root)): (None if p.is_dir() else p.read_bytes())
            for p in sorted(root.rglob('*'))}


# --- ihoi bag --overwrite ---------------------------------------------------------------------

@pytest.fixture
def our_run(tmp_path):
    """An input bag and one finished `ihoi bag` run of it (output bag and export folder)."""
    write_input_bag(tmp_path / 'in', 'sqlite3', 'raw',
                    [np.full((SIZE[1], SIZE[0], 3), 50, np.uint8)] * 2)
    config = BagProcessConfig(str(tmp_path / 'in'), str(tmp_path / 'out'),
                              export_dir=str(tmp_path / 'files'), overwrite=True)
    assert process_bag(config, _NoHands()).status == 'complete'
    return config


def test_overwrite_replaces_our_own_output(tmp_path, our_run):
    (tmp_path / 'out' / 'metadata.yaml').write_text(
        (tmp_path / 'out' / 'metadata.yaml').read_text().replace('ihoi.frames: \'2\'',
                                                                 'ihoi.frames: \'7\''))
    assert process_bag(our_run, _NoHands()).frames == 2
    assert "ihoi.frames: '2'" in (tmp_path / 'out' / 'metadata.yaml').read_text()
    assert len(read_bag(tmp_path / 'out')['/ihoi_node/hand_mesh']) == 2  # one run, not two
    assert sorted(p.name for p in (tmp_path / 'files').iterdir()) == [
        '000000', '000001', 'run.json', 'summary.json']


def _foreign_bag(path: Path) -> None:
    """A rosbag2 folder written by someone else (rosbags, no ihoi marker)."""
    with Writer(path, version=9) as writer:
        connection = writer.add_connection('/chatter', 'std_msgs/msg/String',
                                           typestore=jazzy_typestore())
        writer.write(connection, START_NS, serialize_message(String(data='precious')))


def _our_bag_plus(path: Path, what: str) -> None:
    if what == 'subfolder':
        (path / 'keep').mkdir()
        (path / 'keep' / 'notes.txt').write_text('precious')
    else:
        (path / 'notes.txt').write_text('precious')


@pytest.mark.parametrize('case', ['foreign bag', 'config yaml', 'yaml as metadata',
                                  'our bag + subfolder', 'our bag + file',
                                  'our export + file', 'our export + subfolder in a frame',
                                  'foreign run.json'])
def test_overwrite_refuses_what_is_not_only_ours_and_deletes_nothing(tmp_path, our_run, case):
    target = tmp_path / 'target'
    is_export = 'export' in case or 'run.json' in case
    if case == 'foreign bag':
        _foreign_bag(target)
    elif case == 'config yaml':
        target.mkdir()
        shutil.copy(REPO / 'config' / 'ihoi.yaml', target / 'ihoi.yaml')
    elif case == 'yaml as metadata':
        target.mkdir()
        shutil.copy(REPO / 'config' / 'ihoi.yaml', target / 'metadata.yaml')
    elif case.startswith('our bag'):
        shutil.copytree(tmp_path / 'out', target)
        _our_bag_plus(target, case.split()[-1])
    else:
        shutil.copytree(tmp_path / 'files', target)
        if case == 'our export + file':
            (target / 'notes.txt').write_text('precious')
        elif case == 'foreign run.json':
            (target / 'run.json').write_text('{"tool": "something else"}')
        else:
            (target / '000001' / 'keep').mkdir()
    before = tree(target)
    changes = {'export_dir': str(target)} if is_export else {'output': str(target),
                                                              'export_dir': ''}
    config = BagProcessConfig(**{**our_run.__dict__, **changes})
    with pytest.raises(FileExistsError, match='not deleting it') as refusal:
        process_bag(config, _NoHands())
    assert str(target) in str(refusal.value)
    assert tree(target) == before
    assert (tmp_path / 'out' / 'metadata.yaml').is_file()  # checked before deleting anything


def test_overwrite_never_follows_names_out_of_the_folder(tmp_path, our_run):
    victim = tmp_path / 'victim.db3'
    victim.write_text('precious')
    metadata = tmp_path / 'out' / 'metadata.yaml'
    metadata.write_text(metadata.read_text().replace('- out.db3', '- ../victim.db3'))
    before = tree(tmp_path / 'out')
    with pytest.raises(FileExistsError, match='not deleting it'):
        process_bag(our_run, _NoHands())
    assert victim.read_text() == 'precious' and tree(tmp_path / 'out') == before


# --- images that claim a huge size ------------------------------------------------------------

@pytest.mark.parametrize('data,claimed', [(png_claiming(100000, 100000), '100000x100000'),
                                          (png_claiming(20000, 20000), '20000x20000'),
                                          (jpeg_claiming(65000, 65000), '65000x65000')],
                         ids=['png 100000', 'png 20000', 'jpeg 65000'])
def test_a_bomb_is_refused_from_its_header_before_decoding(monkeypatch, data, claimed):
    def no_decoding(*args):
        raise AssertionError('cv2.imdecode called on a bomb')
    monkeypatch.setattr(cv2, 'imdecode', no_decoding)
    with pytest.raises(InputError, match=f'too large: {claimed}') as refusal:
        decode_image_rgb(data)
    assert refusal.value.kind == 'image too large'
    message = SimpleNamespace(format='png' if data.startswith(b'\x89PNG') else 'jpeg', data=data)
    with pytest.raises(InputError, match=f'too large: {claimed}'):
        compressed_image_to_rgb(message)


def test_header_sizes_agree_with_the_decoder():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (37, 53, 3), np.uint8)
    for ext, params in (('.png', []), ('.jpg', []), ('.jpg', [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])):
        ok, encoded = cv2.imencode(ext, image, params)
        assert encoded_size(encoded.tobytes())[1:] == (53, 37)
        assert decode_image_rgb(encoded).shape == (37, 53, 3)
    assert encoded_size(b'BM' + bytes(60)) is None  # another format: decoded, then checked
    with pytest.raises(InputError, match='damaged PNG header'):
        decode_image_rgb(b'\x89PNG\r\n\x1a\n' + bytes(30))
    with pytest.raises(InputError, match='damaged JPEG header'):
        decode_image_rgb(b'\xff\xd8\xff\xe0' + bytes(30))


def test_reconstruct_skips_the_bomb_and_processes_the_good_image(tmp_path, capsys):
    from ihoi_core.cli import main
    bomb = tmp_path / 'BOMB.png'
    bomb.write_bytes(png_claiming(100000, 100000))
    assert main(['reconstruct', str(bomb), str(SAMPLE_IMAGE), '-o', str(tmp_path / 'out'),
                 '--checkpoint', 'none']) == 0
    printed = capsys.readouterr()
    assert 'BOMB.png: skipped' in printed.err and 'too large: 100000x100000' in printed.err
    assert (tmp_path / 'out' / SAMPLE_IMAGE.stem / 'result.json').is_file()
    assert not (tmp_path / 'out' / 'BOMB').exists()
    with pytest.raises(InputError, match='too large'):
        read_image_rgb(str(bomb))


def _compressed_bag_with_a_bomb(path: Path) -> None:
    writer = BagWriter(path, 'mcap')
    topic = f'{IMAGE_TOPIC}/compressed'
    writer.add_topic(topic, 'sensor_msgs/msg/CompressedImage')
    good = rgb_to_compressed_fields(np.full((SIZE[1], SIZE[0], 3), 90, np.uint8), 'jpeg')
    for index, fields in enumerate([good, {'format': 'png', 'data': png_claiming(100000, 100000)},
                                    good]):
        message = CompressedImage(**fields)
        message.header.stamp.sec = 100 + index
        writer.write(topic, START_NS + index * 10**8, serialize_message(message))
    writer.close()


def test_bag_skips_a_bomb_with_skip_bad_frames_and_stops_on_it_without(tmp_path):
    _compressed_bag_with_a_bomb(tmp_path / 'in')
    summary = process_bag(BagProcessConfig(str(tmp_path / 'in'), str(tmp_path / 'out'),
                                           skip_bad_frames=True), _NoHands())
    assert (summary.status, summary.frames, summary.bad_frames) == ('complete', 3, 1)
    assert any('too large: 100000x100000' in note for note in summary.notes)
    stopped = process_bag(BagProcessConfig(str(tmp_path / 'in'), str(tmp_path / 'out2')),
                          _NoHands())
    assert stopped.status == 'partial' and 'too large' in stopped.error
    assert stopped.frames == 1


def test_play_decompress_warns_about_a_bomb_and_goes_on(tmp_path, context):  # noqa: F811
    _compressed_bag_with_a_bomb(tmp_path / 'in')
    node = rclpy.create_node('player', context=context)
    warnings = []
    node.get_logger = lambda: SimpleNamespace(warning=warnings.append)
    player = BagPlayer(node, tmp_path / 'in', rate=100.0, decompress=True)
    try:
        assert player.play_once() == 3
    finally:
        player.close()
        node.destroy_node()
    assert len(warnings) == 1 and 'not decompressed' in warnings[0] and 'too large' in \
        warnings[0]


# --- warnings: at most one per problem kind per period, short ---------------------------------

def _bad_encoding_frames(count: int, length: int = 100_000):
    rng = np.random.default_rng(0)
    for index in range(count):
        encoding = f'{index}-' + ''.join(rng.choice(list('abcdefgh'), 16)) + 'x' * length
        yield SimpleNamespace(height=2, width=2, step=6, encoding=encoding, is_bigendian=0,
                              data=bytes(12))


def test_600_frames_with_different_100kb_encodings_give_a_handful_of_short_warnings():
    now = [0.0]
    warnings = ThrottledWarnings(period_s=5.0, clock=lambda: now[0])
    logged = []
    for frame in _bad_encoding_frames(600):  # 20 s at 30 Hz
        now[0] += 1 / 30
        try:
            image_to_rgb(frame)
        except InputError as error:
            text = warnings.filter(f'frame skipped: {error}', error.kind)
            if text is not None:
                logged.append(text)
    assert 3 <= len(logged) <= 5  # one per 5 s
    assert all(len(text) < 400 for text in logged)
    assert 'similar since the last warning' in logged[-1]


def test_the_node_logs_one_short_warning_for_600_different_bad_encodings(context):  # noqa: F811
    node = make_node(context, FakePipeline())
    logged = []
    node.get_logger = lambda: SimpleNamespace(warning=logged.append, info=logged.append,
                                              debug=logged.append)
    try:
        for frame in _bad_encoding_frames(600):
            message = Image(height=frame.height, width=frame.width, step=frame.step,
                            encoding=frame.encoding, data=frame.data)
            node._process(message, 0.0)
    finally:
        node.destroy_node()
    assert 1 <= len(logged) <= 2  # the run takes well under 10 s
    assert sum(len(text) for text in logged) < 1000
    assert node.stats.totals['bad'] == 600


def test_throttle_has_a_total_budget_when_the_kinds_vary():
    now = [0.0]
    warnings = ThrottledWarnings(period_s=5.0, clock=lambda: now[0], max_per_period=10)
    let_through = [warnings.filter(f'problem {i}', f'kind {i}') for i in range(1000)]
    assert sum(text is not None for text in let_through) == 10
    now[0] = 5.0
    assert warnings.filter('problem 0 again', 'kind 0') is not None


# --- damaged MCAP bags ------------------------------------------------------------------------

@pytest.fixture
def mcap_bag(tmp_path):
    write_input_bag(tmp_path / 'in', 'mcap', 'raw',
                    [np.full((SIZE[1], SIZE[0], 3), 10 * i, np.uint8) for i in range(3)])
    return tmp_path / 'in' / 'in.mcap'


@pytest.mark.parametrize('offset,damage,expected', [
    (8, b'\xde\xad\xbe\xef' * 4, 'MCAP header record at byte 8 is damaged'),
    (12, b'\xff\xff\xff\xff', 'inside a header record at byte 8'),
    (0, bytes(8), 'damaged at byte 0')])
def test_a_damaged_mcap_header_is_named_not_an_empty_topic_list(tmp_path, mcap_bag, offset,
                                                                damage, expected):
    data = bytearray(mcap_bag.read_bytes())
    data[offset:offset + len(damage)] = damage
    mcap_bag.write_bytes(bytes(data))
    with pytest.raises(BagError, match=expected) as error:
        process_bag(BagProcessConfig(str(tmp_path / 'in'), str(tmp_path / 'out')), _NoHands())
    assert str(mcap_bag) in str(error.value) and 'not in the bag' not in str(error.value)
    assert not (tmp_path / 'out').exists()


def test_mcap_chunks_carry_checksums_that_find_a_flipped_byte(tmp_path, mcap_bag):
    data = bytearray(mcap_bag.read_bytes())
    chunk = data.index(b'\x06', 8)  # the first record after the header is a chunk
    assert struct.unpack_from('<I', data, chunk + 9 + 24)[0] != 0
    with Reader(tmp_path / 'in') as reader:  # rosbags checks the checksum and agrees
        assert sum(1 for _ in reader.messages()) == 7
    data[len(data) // 3] ^= 0x01  # inside an image's pixels
    mcap_bag.write_bytes(bytes(data))
    with BagReader(tmp_path / 'in') as reader, pytest.raises(BagError, match='checksum'):
        list(reader.messages())


# --- the soak command -------------------------------------------------------------------------

def test_soak_reports_every_figure_for_a_mixed_stream(tmp_path, capsys):
    import json

    from ihoi_ros.soak import main
    out = tmp_path / 'soak.json'
    assert main(['--minutes', '0.15', '--checkpoint', 'none', '--json', str(out)]) == 0
    figures = json.loads(out.read_text())
    assert figures['frames_published'] == figures['frames_received'] > 0
    assert figures['frames_lost'] == 0 and figures['frames_failed'] == 0
    assert 0 < figures['frames_published_invalid'] < figures['frames_published']
    assert figures['frames_processed'] > 0 and figures['processed_hz'] > 0
    assert figures['frames_bad'] > 0 and 0 < figures['warnings'] == sum(
        figures['warnings_per_minute'])
    assert figures['warning_chars_max'] < 500
    assert figures['rss_mb_first'] > 0 and figures['rss_mb_last'] > 0
    assert figures['worker_joined'] and figures['shutdown_s'] >= 0
    assert {'frames_dropped', 'rss_growth_percent', 'latency_first', 'latency_last'} <= \
        set(figures)
