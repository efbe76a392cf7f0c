"""The full `ihoi` command: the core subcommands (ihoi_core.cli) plus `bag` and `play`.

The core never imports ROS, so the subcommands that need rclpy or rosbags live here and import
them only when they run; `ihoi reconstruct` and `ihoi bench` work as in ihoi_core.cli.
"""
from __future__ import annotations

import argparse
import signal
import sys

from ihoi_core.cli import (add_detector_args, add_pipeline_args, add_video_args, build_pipeline,
                           make_parser, pipeline_settings)
from ihoi_ros.bag_io import BagError  # no rclpy or rosbags import at module level


def _add_bag_parser(sub) -> None:
    p = sub.add_parser('bag', help='every frame of a rosbag2 -> a rosbag2 with the results',
                       description='Run the pipeline on every frame of a rosbag2 (sqlite3 or '
                       'MCAP; Image or CompressedImage) and write a new rosbag2 with the input '
                       'topics plus the live node\'s output topics. An existing output is '
                       'refused unless --overwrite (runs never resume or append).')
    p.add_argument('input', help='rosbag2 folder, or a .db3 / .mcap file')
    p.add_argument('-o', '--output', required=True, help='rosbag2 folder to create')
    add_bag_io_args(p)
    p.add_argument('--export', default='', metavar='DIR',
                   help='also write per-frame files: meshes, result.json, overlay.png')
    p.add_argument('--no-debug-image', action='store_true',
                   help='leave out /<node-name>/debug_image (the overlay; the biggest topic)')
    p.add_argument('--overwrite', action='store_true',
                   help='delete an earlier output (and --export folder) first')
    add_detector_args(p)
    add_pipeline_args(p)
    add_video_args(p)
    p.set_defaults(func=cmd_bag)


def add_bag_io_args(parser: argparse.ArgumentParser) -> None:
    """The flags `ihoi bag` and `ihoi batch` share: which topics (depth included), the meshes'
    format, the output storage and topic names, and what a frame that cannot be decoded does."""
    parser.add_argument('--image-topic', default='',
                        help="Image or CompressedImage topic (default: the bag's only one)")
    parser.add_argument('--camera-info-topic', default=None,
                        help="CameraInfo topic (default: <image namespace>/camera_info or the "
                        "bag's only one; '' = none, use --fx ... or the default intrinsics)")
    parser.add_argument('--mesh-format', choices=('ply', 'glb'), default='ply',
                        help='format of the per-frame meshes')
    parser.add_argument('--storage', choices=('sqlite3', 'mcap'), default='',
                        help="output bag storage (default: the input's)")
    parser.add_argument('--node-name', default='ihoi_node',
                        help="output topics are /<node-name>/..., like the live node's")
    parser.add_argument('--skip-bad-frames', action='store_true',
                        help='skip frames that cannot be decoded instead of ending the bag')
    parser.add_argument('--depth-topic', default='',
                        help="aligned depth Image topic (16UC1 mm, 32FC1 m); '' = RGB only")
    parser.add_argument('--depth-scale', type=float, default=0.0,
                        help='metres per depth unit (0: by encoding)')
    parser.add_argument('--depth-tolerance-s', type=float, default=0.02,
                        help='largest stamp difference between a frame and its depth image')


def _add_play_parser(sub) -> None:
    p = sub.add_parser('play', help='publish a rosbag2 with its recorded timing (no ros2 CLI)',
                       description='Publish the messages of a rosbag2 on their topics with '
                       'their recorded timing, for testing ihoi_node without a ROS install.')
    p.add_argument('input', help='rosbag2 folder, or a .db3 / .mcap file')
    p.add_argument('--rate', type=float, default=1.0, help='playback speed factor')
    p.add_argument('--loop', action='store_true', help='start again at the end, until Ctrl-C')
    p.add_argument('--topics', nargs='+', default=None, help='only these topics')
    p.add_argument('--decompress', action='store_true',
                   help='also publish each CompressedImage topic <t>/compressed decoded as a '
                   'rgb8 Image on <t> (ihoi_node subscribes to Image)')
    p.add_argument('--wait', type=float, default=5.0,
                   help='seconds to wait for subscribers before the first message')
    p.set_defaults(func=cmd_play)


def cmd_bag(args) -> int:
    from ihoi_ros.bag_process import BagProcessConfig, process_bag
    config = BagProcessConfig(
        input=args.input, output=args.output, image_topic=args.image_topic,
        camera_info_topic=args.camera_info_topic, node_name=args.node_name,
        storage=args.storage, export_dir=args.export, mesh_format=args.mesh_format,
        debug_image=not args.no_debug_image, skip_bad_frames=args.skip_bad_frames,
        overwrite=args.overwrite, fx=args.fx or 0.0, fy=args.fy or 0.0, cx=args.cx or 0.0,
        cy=args.cy or 0.0, depth_topic=args.depth_topic, depth_scale=args.depth_scale,
        depth_tolerance_s=args.depth_tolerance_s)
    pipeline = build_pipeline(args)
    signal.signal(signal.SIGTERM, _raise_keyboard_interrupt)  # close the output bag on SIGTERM
    try:
        summary = process_bag(config, pipeline,
                              video_config=pipeline_settings(args).video_config())
    finally:
        pipeline.close()
    for note in summary.notes:
        print(f'note: {note}', file=sys.stderr)
    print(summary.text())
    return {'complete': 0, 'interrupted': 130}.get(summary.status, 1)


def cmd_play(args) -> int:
    from ihoi_ros.bag_play import play_main
    return play_main(args.input, rate=args.rate, loop=args.loop, topics=args.topics,
                     decompress=args.decompress, wait_s=args.wait)


def _raise_keyboard_interrupt(signum, frame):
    raise KeyboardInterrupt


def register(subparsers) -> None:
    """Add `bag`, `batch` and `play` to an `ihoi` parser's subcommands."""
    from ihoi_ros.batch import add_parser as add_batch_parser
    _add_bag_parser(subparsers)
    add_batch_parser(subparsers)
    _add_play_parser(subparsers)


def full_parser() -> argparse.ArgumentParser:
    """The core parser with `bag` and `play` added."""
    return make_parser(extra=(register,))


def main(argv: list[str] | None = None) -> int:
    args = full_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (FileNotFoundError, FileExistsError, ValueError, BagError) as err:  # one clear line
        print(f'ihoi {args.command}: error: {err}', file=sys.stderr)
        return 1


if __name__ == '__main__':
    sys.exit(main())
