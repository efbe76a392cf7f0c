"""`ihoi train`: register() adds it to the top CLI's subparsers (ihoi_core/cli.py)."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from ihoi_core.sdf.config import CONDITIONINGS, ModelConfig, TrainConfig, replace_fields


def register(subparsers) -> None:
    """Add the train command to an argparse subparsers object."""
    t = subparsers.add_parser('train', help='train the object SDF model (resumable)',
                              description='Train the SDF model from scratch on a dataset '
                              'folder; rerun the same command to resume from '
                              'OUT/checkpoints/latest.pt.')
    t.add_argument('data', type=Path, help='dataset folder (manifest.json and shards)')
    t.add_argument('-o', '--out', type=Path, required=True, help='run folder')
    t.add_argument('--conditioning', choices=CONDITIONINGS, default='joints',
                   help="'joints' (ours), 'none' or 'raw_pose' (the ablations)")
    t.add_argument('--iterations', type=int, help='total iterations (default from TrainConfig)')
    t.add_argument('--minutes', type=float, help='wall-clock budget of this run, minutes')
    t.add_argument('--batch-size', type=int)
    t.add_argument('--points', type=int, help='query points per image per iteration')
    t.add_argument('--lr', type=float, help='peak learning rate')
    t.add_argument('--seed', type=int)
    t.add_argument('--threads', type=int)
    t.add_argument('--checkpoint-every', type=int)
    t.add_argument('--articulation-jitter', type=float,
                   help='Gaussian noise on each articulation parameter, radians '
                   '(default AugmentConfig.articulation_sigma_rad)')
    t.add_argument('--scale-mp-targets', action='store_true',
                   help="RGB models: scale the object of a MediaPipe-posed sample about the "
                   "camera by the fit's depth error, which one image cannot tell "
                   '(AugmentConfig.scale_mp_targets)')
    t.add_argument('--depth-inputs', action='store_true',
                   help='the RGB-D variant: the network also reads the aligned depth '
                   '(ModelConfig.depth_inputs), trained with the sensor model and sometimes none')
    t.add_argument('--place-mp-by-depth', action='store_true',
                   help="with --depth-inputs: a MediaPipe-posed sample's fit is scaled about "
                   "the camera to the true wrist's distance, as the depth placement puts it "
                   '(AugmentConfig.place_mp_by_depth)')
    t.add_argument('--depth-absent-probability', type=float,
                   help='share of samples trained without depth, with --depth-inputs '
                   '(default AugmentConfig.depth_absent_probability)')
    t.add_argument('--background-probability', type=float,
                   help='with --depth-inputs: share of the depth samples whose empty background '
                   'becomes a random wall or table behind the hand '
                   '(default AugmentConfig.background_probability)')
    t.add_argument('--decoder-hidden', type=int,
                   help='width of the point decoder (default DecoderConfig.hidden); a narrower '
                   'one costs fewer multiply-adds per query point')
    t.add_argument('--teacher', type=Path,
                   help="distillation: these weights' SDF at the query points replaces the "
                   "labels (e.g. the shipped model, for a narrower --decoder-hidden)")
    t.add_argument('--init-weights', type=Path,
                   help='a new run starts from these weights (e.g. the shipped ones); with '
                   '--depth-inputs the depth inputs start at zero, so it starts as that model')
    t.add_argument('--no-resume', action='store_true', help='start over even if a checkpoint '
                   'exists (it is overwritten)')
    t.set_defaults(func=_train)


def configs_from_args(args) -> tuple[ModelConfig, TrainConfig]:
    """The model and training configs of parsed `ihoi train` arguments."""
    cfg = replace_fields(TrainConfig(), iterations=args.iterations, minutes=args.minutes,
                         batch_size=args.batch_size, points_per_sample=args.points,
                         learning_rate=args.lr, seed=args.seed, threads=args.threads,
                         checkpoint_every=args.checkpoint_every,
                         init_weights=str(args.init_weights or ''),
                         teacher=str(args.teacher or ''),
                         **{'augment.articulation_sigma_rad': args.articulation_jitter,
                            'augment.depth_absent_probability': args.depth_absent_probability,
                            'augment.background_probability': args.background_probability,
                            'augment.scale_mp_targets': args.scale_mp_targets or None,
                            'augment.place_mp_by_depth': args.place_mp_by_depth or None})
    model_cfg = replace(ModelConfig(), conditioning=args.conditioning,
                        depth_inputs=args.depth_inputs)
    if args.decoder_hidden is not None:
        model_cfg = replace(model_cfg, decoder=replace(model_cfg.decoder,
                                                       hidden=args.decoder_hidden))
    return model_cfg, cfg


def _train(args) -> int:
    from ihoi_core.sdf.checkpoint import export_weights
    from ihoi_core.training.train import train
    model_cfg, cfg = configs_from_args(args)
    latest = train(args.data, args.out, model_cfg, cfg, resume=not args.no_resume)
    export_weights(latest, args.out / 'weights.pt')
    print(f'weights: {args.out / "weights.pt"}; curves: {args.out / "loss_curves.png"}')
    return 0

