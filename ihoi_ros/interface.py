"""The ROS interface of ihoi_node, declared once: its output topics and its parameters.

The node (node.py), `ihoi bag` (bag_process.py) and the demo read the topic table; the node's
parameters, their descriptors and their validation come from `NodeSettings`; so do
config/ihoi.yaml and the README's tables, which this module prints:

    python -m ihoi_ros.interface --yaml > config/ihoi.yaml
    python -m ihoi_ros.interface --readme README.md    # the tables between the marker lines

No rclpy or message imports here (only inside the functions that need them).
"""
from __future__ import annotations

import argparse
import posixpath
import re
import sys
import textwrap
from dataclasses import dataclass, field, fields

from ihoi_core.object_loading import MESH_RESOLUTIONS, resolve_checkpoint
from ihoi_core.settings import HAND_CHOICES, PipelineSettings

NODE_NAME = 'ihoi_node'
QOS_CHOICES = ('auto', 'reliable', 'best_effort')
IMAGE_TRANSPORTS = ('raw', 'compressed')  # image_transport's names for Image and CompressedImage


@dataclass(frozen=True)
class Topic:
    """One output topic under the node's name (`~/<name>`)."""

    name: str  # relative to the node: 'hand_joint_states', 'left/wrist_pose'
    msgtype: str  # 'sensor_msgs/msg/JointState'
    field: str  # the ResultMessages field it carries (None there = nothing published)
    description: str
    others: str = ''  # a ResultMessages list published before `field` (the other hands' Markers)
    depth: int = 5  # QoS history depth; reliable and volatile

    def messages_in(self, messages) -> list:
        """What a frame's ResultMessages publishes on this topic, in publishing order."""
        main = getattr(messages, self.field)
        return [*(getattr(messages, self.others) if self.others else ()),
                *(() if main is None else (main,))]


_JOINT_STATE = 'sensor_msgs/msg/JointState'
_POSE_ARRAY = 'geometry_msgs/msg/PoseArray'
_POSE = 'geometry_msgs/msg/PoseStamped'
_MARKER = 'visualization_msgs/msg/Marker'


def _side_topics(side: str) -> tuple[Topic, ...]:
    """The largest hand of one side (ResultMessages' left_* or right_* fields)."""
    return (Topic(f'{side}/hand_joint_states', _JOINT_STATE, f'{side}_joint_state',
                  f"The largest {side} hand's joint angles"),
            Topic(f'{side}/hand_keypoints', _POSE_ARRAY, f'{side}_keypoints',
                  f"The largest {side} hand's keypoints"),
            Topic(f'{side}/wrist_pose', _POSE, f'{side}_wrist_pose',
                  f"The largest {side} hand's wrist pose"))


OUTPUT_TOPICS = (
    Topic('hand_joint_states', _JOINT_STATE, 'joint_state',
          "The chosen hand's 45 joint angles (MANO order, axis-angle)"),
    Topic('hand_keypoints', _POSE_ARRAY, 'keypoints',
          "The chosen hand's 21 keypoints, MediaPipe order, camera frame"),
    Topic('wrist_pose', _POSE, 'wrist_pose', "The chosen hand's wrist pose (camera from wrist)"),
    *_side_topics('left'),
    *_side_topics('right'),
    Topic('hand_mesh', _MARKER, 'hand_marker',
          'Hand meshes (TRIANGLE_LIST), one Marker id per hand; DELETE when gone',
          others='other_hand_markers'),
    Topic('object_mesh', _MARKER, 'object_marker', 'Object meshes, id k the object of hand k',
          others='other_object_markers'),
    Topic('hand_tracks', 'visualization_msgs/msg/MarkerArray', 'hand_tracks',
          "A text Marker per hand at its wrist, chosen first: id = the hand's Marker id "
          '(track id), text = its side'),
    Topic('debug_image', 'sensor_msgs/msg/Image', 'debug_image',
          'The image with the fitted hands drawn over it (publish_debug_image)'),
)
INPUT_TOPICS = (  # (name, msgtype, description): for the README table
    ('image', 'sensor_msgs/msg/Image', 'rgb8, bgr8, rgba8, bgra8 or mono8 (image_topic)'),
    ('camera_info', 'sensor_msgs/msg/CameraInfo', 'Intrinsics, optional (camera_info_topic)'),
)
DIAGNOSTICS = ('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray',
               'Frame counts and per-stage latency')


def parameter(default, description: str, *, range: tuple | None = None,  # noqa: A002
              choices: tuple = (), read_only: bool = True, joins_previous: bool = False):
    """A NodeSettings field: a ROS parameter with its descriptor's contents.

    `range`: inclusive (low, high); `choices`: the accepted values; `read_only`: cannot change
    once the node runs; `joins_previous`: shares the previous parameter's row in the README.
    """
    return field(default=default, metadata={'description': description, 'range': range,
                                            'choices': choices, 'read_only': read_only,
                                            'joins_previous': joins_previous})


_PIPELINE = PipelineSettings()
_PIXELS = (0.0, 100000.0)


@dataclass(frozen=True)
class NodeSettings:
    """The node's parameters: each field is a ROS parameter of the same name and default."""

    image_topic: str = parameter(
        'image', 'Input Image topic; rgb8, bgr8, rgba8, bgra8 or mono8')
    image_transport: str = parameter(
        'raw', 'raw or compressed (CompressedImage on <image_topic>/compressed); '
        "image_transport's names, jpeg or png",
        choices=IMAGE_TRANSPORTS)
    camera_info_topic: str = parameter(
        '', "Input CameraInfo topic ('' = <image namespace>/camera_info); 'none' = use fx, "
        'fy, cx, cy. An unusable one (K zero, NaN) is ignored with a warning')
    depth_topic: str = parameter(
        '', "Aligned depth Image topic (16UC1 mm or 32FC1 m, 0/NaN = no reading), e.g. "
        "aligned_depth_to_color/image_raw, best with checkpoint rgbd; '' = RGB only")
    depth_scale: float = parameter(
        0.0, 'Metres per depth unit; 0 = by encoding (0.001 for 16UC1, 1 for 32FC1)',
        range=(0.0, 10.0))
    depth_tolerance_s: float = parameter(
        0.02, 'Largest stamp difference between a frame and its depth image, seconds; a frame '
        'without one runs RGB-only', range=(0.0, 1.0))
    depth_wait_s: float = parameter(
        0.1, 'Longest a frame waits for a depth image at or after its stamp, seconds (aligned '
        'depth often arrives after its colour frame); frames stop waiting after a wait in vain '
        'once no depth has come for 2 s', range=(0.0, 1.0), joins_previous=True)
    qos: str = parameter(
        'auto', 'Input reliability: auto, reliable or best_effort; auto = as the image '
        'publishers (reliable if all are)', choices=QOS_CHOICES)
    fresh_frames: bool = parameter(
        True, "Trade a frame that waited over half the camera's frame interval for the next "
        'one when it is due; fresher output, a few frames fewer processed')
    hand: str = parameter(
        _PIPELINE.hand, 'Which hands get an object: all, largest, right or left; all: every '
        'hand its own, the others: the largest (of that side)',
        choices=HAND_CHOICES, read_only=False)
    max_hands: int = parameter(_PIPELINE.max_hands, 'Hands MediaPipe looks for per frame',
                               range=(1, 4))
    tracking: bool = parameter(
        _PIPELINE.tracking, "MediaPipe's video mode; follows hands between frames (frames in "
        'order)')
    hand_length_m: float = parameter(
        _PIPELINE.hand_length_m, "The operator's hand length, wrist to middle fingertip, "
        'metres; 0 = estimate',
        range=(0.0, 0.4))
    fx: float = parameter(
        0.0, 'Intrinsics, pixels, until a usable CameraInfo; fx: 0 = not given (one focal '
        'length serves both axes; none: the longer image side)', range=_PIXELS,
        read_only=False)
    fy: float = parameter(0.0, 'Focal length y, pixels (as fx)', range=_PIXELS,
                          read_only=False, joins_previous=True)
    cx: float = parameter(0.0, 'Principal point x, pixels (as fx); 0 = the image centre',
                          range=_PIXELS, read_only=False, joins_previous=True)
    cy: float = parameter(0.0, 'Principal point y, pixels (as fx); 0 = the image centre',
                          range=_PIXELS, read_only=False, joins_previous=True)
    checkpoint: str = parameter(
        _PIPELINE.checkpoint, "Object model weights ('' = the shipped ones); 'rgbd' = the "
        "shipped RGB-D model, for a depth_topic; 'none' = hands only")
    mesh_resolution: int = parameter(
        _PIPELINE.mesh_resolution, 'Finest marching-cubes grid of the object mesh, cells per side',
        choices=MESH_RESOLUTIONS)
    refine: bool = parameter(
        _PIPELINE.refine, 'Refine the hand against the object, refine_iterations Adam steps; '
        'a second object pass')
    refine_iterations: int = parameter(_PIPELINE.refine_iterations,
                                       'Adam steps of the refinement', range=(1, 200),
                                       joins_previous=True)
    tracks: bool = parameter(
        _PIPELINE.tracks, 'Track ids as Marker ids and on ~/hand_tracks; smoothing and '
        'fusion need it')
    smoothing: bool = parameter(_PIPELINE.smoothing,
                                "One Euro smoothing of each track's joints, wrist and scale; "
                                'smoothing_min_cutoff_hz and smoothing_beta trade jitter for lag')
    smoothing_min_cutoff_hz: float = parameter(
        _PIPELINE.smoothing_min_cutoff_hz, 'One Euro cutoff at rest, Hz: lower = smoother, '
        'more lag', range=(0.01, 100.0), joins_previous=True)
    smoothing_beta: float = parameter(
        _PIPELINE.smoothing_beta, 'One Euro cutoff rise with speed: higher = less lag in motion',
        range=(0.0, 100.0), joins_previous=True)
    fuse_object: bool = parameter(
        _PIPELINE.fuse_object, "Fuse each track's object over a steady grasp; SDF average in "
        'the wrist frame')
    object_async: bool = parameter(
        _PIPELINE.object_async, "Publish each frame after its hands, with its track's latest "
        "object; the object stage runs beside, a new track's first frame waits for its own. "
        'Needs tracks')
    publish_debug_image: bool = parameter(
        True, 'Publish ~/debug_image; drawn only while something subscribes', read_only=False)
    hand_search_budget_ms: float = parameter(
        _PIPELINE.hand_search_budget_ms, 'Budget of a second MediaPipe pass on tiles, '
        'milliseconds; runs when no hand or only a small one was found; 0 = off (off with tracking)',
        range=(0.0, 1000.0))
    torch_threads: int = parameter(
        _PIPELINE.torch_threads, 'Torch threads of the object stage; 0 = torch default',
        range=(0, 64))
    max_image_pixels: int = parameter(
        _PIPELINE.max_image_pixels, 'Larger images are skipped with a warning',
        range=(1, 1 << 28))
    diagnostics_period_s: float = parameter(
        5.0, 'Seconds between diagnostics summaries; on /diagnostics and in the log',
        range=(0.5, 600.0))

    def pipeline_settings(self) -> PipelineSettings:
        """The pipeline's part of these settings."""
        return PipelineSettings(**{item.name: getattr(self, item.name)
                                   for item in fields(PipelineSettings)})


@dataclass(frozen=True)
class ParameterSpec:
    """One parameter as declared in NodeSettings."""

    name: str
    default: bool | int | float | str
    description: str
    range: tuple | None
    choices: tuple
    read_only: bool
    joins_previous: bool = False

    @property
    def type(self) -> type:
        return type(self.default)

    @property
    def summary(self) -> str:
        """The description's first clause (up to '; '), for the README's short table."""
        return self.description.split('; ')[0]


PARAMETERS = tuple(ParameterSpec(item.name, item.default, **item.metadata)
                   for item in fields(NodeSettings))
PARAMETER_SPECS = {spec.name: spec for spec in PARAMETERS}


def parameter_problem(name: str, value) -> str:
    """Why `value` is not acceptable for parameter `name` ('' when it is, or not ours)."""
    spec = PARAMETER_SPECS.get(name)
    if spec is None:
        return ''
    if isinstance(value, float) and value != value:
        return 'must be a number, got NaN'
    if spec.choices and value not in spec.choices:
        return f'must be one of {", ".join(map(str, spec.choices))}, got {value!r}'
    if spec.range and not spec.range[0] <= value <= spec.range[1]:
        return f'must be in [{spec.range[0]}, {spec.range[1]}], got {value}'
    if name == 'image_topic' or (name == 'camera_info_topic' and value not in ('', 'none')):
        from rclpy.validate_topic_name import validate_topic_name
        try:
            validate_topic_name(value)
        except Exception as error:  # noqa: BLE001 (rclpy raises its own exception types)
            return f'invalid topic name {value!r}: {error}'
    if name == 'checkpoint':
        try:
            resolve_checkpoint(value)
        except FileNotFoundError as error:
            return str(error)
    return ''


def camera_info_topic_for(image_topic: str) -> str:
    """The CameraInfo topic beside an image topic, as image_transport derives it.

    '/cam/color/image_raw' -> '/cam/color/camera_info'; a transport's topic
    ('/cam/image_raw/compressed') counts as its base topic.
    """
    base = image_topic[:-len('/compressed')] if image_topic.endswith('/compressed') else \
        image_topic
    return posixpath.join(posixpath.dirname(base), 'camera_info')


def yaml_value(value) -> str:
    """A parameter value as YAML text."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, str):
        return "'" + value.replace("'", "''") + "'"
    return repr(value)


def _constraints(spec: ParameterSpec) -> str:
    words = []
    if spec.choices:
        words.append(f'one of {", ".join(map(str, spec.choices))}')
    if spec.range:
        low, high = (f'{v:g}' if isinstance(v, float) else str(v) for v in spec.range)
        words.append(f'{low} to {high}')
    if not spec.read_only:
        words.append('dynamic')
    return '; '.join(words)


def parameters_yaml() -> str:
    """config/ihoi.yaml: every parameter with its default and description."""
    lines = ['# Parameters of ihoi_node with their defaults. Generated from '
             'ihoi_ros/interface.py:',
             '#   python -m ihoi_ros.interface --yaml > config/ihoi.yaml',
             '# Use: ihoi_node --ros-args --params-file config/ihoi.yaml',
             f'{NODE_NAME}:', '  ros__parameters:']
    for spec in PARAMETERS:
        constraints = _constraints(spec)
        text = spec.description + (f' ({constraints})' if constraints else '')
        lines += textwrap.wrap(text, 99, initial_indent='    # ', subsequent_indent='    # ')
        lines.append(f'    {spec.name}: {yaml_value(spec.default)}')
    return '\n'.join(lines) + '\n'


def _short_type(msgtype: str) -> str:
    package, _, name = msgtype.split('/')
    return f'{package}/{name}'


def parameters_markdown() -> str:
    """The full parameter table (docs/parameters.md): default, accepted values, description."""
    rows = ['| parameter | default | values | description |', '|---|---|---|---|']
    for spec in PARAMETERS:
        rows.append(f'| `{spec.name}` | `{yaml_value(spec.default)}` | {_constraints(spec)} | '
                    f'{spec.description} |')
    return '\n'.join(rows)


def parameters_brief_markdown() -> str:
    """The README's parameter table: name, default and the description's first clause."""
    groups = []  # [specs sharing a row]
    for spec in PARAMETERS:
        if spec.joins_previous and groups:
            groups[-1].append(spec)
        else:
            groups.append([spec])
    rows = ['| parameter | default | meaning |', '|---|---|---|']
    for group in groups:
        names = ', '.join(f'`{spec.name}`' for spec in group)
        defaults = ' / '.join(dict.fromkeys(f'`{yaml_value(spec.default)}`' for spec in group))
        rows.append(f'| {names} | {defaults} | {group[0].summary} |')
    return '\n'.join(rows + ['', 'Details: [docs/parameters.md](docs/parameters.md).'])


def topics_markdown() -> str:
    """The README's topic table: inputs, outputs (`~/` = under the node's name), diagnostics."""
    rows = ['| topic | type | content |', '|---|---|---|']
    for name, msgtype, description in INPUT_TOPICS:
        rows.append(f'| `{name}` (in) | {_short_type(msgtype)} | {description} |')
    for topic in OUTPUT_TOPICS:
        if topic.name.startswith('right/'):
            continue  # one row with its left twin
        name, description = topic.name, topic.description
        if name.startswith('left/'):
            name = name.replace('left/', '{left,right}/')
            description = description.replace('left', 'left (right)')
        rows.append(f'| `~/{name}` | {_short_type(topic.msgtype)} | {description} |')
    rows.append('| `{}` | {} | {} |'.format(DIAGNOSTICS[0], _short_type(DIAGNOSTICS[1]),
                                           DIAGNOSTICS[2]))
    depths = sorted({topic.depth for topic in OUTPUT_TOPICS})
    return '\n'.join(rows) + ('\n\nInputs: QoS as the parameter `qos`. Outputs: reliable, '
                              f'volatile, depth {", ".join(map(str, depths))}.')


README_TABLES = {'parameters': parameters_brief_markdown, 'topics': topics_markdown,
                 'parameters-full': parameters_markdown}
DOC_TABLES = {'README.md': ('parameters', 'topics'), 'docs/parameters.md': ('parameters-full',)}


def readme_table_span(text: str, table: str) -> tuple[int, int] | None:
    """(start, end) of the text between the README's marker lines of `table`, or None."""
    match = re.search(f'<!-- {table}:begin -->\n(.*?)<!-- {table}:end -->', text, re.S)
    return None if match is None else match.span(1)


def readme_block(table: str) -> str:
    """What belongs between the marker lines of `table`: the table, with a blank line around."""
    return f'\n{README_TABLES[table]()}\n\n'


def with_readme_tables(text: str) -> str:
    """`text` with every marked table replaced by the generated one."""
    for table in README_TABLES:
        span = readme_table_span(text, table)
        if span is not None:
            text = text[:span[0]] + readme_block(table) + text[span[1]:]
    return text


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='python -m ihoi_ros.interface',
                                     description=__doc__.split('\n\n')[0])
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument('--yaml', action='store_true', help='print config/ihoi.yaml')
    group.add_argument('--markdown', choices=tuple(README_TABLES),
                       help='print one of the generated tables')
    group.add_argument('--readme', metavar='PATH',
                       help='rewrite the tables between the marker lines of this file '
                       '(README.md, docs/parameters.md)')
    args = parser.parse_args(argv)
    if args.yaml:
        sys.stdout.write(parameters_yaml())
    elif args.markdown:
        print(README_TABLES[args.markdown]())
    else:
        with open(args.readme, encoding='utf-8') as file:
            text = file.read()
        new_text = with_readme_tables(text)
        with open(args.readme, 'w', encoding='utf-8') as file:
            file.write(new_text)
        if new_text == text and not any(readme_table_span(text, t) for t in README_TABLES):
            print(f'{args.readme}: no table markers (<!-- NAME:begin --> / <!-- NAME:end -->, '
                  f'NAME one of {", ".join(README_TABLES)})', file=sys.stderr)
            return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
