"""`ihoi eval-rgbd DATA --split test -o OUT`: RGB-only against RGB-D on the same samples.

Each sample's stored clean depth goes through the sensor model (data/depth_sensor.py) with a
seed of its own; the depth then places the hand (depth_fit.py) and is fused into the object's
field (sdf/depth_fusion.py). Conditions, each scored RGB-only ('rgb') and with depth ('rgbd'):
- 'true': the true hand pose (its projected keypoints are the detections);
- 'noise1': the true pose with 1x the MediaPipe-fit error (noise.py), its projected keypoints;
- 'mediapipe': MediaPipe run on the render, the right hand nearest the truth, fit_hand.
The robustness curve repeats 'mediapipe' with depth at 0.5x and 2x the sensor noise and at
higher dropout rates. Per record: the wrist position error (mm), camera-frame F@5 / F@10, and
the visible-surface score 'visible5': the share of the object's visible surface (the clean
depth on the object mask, back-projected) within 5 mm of the predicted mesh (a recall: the
mesh's unseen side has no observation to be precise against; not counted for a sample with
no object pixel in view). `--hands-only` scores the wrist alone (per camera axis too), without
the object network.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from ihoi_core.data.depth_sensor import (DepthSensorConfig, plane_depth, simulate_depth,
                                         with_background)
from ihoi_core.data.format import read_shard
from ihoi_core.depth_fit import DepthFitConfig, place_with_depth
from ihoi_core.evaluation.eval_data import EvalSample, hand_result, load_eval_samples
from ihoi_core.evaluation.evaluate import _noise_model, bootstrap_mean, score_mesh
from ihoi_core.evaluation.metrics import nearest_distances, sample_surface
from ihoi_core.evaluation.noise import noisy_pose
from ihoi_core.hand_fit import HandFit, fit_hand
from ihoi_core.hand_model import forward_kinematics_np
from ihoi_core.progress import progress_bar
from ihoi_core.sdf.depth_fusion import fuse_depth_into_grid
from ihoi_core.sdf.hand_view import Pose
from ihoi_core.training.dataset import split_shards

CONDITIONS = ('true', 'noise1', 'mediapipe')
# (name, noise multiple, dropout) of the robustness curve, on the MediaPipe fits with depth
CURVE = (('sensor0.5x', 0.5, None), ('sensor1x', 1.0, None), ('sensor2x', 2.0, None),
         ('dropout0.1', 1.0, 0.1), ('dropout0.3', 1.0, 0.3))
# the projected true keypoints have no detector's wrist offset; MediaPipe's have its own
OWN_KEYPOINTS = DepthFitConfig(wrist_offset_w=(0.0, 0.0, 0.0))
VISIBLE_POINTS = 3000
VISIBLE_TAU_M = 0.005


def visible_surface(depth_m: np.ndarray, object_mask: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 3) camera-frame points of the object's visible surface (clean depth on its mask)."""
    v, u = np.nonzero(object_mask & (depth_m > 0))
    z = depth_m[v, u].astype(np.float64)
    return np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], 1)


def as_fit(pose: Pose) -> HandFit:
    """The HandFit of a right-hand pose (reprojection error unknown: 0)."""
    _, w_kp = forward_kinematics_np(np.asarray(pose.articulation, np.float64), pose.scale)
    c_kp = w_kp @ pose.c_T_w[:3, :3].T + pose.c_T_w[:3, 3]
    return HandFit(np.asarray(pose.articulation, np.float64), float(pose.scale),
                   np.asarray(pose.c_T_w, np.float64), c_kp, 0.0)


def mediapipe_pose(sample: EvalSample, detector) -> tuple[Pose, np.ndarray] | None:
    """MediaPipe's fit of the render (the right hand nearest the truth) and its 2D keypoints."""
    truth = as_fit(sample.true_pose)
    uv_true = sample.intrinsics.project(truth.c_keypoints)
    detections = detector.detect(np.ascontiguousarray(sample.image))
    if not detections:
        return None
    det = min(detections, key=lambda d: np.linalg.norm(d.keypoints_2d - uv_true, axis=1).mean())
    if det.handedness != 'right':
        return None
    fit = fit_hand(det.keypoints_2d, det.world_keypoints, 'right', sample.intrinsics)
    return Pose(fit.articulation.astype(np.float32), fit.scale, fit.c_T_w), det.keypoints_2d


def wrist_errors(pose: Pose, sample: EvalSample) -> dict:
    """The wrist's position error (mm) and its absolute camera-frame components."""
    c_error = 1000.0 * (pose.c_T_w[:3, 3] - sample.true_pose.c_T_w[:3, 3])
    return {'wrist_mm': float(np.linalg.norm(c_error)),
            'wrist_xyz_mm': [float(abs(e)) for e in c_error]}


def score(sample: EvalSample, pose: Pose, model, depth_m: np.ndarray | None,
          visible: np.ndarray, rng_seed: list[int]) -> dict:
    """Wrist error, camera-frame F-scores and visible5 of one conditioning pose (the wrist
    alone when model is None)."""
    if model is None:
        return wrist_errors(pose, sample)
    hand = hand_result(pose, sample.K)
    start = time.perf_counter()
    mesh, status = model.reconstruct(sample.image, sample.intrinsics, hand, depth_m=depth_m)
    ms = (time.perf_counter() - start) * 1000.0
    rng = np.random.default_rng(rng_seed)
    verts, faces = (mesh.c_vertices, mesh.faces) if mesh else (None, None)
    scores = score_mesh(verts, faces, sample, hand.c_mesh_vertices, hand.mesh_faces, rng,
                        pose.c_T_w)
    visible5 = float('nan') if len(visible) == 0 else 0.0  # nan: no object pixel in view
    if verts is not None and len(visible):
        pred = sample_surface(verts, faces, 10000, rng)
        visible5 = float(np.mean(nearest_distances(visible, pred) < VISIBLE_TAU_M))
    return {**wrist_errors(pose, sample), 'f5': scores['f5'], 'f10': scores['f10'],
            'visible5': visible5, 'has_mesh': scores['has_mesh'], 'status': status, 'ms': ms}


def sample_records(index: int, sample: EvalSample, clean_depth: np.ndarray,
                   object_mask: np.ndarray, model, detector, noise, seed: int,
                   sensor: DepthSensorConfig, conditions: tuple[str, ...] = CONDITIONS + ('curve',)
                   ) -> list[dict]:
    """The records of one sample: every condition RGB-only and with depth, then the curve
    (conditions: those of CONDITIONS and 'curve' to run)."""
    visible = visible_surface(clean_depth, object_mask, sample.K)
    if len(visible) > VISIBLE_POINTS:
        visible = visible[np.random.default_rng([seed, index, 3]).choice(
            len(visible), VISIBLE_POINTS, replace=False)]
    poses = {'true': (sample.true_pose, None),
             'noise1': (noisy_pose(sample.true_pose, noise, 1.0,
                                   np.random.default_rng([seed, index, 1000])), None)}
    found = mediapipe_pose(sample, detector)
    if found is not None:
        poses['mediapipe'] = found
    runs = [(c, 1.0, None) for c in poses if c in conditions] + [
        (f'mediapipe_{name}', scale, dropout) for name, scale, dropout in CURVE
        if 'mediapipe' in poses and name != 'sensor1x' and 'curve' in conditions]
    records = []
    for condition, noise_scale, dropout in runs:
        base = condition.split('_')[0]
        pose, uv = poses[base]
        fit = as_fit(pose)
        uv = sample.intrinsics.project(fit.c_keypoints) if uv is None else uv
        code = sum(ord(ch) for ch in condition)
        depth_m = simulate_depth(clean_depth, np.random.default_rng([seed, index, code]),
                                 sensor.scaled(noise_scale, dropout))
        placement = place_with_depth(fit, depth_m, uv, sample.intrinsics,
                                     DepthFitConfig() if base == 'mediapipe' else OWN_KEYPOINTS)
        placed = Pose(pose.articulation, placement.fit.scale, placement.fit.c_T_w)
        modes = [('rgbd', placed, depth_m)]
        if condition in CONDITIONS:  # the RGB-only figure on the same sample
            modes.insert(0, ('rgb', pose, None))
        for mode, conditioning, depth in modes:
            row = score(sample, conditioning, model, depth, visible, [seed, index, 7])
            records.append({'sample': index, 'condition': condition, 'mode': mode,
                            'depth_used': bool(placement.used) if mode == 'rgbd' else False,
                            **row})
    return records


def load_depths(data_dir: Path, split: str) -> list[tuple[np.ndarray, np.ndarray]]:
    """(clean depth, object mask) of every sample of a split, in load_eval_samples' order."""
    return [(s.depth.astype(np.float32), s.object_mask.astype(bool))
            for path in split_shards(data_dir, split) for s in read_shard(path)]


def summarize(records: list[dict], seed: int) -> dict:
    """{condition: {mode: figures}} plus the paired RGB-D minus RGB differences."""
    rng = np.random.default_rng(seed)
    out = {}
    for condition in dict.fromkeys(r['condition'] for r in records):
        out[condition] = {}
        for mode in ('rgb', 'rgbd'):
            rows = [r for r in records if r['condition'] == condition and r['mode'] == mode]
            if not rows:
                continue
            entry = {'count': len(rows),
                     'wrist_mm_median': float(np.median([r['wrist_mm'] for r in rows])),
                     'wrist_xyz_mm_median': np.median([r['wrist_xyz_mm'] for r in rows],
                                                      0).tolist(),
                     'depth_used_rate': float(np.mean([r['depth_used'] for r in rows]))}
            if 'f5' not in rows[0]:  # the hands alone
                out[condition][mode] = entry
                continue
            entry['no_mesh_rate'] = 1.0 - float(np.mean([r['has_mesh'] for r in rows]))
            entry['object_ms_median'] = float(np.median([r['ms'] for r in rows]))
            for metric in ('f5', 'f10', 'visible5'):
                mean, lo, hi = bootstrap_mean(np.array([r[metric] for r in rows]), rng)
                entry[metric] = {'mean': mean, 'ci95': [lo, hi]}
            out[condition][mode] = entry
        pairs = [(a, b) for a in records for b in records
                 if a['sample'] == b['sample'] and a['condition'] == b['condition'] == condition
                 and a['mode'] == 'rgb' and b['mode'] == 'rgbd']
        if pairs and 'f5' in pairs[0][0]:
            for metric in ('f5', 'visible5'):
                diff = np.array([b[metric] - a[metric] for a, b in pairs])
                mean, lo, hi = bootstrap_mean(diff, rng)
                out[condition][f'{metric}_rgbd_minus_rgb'] = {'mean': mean, 'ci95': [lo, hi]}
            extra = np.array([b['ms'] - a['ms'] for a, b in pairs])
            out[condition]['object_ms_extra_median'] = float(np.median(extra))
    return out


def markdown(summary: dict, header: str) -> str:
    """The summary as a Markdown table."""
    hands_only = all('f5' not in e for entry in summary.values()
                     for m, e in entry.items() if m in ('rgb', 'rgbd'))
    columns = ['condition', 'mode', 'n', 'wrist mm (median)', '\\|x\\| \\|y\\| \\|z\\| mm',
               'depth used']
    if not hands_only:
        columns += ['F@5', 'F@10', 'visible5', 'object ms (median)']
    lines = [header, '', '| ' + ' | '.join(columns) + ' |', '|' + '---|' * len(columns)]
    for condition, entry in summary.items():
        for mode in ('rgb', 'rgbd'):
            if mode not in entry:
                continue
            e = entry[mode]
            axes = ' '.join(f'{v:.1f}' for v in e['wrist_xyz_mm_median'])
            cells = [condition, mode, str(e['count']), f"{e['wrist_mm_median']:.1f}", axes,
                     f"{e['depth_used_rate']:.2f}"]
            if not hands_only:
                cells += [f"{e[m]['mean']:.3f} [{e[m]['ci95'][0]:.3f}, {e[m]['ci95'][1]:.3f}]"
                          for m in ('f5', 'f10', 'visible5')]
                cells.append(f"{e['object_ms_median']:.0f}")
            lines.append('| ' + ' | '.join(cells) + ' |')
    if hands_only:
        return '\n'.join(lines) + '\n'
    lines += ['', 'Paired RGB-D minus RGB (same samples), mean [95% CI]:', '']
    for condition, entry in summary.items():
        if 'f5_rgbd_minus_rgb' in entry:
            f5, vis = entry['f5_rgbd_minus_rgb'], entry['visible5_rgbd_minus_rgb']
            lines.append(f"- {condition}: F@5 {f5['mean']:+.3f} [{f5['ci95'][0]:+.3f}, "
                         f"{f5['ci95'][1]:+.3f}], visible5 {vis['mean']:+.3f} "
                         f"[{vis['ci95'][0]:+.3f}, {vis['ci95'][1]:+.3f}], object stage "
                         f"{entry['object_ms_extra_median']:+.0f} ms (median of the pairs)")
    return '\n'.join(lines) + '\n'


def with_room(depth_m: np.ndarray, c_wrist_m: np.ndarray, K: np.ndarray,
              background_m: float = 0.0, behind_wrist_m: float = 0.0, slope: float = 0.0,
              angle: float = 0.0) -> np.ndarray:
    """A render's depth with the eval's room: a wall at background_m, else a plane
    behind_wrist_m behind the wrist (c_wrist_m, camera frame) that tilts by `slope` (its depth
    grows by slope per metre sideways, towards the image direction `angle`: a table top seen at
    an angle), never nearer than the wrist plus min(behind_wrist_m, 5 cm); as it is when both
    distances are 0."""
    if background_m > 0:
        return with_background(depth_m, background_m)
    if behind_wrist_m <= 0:
        return depth_m
    c_behind = np.asarray(c_wrist_m, np.float64) + [0.0, 0.0, behind_wrist_m]
    plane = plane_depth(depth_m.shape, K, c_behind, slope * np.cos(angle), slope * np.sin(angle))
    return with_background(depth_m, np.maximum(plane, c_wrist_m[2] + min(behind_wrist_m, 0.05)))


def evaluate_rgbd(data_dir: Path, out_dir: Path, split: str, max_samples: int, seed: int,
                  weights: Path | None = None, hands_only: bool = False,
                  conditions: tuple[str, ...] = CONDITIONS + ('curve',),
                  background_m: float = 0.0, background_behind_wrist_m: float = 0.0,
                  background_slope: float = 0.0, log=print) -> dict:
    """Score the split, write rgbd.json, rgbd.md and per_sample.json; returns the summary.
    hands_only: the wrist alone (no object network: minutes for hundreds of samples).
    background_m > 0: the renders' empty background becomes a wall at that distance (a real
    camera sees the room behind the hand), before the sensor model; background_behind_wrist_m
    > 0: a wall that far behind each sample's true wrist instead, tilted by background_slope
    towards a random image direction per sample (with_room)."""
    from ihoi_core.mediapipe_hands import DetectorConfig, MediaPipeHands
    from ihoi_core.sdf.object_model import SDFObjectModel
    samples = load_eval_samples(data_dir, split)
    depths = load_depths(data_dir, split)
    background = ''
    if background_m > 0:
        background = f'; background: a wall at {background_m} m'
    elif background_behind_wrist_m > 0:
        background = f'; background: a wall {background_behind_wrist_m} m behind the true wrist'
        if background_slope:
            background += f', tilted by {background_slope} m/m in a random direction'
    if not samples:
        raise ValueError(f'split {split!r} of {data_dir} has no samples')
    noise = _noise_model(samples)
    keep = np.arange(len(samples))
    if len(keep) > max_samples:
        keep = np.sort(np.random.default_rng(seed).choice(len(keep), max_samples, replace=False))
    model = None if hands_only else SDFObjectModel(weights) if weights else SDFObjectModel()
    detector = MediaPipeHands(DetectorConfig())
    sensor = DepthSensorConfig()
    records = []
    bar = progress_bar(len(keep), 'sample')
    for i in keep:
        depth, mask = depths[i]
        angle = np.random.default_rng([seed, int(i), 11]).uniform(0.0, 2.0 * np.pi)
        depth = with_room(depth, samples[i].true_pose.c_T_w[:3, 3], samples[i].K, background_m,
                          background_behind_wrist_m, background_slope, angle)
        records += sample_records(int(i), samples[i], depth, mask, model, detector, noise, seed,
                                  sensor, conditions)
        bar.update()
    bar.close()
    detector.close()
    summary = summarize(records, seed)
    out_dir.mkdir(parents=True, exist_ok=True)
    kind = 'hand placement' if hands_only else 'evaluation'
    header = (f'# RGB-D {kind}: {data_dir} split {split}, {len(keep)} samples, seed {seed}; '
              f'sensor {sensor}; pose noise {noise.source}{background}')
    (out_dir / 'rgbd.json').write_text(json.dumps({'data': str(data_dir), 'split': split,
                                                   'samples': len(keep), 'seed': seed,
                                                   'summary': summary}, indent=1))
    (out_dir / 'per_sample.json').write_text(json.dumps(records))
    (out_dir / 'rgbd.md').write_text(markdown(summary, header))
    return summary


def time_fusion(data_dir: Path, split: str, samples_n: int, repeats: int, seed: int,
                log=print) -> dict:
    """The object stage with depth against without, on the same hand (the true pose placed
    by the depth) and image, alternating which runs first: ms per run and the paired extra."""
    from ihoi_core.sdf.object_model import SDFObjectModel
    samples = load_eval_samples(data_dir, split)[:samples_n]
    depths = load_depths(data_dir, split)[:samples_n]
    model = SDFObjectModel()
    times = {'rgb': [], 'rgbd': []}
    extra, fusion = [], []
    for index, sample in enumerate(samples):
        depth_m = simulate_depth(depths[index][0], np.random.default_rng([seed, index]))
        fit = as_fit(sample.true_pose)
        placed = place_with_depth(fit, depth_m, sample.intrinsics.project(fit.c_keypoints),
                                  sample.intrinsics, OWN_KEYPOINTS).fit
        hand = hand_result(Pose(sample.true_pose.articulation, placed.scale, placed.c_T_w),
                           sample.K)
        for repeat in range(repeats + 1):  # the first round warms up
            pair = {}
            for mode in (('rgb', 'rgbd') if repeat % 2 else ('rgbd', 'rgb')):
                start = time.perf_counter()
                model.reconstruct(sample.image, sample.intrinsics, hand,
                                  depth_m=depth_m if mode == 'rgbd' else None)
                pair[mode] = (time.perf_counter() - start) * 1000.0
            if repeat:
                for mode, ms in pair.items():
                    times[mode].append(ms)
                extra.append(pair['rgbd'] - pair['rgb'])
        _, _, field = model.reconstruct_with_field(sample.image, sample.intrinsics, hand)
        if field is not None:  # the fusion alone, on the network's grid
            for _ in range(repeats):
                start = time.perf_counter()
                fuse_depth_into_grid(field.grid, np.asarray(hand.c_T_w, np.float64), False,
                                     depth_m, sample.intrinsics, hand.c_mesh_vertices,
                                     sample.image)
                fusion.append((time.perf_counter() - start) * 1000.0)
    out = {mode: float(np.median(v)) for mode, v in times.items()}
    out.update({'extra_ms_median': float(np.median(extra)), 'runs': len(extra),
                'ratio_of_medians': out['rgbd'] / out['rgb'],
                'fusion_ms_median': float(np.median(fusion))})
    log(f"object stage, {len(samples)} samples x {repeats} alternating pairs: RGB-only "
        f"{out['rgb']:.0f} ms, RGB-D {out['rgbd']:.0f} ms (medians), RGB-D minus RGB "
        f"{out['extra_ms_median']:+.1f} ms (median of the pairs), ratio "
        f"{out['ratio_of_medians']:.3f}; the fusion alone {out['fusion_ms_median']:.1f} ms "
        f"(median); torch threads {_threads()}")
    return out


def _threads() -> int:
    import torch
    return torch.get_num_threads()


def register(subparsers) -> None:
    """Add `eval-rgbd` to the top CLI's subparsers."""
    p = subparsers.add_parser('eval-rgbd', help='RGB-only against RGB-D (sensor model, depth '
                              'hand placement, depth fusion) on the same samples')
    p.add_argument('data', type=Path, help='dataset folder (manifest.json and shards)')
    p.add_argument('--split', default='test')
    p.add_argument('-o', '--out', type=Path, help='report folder (required unless --timing)')
    p.add_argument('--max-samples', type=int, default=200)
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--weights', type=Path, help='default: the shipped weights')
    p.add_argument('--hands-only', action='store_true',
                   help='score the hand placement alone (the wrist), without the object')
    p.add_argument('--conditions', default=','.join(CONDITIONS + ('curve',)),
                   help='comma-separated, of true, noise1, mediapipe and curve (the robustness '
                   'curve on the MediaPipe fits); default: all')
    p.add_argument('--background-m', type=float, default=0.0,
                   help='fill the renders\' empty background with a wall at this distance, '
                   'metres, before the sensor model (0: no reading there, as rendered)')
    p.add_argument('--background-behind-wrist-m', type=float, default=0.0,
                   help='instead, a wall this far behind each sample\'s true wrist (a table '
                   'just behind the hand)')
    p.add_argument('--background-slope', type=float, default=0.0,
                   help='tilt that wall by this much depth per metre sideways, towards a random '
                   'direction per sample (1: 45 degrees, a table top seen at an angle)')
    p.add_argument('--timing', type=int, metavar='REPEATS',
                   help='time the object stage with and without depth instead (REPEATS '
                   'alternating pairs on each of --max-samples samples); no report folder')
    p.set_defaults(func=_main)


def _main(args) -> int:
    if args.timing:
        time_fusion(args.data, args.split, args.max_samples, args.timing, args.seed)
        return 0
    if args.out is None:
        raise SystemExit('ihoi eval-rgbd: -o/--out is required')
    conditions = tuple(filter(None, args.conditions.split(',')))
    unknown = set(conditions) - set(CONDITIONS + ('curve',))
    if unknown:
        raise SystemExit(f'ihoi eval-rgbd: unknown conditions {sorted(unknown)}')
    evaluate_rgbd(args.data, args.out, args.split, args.max_samples, args.seed, args.weights,
                  args.hands_only, conditions, args.background_m,
                  args.background_behind_wrist_m, args.background_slope)
    print((args.out / 'rgbd.md').read_text())
    return 0
