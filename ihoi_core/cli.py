"""The `ihoi` command: reconstruct images, benchmark, and the data/model/bag tools."""
from __future__ import annotations

import argparse
import json
import math
import re
import sys
from dataclasses import fields, replace
from pathlib import Path

from ihoi_core.object_loading import MESH_RESOLUTIONS
from ihoi_core.settings import HAND_CHOICES, PipelineSettings

_DEFAULTS = PipelineSettings()


def add_camera_args(parser: argparse.ArgumentParser) -> None:
    """--fx, --fy, --cx, --cy: intrinsics for images without a CameraInfo."""
    group = parser.add_argument_group(
        'camera intrinsics (one focal length serves both axes; default: focal length = the '
        'longer image side, centred)')
    for name in ('fx', 'fy', 'cx', 'cy'):
        group.add_argument(f'--{name}', type=float, default=None, help=f'{name} in pixels')


def add_pipeline_args(parser: argparse.ArgumentParser) -> None:
    """The PipelineSettings flags (but --max-hands and --tracking) and the camera flags."""
    parser.add_argument('--hand', choices=HAND_CHOICES, default=_DEFAULTS.hand,
                        help='which hands get an object: all (each its own), or only the '
                             'largest, the largest right or the largest left')
    parser.add_argument('--checkpoint', default=_DEFAULTS.checkpoint,
                        help="object model weights: '' = shipped weights, 'rgbd' = the shipped "
                             "RGB-D model (with --depth), 'none' = hands only")
    parser.add_argument('--refine', action='store_true',
                        help='test-time refinement of the hand against the object (slower)')
    parser.add_argument('--refine-iterations', type=int, default=_DEFAULTS.refine_iterations,
                        help='iteration budget of the refinement (Adam steps)')
    parser.add_argument('--mesh-resolution', type=int, default=_DEFAULTS.mesh_resolution,
                        choices=MESH_RESOLUTIONS,
                        help='finest marching-cubes grid of the object mesh, cells per side')
    parser.add_argument('--hand-length-m', type=float, default=_DEFAULTS.hand_length_m,
                        help="the operator's hand length, wrist crease to middle fingertip, in "
                             "metres (the node's hand_length_m), instead of MediaPipe's size "
                             'estimate; 0 (default) = estimated from the image')
    parser.add_argument('--torch-threads', type=int, default=_DEFAULTS.torch_threads,
                        help='torch intra-op threads of the object stage (0 = torch default)')
    add_camera_args(parser)


def add_detector_args(parser: argparse.ArgumentParser) -> None:
    """--max-hands and --tracking, for frames in order (a bag, a repeated bench image)."""
    parser.add_argument('--max-hands', type=int, default=_DEFAULTS.max_hands,
                        choices=(1, 2, 3, 4),
                        help='hands MediaPipe looks for per frame (the node\'s max_hands)')
    parser.add_argument('--tracking', action='store_true',
                        help="MediaPipe's video mode, as the node's tracking parameter: hands "
                             'are followed from frame to frame (frames in order)')
    parser.add_argument('--hand-search-budget-ms', type=float,
                        default=_DEFAULTS.hand_search_budget_ms,
                        help='time a second MediaPipe pass on image tiles may add when no hand '
                             'or only a small one was found (0 = off; off with --tracking)')


def add_video_args(parser: argparse.ArgumentParser) -> None:
    """Track ids, smoothing and object fusion over frames in order (video.py; the node's
    tracks, smoothing, smoothing_min_cutoff_hz, smoothing_beta, fuse_object)."""
    group = parser.add_argument_group('over frames (docs/video.md)')
    on_off = argparse.BooleanOptionalAction
    group.add_argument('--tracks', action=on_off, default=_DEFAULTS.tracks,
                       help='track ids as Marker ids and on ~/hand_tracks (needed by the next)')
    group.add_argument('--smoothing', action=on_off, default=_DEFAULTS.smoothing,
                       help="One Euro smoothing of each track's joints, wrist and scale")
    group.add_argument('--smoothing-min-cutoff-hz', type=float,
                       default=_DEFAULTS.smoothing_min_cutoff_hz,
                       help='One Euro cutoff at rest: lower = smoother, more lag')
    group.add_argument('--smoothing-beta', type=float, default=_DEFAULTS.smoothing_beta,
                       help='One Euro cutoff rise with speed: higher = less lag in motion')
    group.add_argument('--fuse-object', action=on_off, default=_DEFAULTS.fuse_object,
                       help="fuse each track's object over a steady grasp")


def pipeline_settings(args: argparse.Namespace) -> PipelineSettings:
    """The PipelineSettings of parsed flags; the flags a command lacks keep their defaults."""
    return PipelineSettings(**{item.name: getattr(args, item.name)
                               for item in fields(PipelineSettings) if hasattr(args, item.name)})


def intrinsics_for(args: argparse.Namespace, width: int, height: int):
    """The CameraIntrinsics the camera flags give for a width x height image."""
    from ihoi_core.types import CameraIntrinsics
    return CameraIntrinsics.from_values(width, height, args.fx, args.fy, args.cx, args.cy)


def build_pipeline(args: argparse.Namespace):
    """Pipeline from the flags; raises FileNotFoundError/ValueError with a message."""
    from ihoi_core.settings import build_pipeline as build
    return build(pipeline_settings(args))


def cmd_reconstruct(args) -> int:
    from ihoi_core.export import result_to_dict, write_result_meshes
    from ihoi_core.image_io import read_image_rgb
    from ihoi_core.overlay import draw_overlay
    from ihoi_core.types import InputError
    if args.depth and len(args.depth) != len(args.images):
        print(f'--depth: {len(args.depth)} files for {len(args.images)} images', file=sys.stderr)
        return 2
    pipeline = build_pipeline(args)
    out_root = Path(args.output)
    failures = 0
    for index, name in enumerate(args.images):
        out = out_root / Path(name).stem
        if len(args.images) != len({Path(n).stem for n in args.images}):
            out = out_root / f'{index:04d}_{Path(name).stem}'
        try:
            image = read_image_rgb(name)
            depth = _depth_or_none(args.depth[index], args.depth_scale) if args.depth else None
            intrinsics = intrinsics_for(args, image.shape[1], image.shape[0])
            result = (pipeline(image, intrinsics) if depth is None
                      else pipeline(image, intrinsics, depth=depth))
        except (InputError, OSError) as err:
            print(f'{name}: skipped: {err}', file=sys.stderr)
            failures += 1
            continue
        out.mkdir(parents=True, exist_ok=True)
        for stale in out.glob('*.ply'):  # an earlier run's meshes must not pass for this one's
            if re.fullmatch(r'(hand|object)(_\d+)?\.ply', stale.name):
                stale.unlink()
        write_result_meshes(out, result)
        draw = draw_overlay(image, result)
        import cv2
        cv2.imwrite(str(out / 'overlay.png'), draw[..., ::-1])
        summary = result_to_dict(result)
        summary['image'] = str(name)
        (out / 'result.json').write_text(json.dumps(summary, indent=1))
        found = '; '.join(f'{item.hand.handedness} hand, reprojection '
                          f'{item.hand.reprojection_error_px:.1f} px, '
                          f"{'placed by depth, ' if item.hand.depth_used else ''}"
                          f'object: {item.status}'
                          for item in result.objects) or 'no hand'
        print(f'{name}: {found}; {result.timings_ms["total"]:.0f} ms -> {out}')
        for problem in result.problems:
            print(f'{name}: {problem}', file=sys.stderr)
    pipeline.close()
    return 1 if failures == len(args.images) else 0


def _depth_or_none(path: str, depth_scale: float):
    """The depth image of --depth, or None (RGB only) with a warning when it is unusable."""
    from ihoi_core.depth import load_depth_file
    from ihoi_core.types import InputError
    try:
        return load_depth_file(path, depth_scale)
    except InputError as err:
        print(f'{path}: depth not used, RGB only: {err}', file=sys.stderr)
        return None


def cmd_bench(args) -> int:
    from ihoi_core.bench import run_bench
    if args.compare:
        return _bench_interleaved(args)
    if args.stream_hz:
        from ihoi_core.bench import run_stream
        for mode, f in run_stream(build_pipeline(args), args.image, rate_hz=args.stream_hz
                                  ).items():
            age = '' if math.isnan(f['object_age_ms']) else \
                f", object shape {f['object_age_ms']:.0f} ms old"
            print(f"{mode:<12} {f['hz']:.1f} frames/s, end to end median {f['median_ms']:.0f} "
                  f"ms, p90 {f['p90_ms']:.0f} ms ({f['frames']} frames){age}")
        return 0
    if args.depth is not None:
        return _bench_depth(args)
    report = run_bench(build_pipeline(args), args.image, args.repeats)
    print(report.table())
    if args.json:
        Path(args.json).write_text(json.dumps(report.to_dict(), indent=1))
        print(f'wrote {args.json}')
    return 0


def _bench_depth(args) -> int:
    from ihoi_core.bench import (DEPTH_IMAGE, DEPTH_SAMPLE, depth_bench_table,
                                 depth_sample_intrinsics, run_depth_bench)
    from ihoi_core.depth import load_depth_file
    from ihoi_core.image_io import read_image_rgb
    if args.depth:
        if not args.image:
            raise SystemExit('ihoi bench: --depth DEPTH needs the --image it is aligned to')
        image_path, depth_path = args.image, args.depth
        image = read_image_rgb(image_path)
        intrinsics = intrinsics_for(args, image.shape[1], image.shape[0])
    else:  # the bundled render and its depth, with the intrinsics that rendered them
        image_path, depth_path = str(DEPTH_IMAGE), str(DEPTH_SAMPLE)
        image, intrinsics = read_image_rgb(image_path), depth_sample_intrinsics()
    depth = load_depth_file(depth_path, args.depth_scale)
    reports = run_depth_bench(build_pipeline(args), image, image_path, depth, intrinsics,
                              args.repeats)
    print(depth_bench_table(reports))
    if args.json:
        Path(args.json).write_text(json.dumps(
            {'depth': depth_path, **{mode: r.to_dict() for mode, r in reports.items()}},
            indent=1))
        print(f'wrote {args.json}')
    return 0


def _bench_interleaved(args) -> int:
    from ihoi_core.bench import (interleaved_table, parse_variant, run_interleaved,
                                 start_busy_processes, stop_busy_processes)
    try:
        variants = [parse_variant(text) for text in args.compare]
    except ValueError as error:
        raise SystemExit(f'ihoi bench: {error}') from None
    variants = [v if v.busy is not None else replace(v, busy=args.busy) for v in variants]
    pipeline = build_pipeline(args)
    count = max(v.busy for v in variants)
    busy = start_busy_processes(count)
    try:
        reports = run_interleaved(pipeline, variants, args.image, args.repeats,
                                  busy_processes=busy)
    finally:
        stop_busy_processes(busy)
    print(interleaved_table(reports, count))
    if args.json:
        Path(args.json).write_text(json.dumps(
            {'busy': count, 'variants': {n: r.to_dict() for n, r in reports.items()}},
            indent=1))
        print(f'wrote {args.json}')
    return 0


def add_depth_scale_arg(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--depth-scale', type=float, default=0.0,
                        help='metres per depth unit (0: 0.001 for 16-bit, 1 for float)')


def make_parser(extra: tuple = ()) -> argparse.ArgumentParser:
    """The `ihoi` parser; each of `extra` is called with the subcommands to add its own."""
    parser = argparse.ArgumentParser(prog='ihoi', description=__doc__)
    sub = parser.add_subparsers(dest='command', required=True)
    p = sub.add_parser('reconstruct', help='hand and object from images -> PLY, overlay, JSON')
    p.add_argument('images', nargs='+', help='image files (jpg, png, ...)')
    p.add_argument('-o', '--output', required=True, help='output folder (one subfolder per image)')
    p.add_argument('--depth', nargs='+', default=[], metavar='DEPTH',
                   help='aligned depth per image, in order: 16-bit PNG (mm), .npy or .exr (m)')
    add_depth_scale_arg(p)
    add_pipeline_args(p)
    p.set_defaults(func=cmd_reconstruct)
    p = sub.add_parser('bench', help='per-stage latency on the embedded sample image')
    p.add_argument('--image', default='', help='image to time instead of the embedded sample')
    p.add_argument('--repeats', type=int, default=30, help='timed runs after 3 warm-up runs')
    p.add_argument('--json', default='', help='also write the figures to this JSON file')
    p.add_argument('--compare', nargs='+', default=[], metavar='VARIANT',
                   help="time variants against each other, interleaved in this process: each "
                        "'KEY=VALUE,...' with KEY threads, busy (busy-loop processes beside) or "
                        'an InferenceConfig field (coarse_resolution, levels, band_factor, '
                        "max_points, chunk_size, compile_query); '' = the settings as given")
    p.add_argument('--stream-hz', type=float, default=0.0,
                   help='a camera at this rate instead: sequential against overlapped stages '
                        '(hands of the next frame beside the object of this one), 4 x 5 s each')
    p.add_argument('--depth', nargs='?', const='', default=None, metavar='DEPTH',
                   help='time RGB-only against RGB-D, alternating: with DEPTH, the aligned depth '
                        'of --image (16-bit PNG mm, .npy or .exr m; the camera flags give the '
                        'intrinsics); alone, the bundled render demo_hand.png and its depth')
    add_depth_scale_arg(p)
    p.add_argument('--busy', type=int, default=0,
                   help='with --compare: busy-loop processes beside the variants that do not '
                        'say busy=N (contention)')
    add_detector_args(p)
    add_pipeline_args(p)
    p.set_defaults(func=cmd_bench)
    from ihoi_core.data import cli as data_cli  # data generate / preview / bench
    from ihoi_core.evaluation import cli as evaluation_cli  # eval, eval-refine(-truth), -ceiling
    from ihoi_core.training import cli as training_cli  # train
    data_cli.register(sub)
    training_cli.register(sub)
    evaluation_cli.register(sub)
    for register in extra:
        register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = make_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (FileNotFoundError, ValueError) as err:  # missing weights, bad flags: one clear line
        print(f'ihoi {args.command}: error: {err}', file=sys.stderr)
        return 1


if __name__ == '__main__':
    sys.exit(main())
