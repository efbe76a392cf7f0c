"""`ihoi eval`, `eval-refine`, `eval-refine-truth` and `eval-ceiling`: register() adds them to
the top CLI's subparsers (ihoi_core/cli.py)."""
from __future__ import annotations

from pathlib import Path

from ihoi_core.fusion import METHODS, FusionConfig
from ihoi_core.sdf.config import replace_fields


def register(subparsers) -> None:
    """Add the eval, eval-refine, eval-refine-truth and eval-ceiling commands to an
    argparse subparsers object."""
    e = subparsers.add_parser('eval', help='evaluate object reconstruction (F-score, CD, IV)')
    e.add_argument('data', type=Path, help='dataset folder (manifest.json and shards)')
    e.add_argument('--split', action='append', help='split(s) to evaluate (default: test); '
                   'repeat for e.g. the held-out families split')
    e.add_argument('-o', '--out', type=Path, required=True, help='report folder')
    e.add_argument('--weights', type=Path, help='ours (default: the shipped weights)')
    e.add_argument('--ablation-none', type=Path, help="weights of the 'none' ablation")
    e.add_argument('--ablation-raw-pose', type=Path, help="weights of the 'raw_pose' ablation")
    e.add_argument('--compare', action='append', default=[], metavar='NAME=WEIGHTS',
                   help="also score another weights file, e.g. 'v1=ihoi_core/weights/ihoi_sdf.pt' "
                        '(method NAME; paired ratios of ours to it)')
    e.add_argument('--max-samples', type=int, default=500, help='per split')
    e.add_argument('--conditions', nargs='*', help='subset of true noise0.5 noise1 noise1.5 '
                   'mediapipe mediapipe_known_size (default: all)')
    e.add_argument('--seed', type=int, default=0)
    e.add_argument('--threads', type=int, default=2, help='torch threads (with --workers 1)')
    e.add_argument('--band-factor', type=float, default=0.5,
                   help='meshing band of every model (InferenceConfig.band_factor); the default '
                   '0.5 is exact for a true SDF, fair to every variant; the shipped default 0.1 '
                   'is faster and measured equal for ours')
    e.add_argument('--max-gap-to-hand-m', type=float, default=None,
                   help='keep only the mesh pieces within this distance of the conditioning '
                   "hand, for every model (InferenceConfig.max_gap_to_hand_m; default: the "
                   'shipped setting)')
    e.add_argument('--inference-variant', action='append', default=[], metavar='NAME:K=V,...',
                   help="also score ours with these InferenceConfig fields changed, e.g. "
                        "'pts12k:max_points=12000' (method NAME; paired ratios to ours)")
    _add_workers_argument(e)
    e.set_defaults(func=_eval)

    r = subparsers.add_parser('eval-refine', help='hand and object before/after test-time '
                              'refinement (EPE, intersection, contact, F-score)')
    _add_report_arguments(r)
    r.add_argument('--weights', type=Path, help='default: the shipped weights')
    _add_refine_arguments(r)
    r.add_argument('--no-simulation', action='store_true',
                   help='skip the pybullet simulation displacement (faster)')
    r.add_argument('--threads', type=int, default=2)
    r.set_defaults(func=_eval_refine)

    t = subparsers.add_parser('eval-refine-truth', help='refinement and simulation with the true '
                              'object: what the simulation metric can show (no network)')
    _add_report_arguments(t)
    _add_refine_arguments(t)
    _add_workers_argument(t)
    t.set_defaults(func=_eval_refine_truth)

    c = subparsers.add_parser('eval-ceiling', help="camera-frame scores of the true shape placed "
                              "by the noisy hand pose (what the wrist's error alone costs)")
    _add_report_arguments(c)
    c.add_argument('--max-samples', type=int, default=520)
    c.add_argument('--conditions', nargs='+', help='default: all of ihoi eval')
    c.add_argument('--seed', type=int, default=0)
    c.set_defaults(func=_eval_ceiling)

    v = subparsers.add_parser('eval-video', help='tracks, smoothing and object fusion on '
                              'rendered sequences (ihoi data sequence; docs/video.md)')
    v.add_argument('sequences', nargs='+', type=Path, help='.npz files of ihoi data sequence')
    v.add_argument('-o', '--out', type=Path, help='write the report JSON here')
    v.add_argument('--checkpoint', default=None,
                   help="object weights (default: the shipped ones, 'rgbd' with --depth)")
    v.add_argument('--depth', action='store_true',
                   help="RGB-D: each frame's depth through the sensor model, into the pipeline")
    v.add_argument('--min-cutoff-hz', type=float, default=None, help='One Euro min cutoff')
    v.add_argument('--beta', type=float, default=None, help='One Euro beta')
    v.add_argument('--no-fusion', action='store_true', help='per-frame objects only')
    v.add_argument('--mesh-every', type=int, default=None,
                   help='mesh the fused grid every N frames (object_async meshes every run: 1)')
    v.add_argument('--fusion-method', choices=METHODS, default=None,
                   help=f"how a grasp's grids are fused (default {FusionConfig.method!r})")
    v.set_defaults(func=_eval_video)
    from ihoi_core.evaluation.rgbd import register as register_rgbd
    register_rgbd(subparsers)


def _add_report_arguments(parser) -> None:
    """DATA, --split and -o of the one-split reports (eval-refine, eval-refine-truth,
    eval-ceiling)."""
    parser.add_argument('data', type=Path, help='dataset folder (manifest.json and shards)')
    parser.add_argument('--split', default='test', help='split to evaluate')
    parser.add_argument('-o', '--out', type=Path, required=True, help='report folder')


def _add_workers_argument(parser) -> None:
    """--workers of the commands that can spread their samples over processes."""
    parser.add_argument('--workers', type=int, default=1,
                        help='processes running samples in parallel, one torch thread each')


def _add_refine_arguments(parser) -> None:
    """The samples, pose level, seed and RefineConfig overrides of eval-refine and
    eval-refine-truth."""
    parser.add_argument('--max-samples', type=int, default=100)
    parser.add_argument('--level', default='1.0', choices=('0.5', '1.0', '1.5', 'mediapipe'),
                        help='pose noise, multiple of the measured MediaPipe-fit error, or '
                        "'mediapipe': condition on MediaPipe's own fits")
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--iterations', type=int, help='refinement steps (default: RefineConfig)')
    parser.add_argument('--lr', type=float, help='refinement step size (default: RefineConfig)')
    parser.add_argument('--max-points', type=int,
                        help='hand surface points per step (default: RefineConfig)')
    parser.add_argument('--optimize-wrist', action='store_true', default=None,
                        help='also refine the wrist rotation and translation')
    parser.add_argument('--tau-mm', type=float, help='contact points nearer than this to the '
                        'object are pulled onto it (default: RefineConfig)')
    parser.add_argument('--w-penetration', type=float, help='default: RefineConfig')
    parser.add_argument('--w-contact', type=float, help='default: RefineConfig')
    parser.add_argument('--w-keypoints', type=float, help='default: RefineConfig')
    parser.add_argument('--contact-depth-mm', type=float,
                        help='depth finger pads may press into the object (default: RefineConfig)')
    parser.add_argument('--max-change-rad', type=float,
                        help='trust region of each articulation parameter (default: RefineConfig)')


def _refine_level(args) -> float | str:
    """--level as the evaluations take it: a noise multiple, or 'mediapipe'."""
    return args.level if args.level == 'mediapipe' else float(args.level)


def _refine_config(args):
    """The RefineConfig of the refine arguments (unset ones: the defaults)."""
    from ihoi_core.refine import RefineConfig
    return replace_fields(RefineConfig(), iterations=args.iterations, lr=args.lr,
                          max_points=args.max_points, optimize_wrist=args.optimize_wrist,
                          w_penetration=args.w_penetration, w_contact=args.w_contact,
                          w_keypoints=args.w_keypoints,
                          tau_m=None if args.tau_mm is None else args.tau_mm / 1000.0,
                          contact_depth_m=(None if args.contact_depth_mm is None
                                           else args.contact_depth_mm / 1000.0),
                          max_change_rad=args.max_change_rad)


def _inference_variant(text: str) -> tuple[str, dict]:
    """'pts12k:max_points=12000,band_factor=0.1' -> ('pts12k', {'max_points': 12000, ...})."""
    name, _, items = text.partition(':')
    changes = {}
    for item in filter(None, items.split(',')):
        key, _, value = item.partition('=')
        changes[key] = float(value) if '.' in value else int(value)
    if not name or not changes:
        raise SystemExit(f'--inference-variant {text!r}: expected NAME:KEY=VALUE,...')
    return name, changes


def _chosen_conditions(requested: list[str] | None) -> list[str]:
    """The --conditions of ihoi eval and eval-ceiling, checked; default: all of them."""
    from ihoi_core.evaluation.evaluate import CONDITIONS
    conditions = requested or list(CONDITIONS)
    unknown = set(conditions) - set(CONDITIONS)
    if unknown:
        raise SystemExit(f'unknown conditions {sorted(unknown)}; choose from {CONDITIONS}')
    return conditions


def _eval(args) -> int:
    import torch

    from ihoi_core.evaluation.evaluate import evaluate
    from ihoi_core.sdf import SHIPPED_WEIGHTS
    from ihoi_core.sdf.object_model import SDFObjectModel
    torch.set_num_threads(args.threads)
    from ihoi_core.sdf.config import InferenceConfig
    inference = replace_fields(InferenceConfig(band_factor=args.band_factor),
                               max_gap_to_hand_m=args.max_gap_to_hand_m)
    models = {'ours': SDFObjectModel(args.weights or SHIPPED_WEIGHTS, inference)}
    if args.ablation_none:
        models['none'] = SDFObjectModel(args.ablation_none, inference)
    if args.ablation_raw_pose:
        models['raw_pose'] = SDFObjectModel(args.ablation_raw_pose, inference)
    for text in args.compare:
        name, sep, path = text.partition('=')
        if not sep or not name or not path or name in models:
            raise SystemExit(f'--compare takes NAME=WEIGHTS with a new NAME, got {text!r}')
        models[name] = SDFObjectModel(Path(path), inference)
    for text in args.inference_variant:
        name, changes = _inference_variant(text)
        models[name] = SDFObjectModel(args.weights or SHIPPED_WEIGHTS,
                                      replace_fields(inference, **changes))
    conditions = _chosen_conditions(args.conditions)
    evaluate(args.data, args.out, models, args.split or ['test'], conditions, args.max_samples,
             args.seed, workers=args.workers)
    print(f'report: {args.out / "report.md"}')
    return 0


def _eval_refine(args) -> int:
    import torch

    from ihoi_core.sdf import SHIPPED_WEIGHTS
    from ihoi_core.sdf.object_model import SDFObjectModel
    from ihoi_core.evaluation.refine_eval import evaluate_refinement
    torch.set_num_threads(args.threads)
    model = SDFObjectModel(args.weights or SHIPPED_WEIGHTS)
    config = _refine_config(args)
    evaluate_refinement(args.data, args.out, model, args.split, args.max_samples,
                        _refine_level(args),
                        config=config, seed=args.seed, simulate=not args.no_simulation)
    print((args.out / 'refine_report.md').read_text())
    return 0


def _eval_refine_truth(args) -> int:
    import torch

    from ihoi_core.evaluation.refine_truth import evaluate_refinement_truth
    torch.set_num_threads(1)  # the shipped report's setting (the simulation is chaotic)
    evaluate_refinement_truth(args.data, args.out, args.split, args.max_samples,
                              _refine_level(args),
                              config=_refine_config(args), seed=args.seed,
                              workers=args.workers)
    print((args.out / 'refine_truth.md').read_text())
    return 0


def _eval_video(args) -> int:
    from dataclasses import replace

    from ihoi_core.evaluation.video import evaluate_sequences, format_report, write_report
    from ihoi_core.settings import PipelineSettings
    settings = PipelineSettings(fuse_object=not args.no_fusion)
    if args.min_cutoff_hz is not None:
        settings = replace(settings, smoothing_min_cutoff_hz=args.min_cutoff_hz)
    if args.beta is not None:
        settings = replace(settings, smoothing_beta=args.beta)
    checkpoint = args.checkpoint if args.checkpoint is not None else \
        ('rgbd' if args.depth else '')
    video_config = settings.video_config()
    fusion = {key: value for key, value in (('mesh_every', args.mesh_every),
                                            ('method', args.fusion_method)) if value is not None}
    video_config = replace(video_config, fusion=replace(video_config.fusion, **fusion))
    report = evaluate_sequences(args.sequences, video_config, checkpoint, depth=args.depth)
    report['settings'] = {'smoothing_min_cutoff_hz': settings.smoothing_min_cutoff_hz,
                          'smoothing_beta': settings.smoothing_beta,
                          'fuse_object': settings.fuse_object, 'depth': args.depth,
                          'checkpoint': checkpoint,
                          'mesh_every': video_config.fusion.mesh_every,
                          'fusion_method': video_config.fusion.method}
    print(format_report(report))
    if args.out:
        write_report(report, args.out)
    return 0


def _eval_ceiling(args) -> int:
    from ihoi_core.evaluation.ceiling import evaluate_ceiling
    conditions = _chosen_conditions(args.conditions)
    evaluate_ceiling(args.data, args.out, args.split, conditions, args.max_samples, args.seed)
    print((args.out / 'ceiling.md').read_text())
    return 0

