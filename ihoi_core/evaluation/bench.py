"""Throughput and latency figures of the SDF model (printed, not asserted).

`python -m ihoi_core.evaluation.bench train` measures training iterations per second of
candidate sizes on synthetic tensors; `... query` the per-point query cost;
`... latency --weights W --data D` the object stage per image (crop + encode, coarse-to-fine queries, marching cubes) on a split.
They report wall-clock and process CPU time, since other processes on a shared machine inflate
wall-clock time.
"""
from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from ihoi_core.sdf.config import (DecoderConfig, InferenceConfig, ModelConfig, TrainConfig,
                                  replace_fields)
from ihoi_core.training.losses import Batch, sdf_losses
from ihoi_core.sdf.network import HandCondition, HandObjectSDF


def synthetic_batch(cfg: ModelConfig, batch: int, points: int, seed: int = 0) -> Batch:
    g = torch.Generator().manual_seed(seed)
    s = cfg.encoder.crop_size
    K = torch.tensor([[1.5 * s, 0.0, s / 2], [0.0, 1.5 * s, s / 2], [0.0, 0.0, 1.0]])
    c_T_w = torch.eye(4).repeat(batch, 1, 1)
    c_T_w[:, 2, 3] = 0.5
    hand = HandCondition(0.2 * torch.randn(batch, 15, 3, generator=g), torch.ones(batch), c_T_w)
    return Batch(torch.rand(batch, 3, s, s, generator=g), K.expand(batch, 3, 3),
                 2 * torch.rand(batch, points, 3, generator=g) - 1,
                 0.1 * torch.randn(batch, points, generator=g), hand)


def _timed(fn, repeats: int) -> tuple[float, float]:
    """Median wall seconds and median process CPU seconds of fn()."""
    walls, cpus = [], []
    for _ in range(repeats):
        w, c = time.perf_counter(), time.process_time()
        fn()
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    return float(np.median(walls)), float(np.median(cpus))


def train_step_time(model_cfg: ModelConfig, cfg: TrainConfig, iterations: int = 20
                    ) -> tuple[float, float]:
    """(wall s, CPU s) per training iteration on a synthetic batch (no data loading)."""
    torch.manual_seed(0)
    model = HandObjectSDF(model_cfg).train()
    opt = torch.optim.Adam(model.parameters(), 1e-4)
    batch = synthetic_batch(model_cfg, cfg.batch_size, cfg.points_per_sample)

    def step():
        opt.zero_grad()
        sdf_losses(model, batch, cfg.clamp, cfg.eikonal_weight, cfg.eikonal_fraction)['total'] \
            .backward()
        opt.step()
    for _ in range(3):
        step()
    return _timed(step, iterations)


def query_time(model_cfg: ModelConfig, points: int = 16384, repeats: int = 5
               ) -> tuple[float, float]:
    """(wall s, CPU s) of one no-grad query of `points` points for one image."""
    model = HandObjectSDF(model_cfg).eval()
    batch = synthetic_batch(model_cfg, 1, points)
    with torch.inference_mode():
        feats = model.encode(batch.image, batch.crop_K)
        model.query(batch.n_points, feats, batch.hand)
        return _timed(lambda: model.query(batch.n_points, feats, batch.hand), repeats)


def object_latency(weights: Path | None, data: Path, split: str, samples: int,
                   check_dense: bool = False, inference: InferenceConfig = InferenceConfig()
                   ) -> dict:
    """Per-image object-stage timings (ms), queried points and F5 (against the true surface) on
    a split's first samples, with the true hand pose; weights None = random weights (the level
    set is then arbitrary).
    check_dense also meshes a dense 65^3 grid and reports the share of its surface farther than
    one voxel from the coarse-to-fine surface (what the band missed)."""
    from scipy.spatial import cKDTree

    from ihoi_core.evaluation.eval_data import hand_result, load_eval_samples
    from ihoi_core.sdf.meshing import dense_grid, marching_cubes, sparse_grid
    from ihoi_core.evaluation.metrics import point_metrics, sample_surface
    from ihoi_core.sdf.object_model import SDFObjectModel
    om = (SDFObjectModel(weights, inference) if weights else
          SDFObjectModel(config=inference, model=HandObjectSDF(ModelConfig())))
    cfg = om.config
    om.warm_up()
    rows = []
    for s in load_eval_samples(data, split, samples, np.random.default_rng(0)):
        intr = s.intrinsics
        hand = hand_result(s.true_pose, s.K)
        for _ in range(2):  # the second run is timed (the first warms caches up)
            t0 = time.perf_counter()
            encoded = om.encode(s.image, intr, hand)
            t1 = time.perf_counter()
            grid, queried = sparse_grid(om.sdf_function(encoded), cfg.chunk_size,
                                        cfg.coarse_resolution, cfg.levels, cfg.band_factor,
                                        cfg.max_points)
            t2 = time.perf_counter()
            mesh = marching_cubes(grid)
            t3 = time.perf_counter()
            result, _ = om.reconstruct(s.image, intr, hand)
            t4 = time.perf_counter()
        f5 = 0.0
        if result is not None:
            rng = np.random.default_rng(0)
            f5 = point_metrics(sample_surface(result.c_vertices.astype(np.float64),
                                              result.faces, 10000, rng), s.c_surface)['f5']
        row = {'encode': (t1 - t0) * 1e3, 'query': (t2 - t1) * 1e3,
               'marching_cubes': (t3 - t2) * 1e3, 'reconstruct': (t4 - t3) * 1e3,
               'points': queried, 'f5': f5}
        if check_dense:
            dense = marching_cubes(dense_grid(om.sdf_function(encoded), 65, cfg.chunk_size))
            missed = 0.0
            if dense is not None:
                d = (cKDTree(mesh[0]).query(dense[0])[0] if mesh is not None
                     else np.full(len(dense[0]), np.inf))
                missed = float((d > 2.0 / 64).mean())
            row['missed_vs_dense'] = missed
        rows.append(row)
    return {k: float(np.median([r[k] for r in rows])) for k in rows[0]} | {
        'reconstruct_p90': float(np.percentile([r['reconstruct'] for r in rows], 90)),
        'f5_mean': float(np.mean([r['f5'] for r in rows])), 'samples': len(rows)}


CANDIDATES = {
    'chosen': ModelConfig(),
    'dec128x6': replace(ModelConfig(), decoder=DecoderConfig(hidden=128)),
    'dec96x8': replace(ModelConfig(), decoder=DecoderConfig(layers=8, skip_layer=4)),
    'dec192x6': replace(ModelConfig(), decoder=DecoderConfig(hidden=192)),
    'joint_pe0': replace(ModelConfig(), joint_frequencies=0),
    'joint_pe2': replace(ModelConfig(), joint_frequencies=2),
    'ablation_none': replace(ModelConfig(), conditioning='none'),
    'ablation_raw_pose': replace(ModelConfig(), conditioning='raw_pose'),
}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('what', choices=('train', 'query', 'latency'))
    parser.add_argument('--weights', type=Path, help='latency: weights (default: the shipped '
                        'weights)')
    parser.add_argument('--random-weights', action='store_true',
                        help='latency: untrained weights (the level set is then arbitrary)')
    parser.add_argument('--data', type=Path, help='latency: dataset folder')
    parser.add_argument('--split', default='test', help='latency: split')
    parser.add_argument('--samples', type=int, default=20, help='latency: images')
    parser.add_argument('--check-dense', action='store_true',
                        help='latency: compare with dense 65^3 marching cubes (slow)')
    parser.add_argument('--band-factor', type=float, help='latency: InferenceConfig.band_factor')
    parser.add_argument('--max-points', type=int, help='latency: InferenceConfig.max_points')
    parser.add_argument('--candidates', nargs='*', default=list(CANDIDATES))
    parser.add_argument('--threads', type=int, default=2)
    parser.add_argument('--iterations', type=int, default=20)
    parser.add_argument('--eikonal-fraction', type=float, default=None)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.what == 'latency':
        if args.data is None:
            parser.error('latency needs --data')
        inference = replace_fields(InferenceConfig(), band_factor=args.band_factor,
                                   max_points=args.max_points)
        from ihoi_core.sdf import SHIPPED_WEIGHTS
        weights = None if args.random_weights else args.weights or SHIPPED_WEIGHTS
        r = object_latency(weights, args.data, args.split, args.samples, args.check_dense,
                           inference)
        print(f"object stage, median of {r['samples']} images: {r['reconstruct']:.0f} ms "
              f"(p90 {r['reconstruct_p90']:.0f}); encode {r['encode']:.0f} ms, "
              f"{r['points']:.0f} points queried in {r['query']:.0f} ms, marching cubes "
              f"{r['marching_cubes']:.0f} ms; F5 (true pose) {r['f5_mean']:.3f}")
        if 'missed_vs_dense' in r:
            print(f"share of the dense surface more than a voxel from the coarse-to-fine one "
                  f"(median): {r['missed_vs_dense']:.1%}")
        return
    cfg = TrainConfig()
    if args.eikonal_fraction is not None:
        cfg = replace(cfg, eikonal_fraction=args.eikonal_fraction)
    # Warm-up: the first model built in a process runs its first few dozen steps slowly.
    train_step_time(ModelConfig(), replace(cfg, batch_size=2), 10)
    for name in args.candidates:
        model_cfg = CANDIDATES[name]
        params = sum(p.numel() for p in HandObjectSDF(model_cfg).parameters())
        if args.what == 'train':
            wall, cpu = train_step_time(model_cfg, cfg, args.iterations)
            print(f'{name:18s} {params / 1e6:.2f} M params  batch {cfg.batch_size} x '
                  f'{cfg.points_per_sample} pts, eikonal on {cfg.eikonal_fraction:.2f}: '
                  f'{1 / wall:.2f} it/s wall, {cpu:.3f} CPU s/it', flush=True)
        else:
            wall, cpu = query_time(model_cfg)
            print(f'{name:18s} query of 16384 points: {wall * 1e3:.0f} ms wall, '
                  f'{cpu * 1e3:.0f} ms CPU ({wall * 1e6 / 16384:.2f} us/point wall)', flush=True)


if __name__ == '__main__':
    main()
