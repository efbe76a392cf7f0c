"""`ihoi bag`: every frame of a recorded rosbag2 through the pipeline, into a new rosbag2.

Offline means complete: no frame is dropped (unlike the live node's latest-frame queue). The
output bag holds every input message unchanged plus what the live node would publish for each
image, on the same topics (`/<node_name>/hand_joint_states`, ...), built by the same functions
(image_conversion.py, result_messages.py), with headers copied from the image and the image's bag
time as the receive time. Messages are deserialized with rclpy.serialization (as the node
receives them) and written as CDR bytes with rosbags.

Failure handling. A message that cannot be read (truncated or damaged bag, bytes that do not
deserialize) stops the run with an error naming it; everything before it is already written and
the output bag is closed properly, so it opens and holds those frames (its metadata says
`ihoi.status: partial`). A frame that deserializes but cannot be used (unsupported encoding, an
undecodable jpeg) also stops the run, unless `skip_bad_frames`, which writes DELETE markers for it
and counts it. Re-running never resumes or appends: an existing output is refused unless
`overwrite`, which deletes it first, and only when it is this tool's output and nothing else
(`check_output`): the files it names, never a folder holding anything foreign.
"""
from __future__ import annotations

import json
import re
import statistics
import struct
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path

from ihoi_core.progress import progress_bar
from ihoi_core.types import CameraIntrinsics, InputError
from ihoi_ros.bag_io import STORAGES, BagError, BagMessage, BagReader, BagWriter, storage_of
from ihoi_ros.cdr import cdr_header_stamp
from ihoi_ros.depth_pairing import DepthPairer, stamp_ns
from ihoi_ros.interface import OUTPUT_TOPICS, camera_info_topic_for

IMAGE_TYPE = 'sensor_msgs/msg/Image'
COMPRESSED_TYPE = 'sensor_msgs/msg/CompressedImage'
CAMERA_INFO_TYPE = 'sensor_msgs/msg/CameraInfo'
MESH_FORMATS = ('ply', 'glb')
RUN_MARKER = 'run.json'  # written first into an export folder: marks it as this tool's
BAG_MARKER = ('ihoi.tool', 'ihoi bag')  # in an output bag's metadata.yaml custom_data
_SQLITE_COMPANIONS = ('-journal', '-wal', '-shm')  # files SQLite may leave beside a .db3
DEPTH_LOOKAHEAD_S = 0.5  # bag time an image waits for a depth image recorded after it
_FRAME_FILE = r'(hand|object)(_\d+)?\.(ply|glb)|result\.json|overlay\.png'  # per frame folder


@dataclass(frozen=True)
class BagProcessConfig:
    """What `ihoi bag` reads and writes."""

    input: str  # rosbag2 folder, or a .db3 / .mcap file
    output: str  # rosbag2 folder to create
    image_topic: str = ''  # Image or CompressedImage topic; '' = the bag's only image topic
    camera_info_topic: str | None = None  # None = <image namespace>/camera_info or the only one
    node_name: str = 'ihoi_node'  # output topics are /<node_name>/..., as the live node's
    storage: str = ''  # output storage, 'sqlite3' or 'mcap'; '' = the input's
    export_dir: str = ''  # per-frame files (mesh, result.json, overlay PNG); '' = none
    mesh_format: str = 'ply'  # exported meshes: 'ply' or 'glb'
    debug_image: bool = True  # write /<node_name>/debug_image (the overlay), as the node does
    skip_bad_frames: bool = False  # a frame that cannot be used: skip it (True) or stop (False)
    overwrite: bool = False  # replace an existing output; False refuses to touch it
    fx: float = 0.0  # fallback intrinsics (pixels) when no CameraInfo came yet; 0 = default
    fy: float = 0.0
    cx: float = 0.0
    cy: float = 0.0
    depth_topic: str = ''  # aligned depth Image topic (16UC1 mm, 32FC1 m); '' = RGB only
    depth_scale: float = 0.0  # metres per depth unit; 0 = by encoding
    depth_tolerance_s: float = 0.02  # largest stamp difference of a frame and its depth
    # A part of the bag (ihoi batch's chunks): the images first_frame .. stop_frame - 1 (indices
    # in the bag) and the other messages up to the next image; None = to the end. The
    # lead_in_frames images before first_frame run through the pipeline unwritten, so that the
    # state carried from frame to frame (Marker ids, tracks) starts as in a whole-bag run.
    first_frame: int = 0
    stop_frame: int | None = None
    lead_in_frames: int = 0

    def __post_init__(self):
        if self.storage not in ('', *STORAGES):
            raise ValueError(f'storage must be one of {STORAGES}, got {self.storage!r}')
        if self.mesh_format not in MESH_FORMATS:
            raise ValueError(f'mesh_format must be one of {MESH_FORMATS}, got '
                             f'{self.mesh_format!r}')


@dataclass
class BagSummary:
    """What a run did."""

    input: str
    output: str
    export_dir: str
    image_topic: str = ''
    camera_info_topic: str = ''
    frames: int = 0  # image messages handled (processed or skipped as bad)
    frames_total: int | None = None  # image messages in the bag's index, when known
    with_hand: int = 0
    with_object: int = 0
    bad_frames: int = 0
    messages_copied: int = 0  # input messages written unchanged
    pipeline_ms: list = field(default_factory=list)  # the pipeline's own time per frame
    frame_ms: list = field(default_factory=list)  # decode + pipeline + messages + writing
    wall_s: float = 0.0
    status: str = 'running'  # 'complete', 'partial' (stopped on an error) or 'interrupted'
    error: str = ''
    notes: list = field(default_factory=list)

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.wall_s if self.wall_s > 0 else 0.0

    def text(self) -> str:
        median = (lambda v: f'{statistics.median(v):.0f} ms' if v else 'n/a')
        intrinsics = (f'intrinsics from {self.camera_info_topic}' if self.camera_info_topic
                      else 'no CameraInfo topic: --fx/--fy/--cx/--cy or default intrinsics')
        lines = [f'{self.status}: {self.frames} frames from {self.image_topic} ({intrinsics}), '
                 f'{self.with_hand} with a hand, {self.with_object} with an object'
                 + (f', {self.bad_frames} bad (skipped)' if self.bad_frames else ''),
                 f'median latency per frame {median(self.frame_ms)} (pipeline '
                 f'{median(self.pipeline_ms)}); {self.frames_per_s:.1f} frames/s over '
                 f'{self.wall_s:.1f} s',
                 f'output bag: {self.output}' + (f'; files: {self.export_dir}'
                                                 if self.export_dir else '')]
        if self.error:
            lines.append(f'error: {self.error}')
        return '\n'.join(lines)

    def to_dict(self) -> dict:
        values = asdict(self)
        for key in ('pipeline_ms', 'frame_ms'):
            samples = values.pop(key)
            values[f'{key}_median'] = round(statistics.median(samples), 2) if samples else None
        values['frames_per_s'] = round(self.frames_per_s, 3)
        return values


def choose_topics(topics: dict, image_topic: str, camera_info_topic: str | None
                  ) -> tuple[str, str]:
    """(image topic, camera_info topic or '') for a bag's topics; ValueError naming the choices."""
    images = sorted(name for name, t in topics.items() if t.msgtype in (IMAGE_TYPE,
                                                                         COMPRESSED_TYPE))
    infos = sorted(name for name, t in topics.items() if t.msgtype == CAMERA_INFO_TYPE)
    if image_topic:
        if image_topic not in topics:
            raise ValueError(f'image topic {image_topic} is not in the bag; image topics: '
                             f'{", ".join(images) or "none"}')
        if image_topic not in images:
            raise ValueError(f'{image_topic} is {topics[image_topic].msgtype}, not an Image or '
                             'CompressedImage')
    elif len(images) == 1:
        image_topic = images[0]
    elif len(colour := [name for name in images if 'depth' not in name]) == 1:
        image_topic = colour[0]  # an RGB-D bag: the other is its aligned depth
    else:
        raise ValueError('pass --image-topic; the bag has ' + (
            f'these image topics: {", ".join(images)}' if images else 'no Image or '
            'CompressedImage topic'))
    if camera_info_topic is not None:
        if camera_info_topic and camera_info_topic not in infos:
            raise ValueError(f'camera info topic {camera_info_topic} is not a CameraInfo topic '
                             f'of the bag; CameraInfo topics: {", ".join(infos) or "none"}')
        return image_topic, camera_info_topic
    sibling = camera_info_topic_for(image_topic)
    if sibling in infos:
        return image_topic, sibling
    return image_topic, infos[0] if len(infos) == 1 else ''


def check_output(path: Path, overwrite: bool, is_bag: bool, protect: Path) -> list[Path]:
    """What to delete before writing `path`, deepest first ([] when it does not exist).

    Raises when it exists and may not be replaced. With `overwrite` it may when it is an empty
    folder or this tool's output and nothing else: a rosbag2 folder whose metadata.yaml carries
    BAG_MARKER and which holds only the files that metadata.yaml names, or an export folder with
    this tool's RUN_MARKER and only the files the exporter writes.
    """
    if not path.exists() and not path.is_symlink():
        return []
    resolved, protected = path.resolve(), protect.resolve()
    if resolved == protected or resolved in protected.parents:
        raise ValueError(f'output {path} would overwrite the input {protect}')
    if path.is_dir() and not path.is_symlink() and not any(path.iterdir()):
        return [path]  # an empty folder holds no earlier run
    if not overwrite:
        raise FileExistsError(f'{path} exists; pass --overwrite to replace it (a run never '
                              'resumes or appends to an earlier one)')
    if path.is_symlink() or not path.is_dir():
        raise FileExistsError(f'{path} exists and is not a folder; not deleting it')
    return (_our_bag_files if is_bag else _our_export_files)(path) + [path]


def _our_bag_files(path: Path) -> list[Path]:
    """The files of an earlier `ihoi bag` output bag; FileExistsError for anything else."""
    from ruamel.yaml import YAML
    key, value = BAG_MARKER
    refusal = f'{path} is not an earlier ihoi bag output'
    metadata = path / 'metadata.yaml'
    if metadata.is_symlink() or not metadata.is_file():
        raise FileExistsError(f'{refusal} (no metadata.yaml); not deleting it')
    try:
        info = YAML(typ='safe').load(metadata.read_text())['rosbag2_bagfile_information']
        names = [str(name) for name in info['relative_file_paths']]
        marker = (info.get('custom_data') or {}).get(key)
    except Exception as error:  # noqa: BLE001 (any YAML, type or key error: not ours)
        raise FileExistsError(f'{refusal} (its metadata.yaml cannot be read: '
                              f'{type(error).__name__}); not deleting it') from None
    if marker != value:
        raise FileExistsError(f'{refusal} (its metadata.yaml has no custom_data {key}: '
                              f'{value}); not deleting it')
    allowed = {'metadata.yaml'} | {name + suffix for name in names
                                   for suffix in ('', *_SQLITE_COMPANIONS)}
    _refuse_strangers(path, allowed, 'ihoi bag output')
    return sorted(path.iterdir())  # each one a plain file that metadata.yaml names


def _our_export_files(path: Path) -> list[Path]:
    """The files and frame folders of an earlier export folder; FileExistsError otherwise."""
    refusal = f'{path} is not an earlier ihoi bag --export folder'
    marker = path / RUN_MARKER
    if marker.is_symlink() or not marker.is_file():
        raise FileExistsError(f'{refusal} (no {RUN_MARKER}); not deleting it')
    try:
        tool = json.loads(marker.read_text()).get('tool')
    except Exception as error:  # noqa: BLE001 (not JSON, not a dict: not ours)
        raise FileExistsError(f'{refusal} ({RUN_MARKER} cannot be read: '
                              f'{type(error).__name__}); not deleting it') from None
    if tool != 'ihoi bag':
        raise FileExistsError(f'{refusal} ({RUN_MARKER} was not written by ihoi bag); not '
                              'deleting it')
    frames = [entry for entry in path.iterdir() if re.fullmatch(r'\d{6}', entry.name)
              and entry.is_dir() and not entry.is_symlink()]
    _refuse_strangers(path, {RUN_MARKER, 'summary.json', *(f.name for f in frames)},
                      'ihoi bag --export folder', folders={f.name for f in frames})
    doomed = []
    for frame in sorted(frames):
        strangers = [entry.name for entry in frame.iterdir() if entry.is_symlink()
                     or not entry.is_file() or not re.fullmatch(_FRAME_FILE, entry.name)]
        if strangers:
            raise FileExistsError(f'{path} holds more than an earlier ihoi bag --export folder: '
                                  f'{frame.name}/ also holds {_names(strangers)}; not deleting '
                                  'it')
        doomed += sorted(frame.iterdir()) + [frame]
    return doomed + [path / name for name in (RUN_MARKER, 'summary.json')
                     if (path / name).is_file()]


def _refuse_strangers(path: Path, allowed: set[str], what: str, folders=frozenset()) -> None:
    """FileExistsError when `path` holds an entry not in `allowed` (files, or `folders`)."""
    strangers = [entry.name for entry in path.iterdir() if entry.name not in allowed
                 or entry.is_symlink() or entry.is_dir() != (entry.name in folders)]
    if strangers:
        raise FileExistsError(f'{path} holds more than an earlier {what}: also '
                              f'{_names(strangers)}; not deleting it')


def _names(names: list[str]) -> str:
    shown = ', '.join(InputError.quote(name, 60) for name in sorted(names)[:3])
    return shown + (f' and {len(names) - 3} more' if len(names) > 3 else '')


class _FrameExporter:
    """Per-frame files: <dir>/<frame:06d>/{hand,object}.<ply|glb>, result.json, overlay.png.

    With the hand policy 'all', the other hands' are hand_1, object_1, ... (largest first).
    """

    def __init__(self, root: Path, mesh_format: str, run_info: dict):
        self.root, self.mesh_format = root, mesh_format
        root.mkdir(parents=True, exist_ok=False)
        (root / RUN_MARKER).write_text(json.dumps(run_info, indent=1))

    def write(self, frame: int, message: BagMessage, header, result, overlay_rgb) -> None:
        import cv2

        from ihoi_core.export import result_to_dict, write_result_meshes
        folder = self.root / f'{frame:06d}'
        folder.mkdir()
        if result is not None:
            write_result_meshes(folder, result, self.mesh_format)
        if overlay_rgb is not None:
            cv2.imwrite(str(folder / 'overlay.png'), overlay_rgb[:, :, ::-1])
        info = result_to_dict(result) if result is not None else {'hand': None}
        info.update(frame=frame, topic=message.topic.name, bag_time_ns=message.timestamp_ns,
                    stamp={'sec': int(header.stamp.sec), 'nanosec': int(header.stamp.nanosec)},
                    frame_id=str(header.frame_id))
        (folder / 'result.json').write_text(json.dumps(info, indent=1))

    def finish(self, summary: BagSummary) -> None:
        (self.root / 'summary.json').write_text(json.dumps(summary.to_dict(), indent=1))


class _FrameProcessor:
    """One image message -> the node's messages (and the pieces the exporter needs)."""

    def __init__(self, pipeline, config: BagProcessConfig, video_config=None):
        from rclpy.serialization import deserialize_message
        from ihoi_core.video import VideoPipeline
        from sensor_msgs.msg import CameraInfo, CompressedImage, Image
        self._deserialize = deserialize_message
        self._classes = {IMAGE_TYPE: Image, COMPRESSED_TYPE: CompressedImage,
                         CAMERA_INFO_TYPE: CameraInfo}
        self.pipeline, self.config = pipeline, config
        # Track ids, smoothing and fusion over the bag's frames (video_config None or tracks off:
        # each frame on its own); a stamp going back (a looped recording) starts afresh.
        self.video = VideoPipeline(pipeline, video_config) \
            if video_config is not None and video_config.tracks else None
        self.camera_intrinsics = None  # of the last usable CameraInfo
        self.camera_info_problems: list[str] = []  # each kind of unusable CameraInfo, once
        self.max_pixels = getattr(getattr(pipeline, 'config', None), 'max_image_pixels',
                                  None)
        # depth read so far (depth_first_messages lets a depth recorded after its frame come first)
        self.depth = (DepthPairer(config.depth_tolerance_s, config.depth_scale)
                      if config.depth_topic else None)
        self.depth_fallbacks: dict[str, int] = {}  # frames run RGB-only, per cause

    def deserialize(self, message: BagMessage):
        """The rclpy message; BagError naming the message when its bytes do not parse."""
        try:
            return self._deserialize(message.data, self._classes[message.topic.msgtype])
        except Exception as error:  # noqa: BLE001 (rclpy raises RMWError and others)
            raise BagError(f'message {message.index + 1} ({message.topic.name} at bag time '
                           f'{message.timestamp_ns} ns) cannot be deserialized as '
                           f'{message.topic.msgtype}: {error}') from None

    def camera_info(self, message: BagMessage) -> None:
        """Keep the intrinsics of a usable CameraInfo; an unusable one is noted and ignored."""
        from ihoi_ros.image_conversion import camera_info_to_intrinsics
        try:
            self.camera_intrinsics = camera_info_to_intrinsics(self.deserialize(message))
        except InputError as error:
            if str(error) not in self.camera_info_problems:
                self.camera_info_problems.append(str(error))

    def run(self, msg, msgtype: str):
        """(image_rgb, PipelineResult) for a deserialized image; InputError for a bad frame."""
        from ihoi_ros.compressed_image import compressed_image_to_rgb
        from ihoi_ros.image_conversion import DEFAULT_MAX_IMAGE_PIXELS, image_to_rgb
        max_pixels = self.max_pixels or DEFAULT_MAX_IMAGE_PIXELS
        if msgtype == COMPRESSED_TYPE:
            image_rgb = compressed_image_to_rgb(msg, max_pixels)
        else:
            image_rgb = image_to_rgb(msg, max_pixels)
        height, width = image_rgb.shape[:2]
        intrinsics = self.camera_intrinsics  # the last usable CameraInfo before it, as live
        if intrinsics is None:
            config = self.config
            intrinsics = CameraIntrinsics.from_values(width, height, config.fx, config.fy,
                                                      config.cx, config.cy)
        depth = self._depth_for(msg.header)
        depth_kw = {} if depth is None else {'depth': depth}
        if self.video is None:
            return image_rgb, self.pipeline(image_rgb, intrinsics, **depth_kw)
        stamp_s = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        return image_rgb, self.video(image_rgb, intrinsics, stamp_s, **depth_kw)

    def _depth_for(self, header):
        """The frame's paired depth image, or None (RGB only; the cause is counted)."""
        if self.depth is None:
            return None
        try:
            return self.depth.depth_for(header)
        except InputError as error:
            self.depth_fallbacks[error.kind] = self.depth_fallbacks.get(error.kind, 0) + 1
            return None


def process_bag(config: BagProcessConfig, pipeline, progress_stream=None,
                on_frame=None, video_config=None) -> BagSummary:
    """Run `pipeline` on every image of `config.input` and write `config.output`.

    `pipeline`: a callable `(image_rgb, intrinsics | None) -> PipelineResult` (ihoi_core's
    Pipeline). `video_config`: ihoi_core.video's VideoConfig (track ids, smoothing, fusion over
    the frames); None = each frame on its own. Raises FileNotFoundError / FileExistsError /
    ValueError / BagError before anything is written (missing input, existing output, unknown
    topic, unreadable bag). Errors while
    running (damaged message, bad frame) end the run: the returned summary has status 'partial'
    and the error, and the outputs hold everything before it. Ctrl-C gives 'interrupted'.
    `on_frame(frame, message, header, result)`, when given, is called after each frame is
    written (result None for a skipped bad frame), e.g. to build a table of the results.
    """
    source = Path(config.input)
    reader = BagReader(source)
    try:
        return _process(config, pipeline, reader, progress_stream, on_frame, video_config)
    finally:
        reader.close()


def _process(config: BagProcessConfig, pipeline, reader: BagReader,
             progress_stream, on_frame=None, video_config=None) -> BagSummary:
    topics = reader.topics
    colour_topics = {name: t for name, t in topics.items() if name != config.depth_topic}
    image_topic, info_topic = choose_topics(colour_topics, config.image_topic,
                                            config.camera_info_topic)
    if config.depth_topic and getattr(topics.get(config.depth_topic), 'msgtype',
                                      None) != IMAGE_TYPE:
        raise ValueError(f'depth topic {config.depth_topic} is not an Image topic of the bag')
    output = Path(config.output)
    export_root = Path(config.export_dir) if config.export_dir else None
    doomed = [doomed_path for path, is_bag in ((output, True), (export_root, False))
              if path is not None
              for doomed_path in check_output(path, config.overwrite, is_bag,
                                              Path(config.input))]
    for path in doomed:  # only once both outputs passed the checks; deepest first
        if path.is_dir():
            path.rmdir()
        else:
            path.unlink()
    total = topics[image_topic].count
    if total is not None and (config.first_frame or config.stop_frame is not None):
        total = max(min(total, config.stop_frame if config.stop_frame is not None else total)
                    - config.first_frame, 0)
    summary = BagSummary(config.input, config.output, config.export_dir, image_topic, info_topic,
                         frames_total=total)
    summary.notes += [reader.recovery] if reader.recovery else []
    storage = config.storage or storage_of(Path(config.input)) or 'sqlite3'
    run = _Run(config, pipeline, summary, BagWriter(output, storage), on_frame, video_config)
    progress = progress_bar(summary.frames_total, 'frame', stream=progress_stream)
    start_s = time.monotonic()
    try:
        run.start(export_root)
        images = 0  # image messages read so far
        messages = reader.messages()
        if config.depth_topic:
            messages = depth_first_messages(messages, image_topic, config.depth_topic)
        for message in messages:
            if message.topic.name == image_topic:
                if config.stop_frame is not None and images >= config.stop_frame:
                    break  # the rest of the bag is another part's
                if images >= config.first_frame:
                    run.image(message)
                else:
                    run.before_first(message, config.first_frame - images)
                images += 1
                progress.set_postfix_str(f'{summary.with_hand} with a hand', refresh=False)
                progress.update(summary.frames - progress.n)
            else:
                if message.topic.name == info_topic:
                    run.processor.camera_info(message)  # BagError when it does not deserialize
                elif message.topic.name == config.depth_topic and run.processor.depth:
                    run.processor.depth.add(run.processor.deserialize(message))
                if max(images - 1, 0) >= config.first_frame:  # after an image of this part
                    run.copy(message)
        summary.status = 'complete'
    except BagError as error:
        summary.status, summary.error = 'partial', str(error)
    except KeyboardInterrupt:
        summary.status, summary.error = 'interrupted', 'interrupted (Ctrl-C or SIGTERM)'
    finally:
        summary.wall_s = time.monotonic() - start_s
        if summary.status == 'running':  # an unexpected exception is on its way up
            summary.status, summary.error = 'partial', 'stopped by an internal error'
        progress.update(summary.frames - progress.n)
        progress.close()
        summary.notes += [f'{n} frames ran RGB-only: {kind}' for kind, n
                          in sorted(run.processor.depth_fallbacks.items())]
        run.finish()
    return summary


def _header_stamp_ns(data: bytes) -> int | None:
    try:
        sec, nanosec = cdr_header_stamp(data)
    except (IndexError, struct.error):
        return None  # not ours to judge here: the frame's deserialization reports it
    return sec * 1_000_000_000 + nanosec


def depth_first_messages(messages: Iterator[BagMessage], image_topic: str, depth_topic: str,
                         lookahead_s: float = DEPTH_LOOKAHEAD_S) -> Iterator[BagMessage]:
    """The bag's messages, each image held back until a depth image stamped at or after it has
    been read or `lookahead_s` of bag time has passed, so that an aligned depth recorded after
    its frame (a RealSense's usually is) still pairs with it. Other messages keep their order."""
    held: deque = deque()  # (stamp_ns or None, image message), in bag order
    newest_depth_ns = None
    try:
        for message in messages:
            if message.topic.name == image_topic:
                held.append((_header_stamp_ns(message.data), message))
            else:
                if message.topic.name == depth_topic:
                    stamp = _header_stamp_ns(message.data)
                    if stamp is not None and (newest_depth_ns is None or stamp > newest_depth_ns):
                        newest_depth_ns = stamp
                yield message
            while held:
                stamp, image = held[0]
                if not (stamp is None or (newest_depth_ns is not None and newest_depth_ns >= stamp)
                        or message.timestamp_ns - image.timestamp_ns > lookahead_s * 1e9):
                    break
                yield held.popleft()[1]
    except BagError:
        yield from (image for _, image in held)  # the frames before the damage still run
        raise
    yield from (image for _, image in held)


class _Run:
    """The output side of one run: the bag writer, the exporter and the summary's counts."""

    def __init__(self, config: BagProcessConfig, pipeline, summary: BagSummary,
                 writer: BagWriter, on_frame=None, video_config=None):
        self.config, self.summary, self.writer = config, summary, writer
        self.on_frame = on_frame
        self.processor = _FrameProcessor(pipeline, config, video_config)
        self.out_topics = [(topic, f'/{config.node_name}/{topic.name}')  # as the node's
                           for topic in OUTPUT_TOPICS
                           if topic.name != 'debug_image' or config.debug_image]
        self.exporter = None
        self._uncopyable = set()
        self._marker_ids = 1  # Marker ids the last frame used (see result_messages)
        self._problems_seen: set[str] = set()

    def start(self, export_root: Path | None) -> None:
        for topic, name in self.out_topics:
            self.writer.add_topic(name, topic.msgtype)
        if export_root is not None:
            config = self.config
            self.exporter = _FrameExporter(export_root, config.mesh_format, {
                'tool': 'ihoi bag', 'input': config.input, 'output': config.output,
                'config': asdict(config), 'started': time.strftime('%Y-%m-%dT%H:%M:%S')})

    def image(self, message: BagMessage) -> None:
        """One frame: the image is written with its results, so the output never holds one
        without the other."""
        from ihoi_core.overlay import draw_overlay
        from ihoi_ros.result_messages import result_messages
        start_s = time.perf_counter()
        msg = self.processor.deserialize(message)
        try:
            image_rgb, result = self.processor.run(msg, message.topic.msgtype)
        except InputError as error:
            self._bad_frame(message, msg.header, error)
            return
        config, summary = self.config, self.summary
        overlay = draw_overlay(image_rgb, result) \
            if config.debug_image or self.exporter is not None else None
        messages = result_messages(msg.header, result, overlay if config.debug_image else None,
                                   self._marker_ids)
        self._marker_ids = messages.marker_ids
        self.copy(message)
        self._write_results(messages, message.timestamp_ns)
        frame = self.config.first_frame + summary.frames  # the image's index in the bag
        if self.exporter is not None:
            self.exporter.write(frame, message, msg.header, result, overlay)
        if self.on_frame is not None:
            self.on_frame(frame, message, msg.header, result)
        summary.frames += 1
        summary.with_hand += messages.joint_state is not None
        summary.with_object += result.object_mesh is not None
        for problem in result.problems:  # a hand's object that failed: each kind noted once
            if problem not in self._problems_seen:
                self._problems_seen.add(problem)
                summary.notes.append(f'frame {frame + 1}: {problem} (noted once)')
        summary.pipeline_ms.append(float(result.timings_ms.get('total', 0.0)))
        summary.frame_ms.append((time.perf_counter() - start_s) * 1e3)

    def before_first(self, message: BagMessage, frames_to_first: int) -> None:
        """An image before the part's first frame: nothing is written. Its depth image is
        paired as in a whole-bag run; within the lead-in it also runs through the pipeline,
        for the Marker ids and the tracks it leaves to the next frame."""
        from ihoi_ros.result_messages import result_messages
        processor = self.processor
        if frames_to_first > self.config.lead_in_frames:
            if processor.depth is not None:
                try:
                    processor.depth.take(stamp_ns(processor.deserialize(message).header))
                except InputError:
                    pass
            return
        msg = processor.deserialize(message)
        try:
            _, result = processor.run(msg, message.topic.msgtype)
        except InputError:
            self._marker_ids = 1  # as a skipped bad frame leaves them
            return
        self._marker_ids = result_messages(msg.header, result, None,
                                           self._marker_ids).marker_ids

    def _bad_frame(self, message: BagMessage, header, error: InputError) -> None:
        """Stop (BagError), or skip with DELETE markers so each frame still has its Marker."""
        from ihoi_ros.result_messages import (HAND_MARKER_NS, OBJECT_MARKER_NS,
                                              delete_marker_bytes, used_marker_ids)
        summary = self.summary
        what = (f'frame {self.config.first_frame + summary.frames + 1} (message '
                f'{message.index + 1}, '
                f'{message.topic.name} stamp {header.stamp.sec}.{header.stamp.nanosec:09d}): '
                f'{error}')
        if not self.config.skip_bad_frames:
            raise BagError(f'{what} (pass --skip-bad-frames to skip such frames)')
        summary.notes.append(f'skipped {what}')
        self.copy(message)
        for ns, suffix in ((HAND_MARKER_NS, 'hand_mesh'), (OBJECT_MARKER_NS, 'object_mesh')):
            for marker_id in reversed(used_marker_ids(self._marker_ids)):  # id 0 last
                self.writer.write(f'/{self.config.node_name}/{suffix}', message.timestamp_ns,
                                  delete_marker_bytes(header, ns, marker_id))
        self._marker_ids = 1
        frame = self.config.first_frame + summary.frames
        if self.exporter is not None:
            self.exporter.write(frame, message, header, None, None)
        if self.on_frame is not None:
            self.on_frame(frame, message, header, None)
        summary.bad_frames += 1
        summary.frames += 1

    def copy(self, message: BagMessage) -> None:
        """Write an input message unchanged (its topic registered with the recorded
        definition); a topic that cannot be registered is left out, with a note."""
        topic = message.topic
        if topic.name in self._uncopyable:
            return
        if not self.writer.has_topic(topic.name):
            try:
                self.writer.add_topic(topic.name, topic.msgtype, topic.msgdef, topic.digest,
                                      topic.qos)
            except BagError as error:
                self.summary.notes.append(f'not copied: {error}')
                self._uncopyable.add(topic.name)
                return
        self.writer.write(topic.name, message.timestamp_ns, message.data)
        self.summary.messages_copied += 1

    def _write_results(self, messages, timestamp_ns: int) -> None:
        from ihoi_ros.cdr import serialize
        for topic, name in self.out_topics:
            for message in topic.messages_in(messages):  # in the node's publishing order
                data = message if isinstance(message, bytes) else serialize(message)
                self.writer.write(name, timestamp_ns, data)

    def finish(self) -> None:
        """Close the bag (metadata with the run's status) and write the export's summary."""
        summary = self.summary
        summary.notes += [f'CameraInfo ignored: {problem} (frames used the last usable one, else '
                          '--fx/--fy/--cx/--cy or the default intrinsics)'
                          for problem in self.processor.camera_info_problems]
        self.writer.close(output_bag_metadata(self.config.input, summary))
        if self.exporter is not None:
            self.exporter.finish(summary)


def output_bag_metadata(input_bag: str, summary: BagSummary) -> dict[str, str]:
    """The custom_data of an output bag's metadata.yaml: BAG_MARKER and the run's outcome."""
    return {BAG_MARKER[0]: BAG_MARKER[1], 'ihoi.input': str(input_bag),
            'ihoi.status': summary.status, 'ihoi.error': summary.error,
            'ihoi.frames': str(summary.frames), 'ihoi.frames_with_hand': str(summary.with_hand)}
