"""`ihoi eval DATA --split test -o report/`: the learned models and the no-learning floor under
the paper's metrics, for several hand-pose conditions, with bootstrap confidence intervals.

Conditions: 'true' (the true hand pose), 'noise0.5' / 'noise1' / 'noise1.5' (Gaussian noise at
that multiple of the measured MediaPipe-fit error, see noise.py; the same noisy pose for every
method), 'mediapipe' (the MediaPipe fit itself, on the samples where MediaPipe found the hand),
and 'mediapipe_known_size' (the same fit with the hand's true size given, as
HandFitConfig.hand_length_m does for an operator whose hand was measured).
Failures (no mesh) count as F = 0 and are left out of the Chamfer and intersection means; their
rate is reported. Intersection volume is between the hand mesh in the conditioning pose and the
predicted object: the plausibility of what the system outputs.

Two frames are scored. The camera frame is the headline: it is what a robot receives, and the
estimator's wrist error (mostly depth) moves the object with the hand. The wrist frame is the
protocol of the paper's released code: the prediction in the conditioning hand's wrist frame
against the truth in the true hand's wrist frame (metres, no rescaling), so that the wrist's
rigid pose error cancels and only the articulation and hand-scale errors remain. Under the true
pose the two frames give the same figures.
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ihoi_core.evaluation.baseline import primitive_mesh
from ihoi_core.evaluation.eval_data import (EvalSample, hand_result, load_eval_samples,
                                            random_subset)
from ihoi_core.evaluation.metrics import intersection_volume_cm3, point_metrics, sample_surface
from ihoi_core.evaluation.noise import PoseNoise, measure_estimator_error, noisy_pose
from ihoi_core.progress import progress_bar
from ihoi_core.sdf.hand_view import Pose
from ihoi_core.sdf.object_model import SDFObjectModel

CONDITIONS = ('true', 'noise0.5', 'noise1', 'noise1.5', 'mediapipe', 'mediapipe_known_size')
NOISE_LEVELS = {'true': 0.0, 'noise0.5': 0.5, 'noise1': 1.0, 'noise1.5': 1.5}
METRICS = ('f5', 'f10', 'chamfer_mm', 'intersection_cm3', 'wrist_f5', 'wrist_f10',
           'wrist_chamfer_mm')
SURFACE_POINTS = 10000
BASELINE = 'primitive'


def condition_pose(sample: EvalSample, index: int, condition: str, noise: PoseNoise, seed: int):
    """The conditioning pose of a sample under a condition (None: not applicable)."""
    if condition == 'mediapipe':
        return sample.mp_pose
    if condition == 'mediapipe_known_size':
        return None if sample.mp_pose is None else with_known_size(sample.mp_pose,
                                                                   sample.true_pose.scale)
    level = NOISE_LEVELS[condition]
    rng = np.random.default_rng([seed, index, int(level * 1000)])
    return noisy_pose(sample.true_pose, noise, level, rng)


def with_known_size(fit: Pose, scale: float) -> Pose:
    """The keypoint fit `fit` had it been given the hand's scale: the fit is scale-equivariant
    (the model keypoints scale with it, and scaling them and the translation together keeps
    every projection), so it is the fit scaled about the camera by scale / fit.scale."""
    return fit.scaled_about_camera(scale / fit.scale)


def to_wrist(c_points: np.ndarray, c_T_w: np.ndarray) -> np.ndarray:
    """Camera-frame points (N, 3) in the wrist frame of the pose c_T_w (rigid, metres)."""
    return (c_points - c_T_w[:3, 3]) @ c_T_w[:3, :3]


def score_mesh(c_verts: np.ndarray | None, faces: np.ndarray | None, sample: EvalSample,
               hand_verts: np.ndarray, hand_faces: np.ndarray, rng: np.random.Generator,
               c_T_w_condition: np.ndarray) -> dict[str, float]:
    """The metrics of one predicted mesh (None = no mesh: F = 0, the rest NaN).
    c_T_w_condition: the conditioning hand's wrist pose, for the wrist-frame metrics."""
    if c_verts is None or len(faces) == 0:
        return {'f5': 0.0, 'f10': 0.0, 'chamfer_mm': float('nan'),
                'intersection_cm3': float('nan'), 'wrist_f5': 0.0, 'wrist_f10': 0.0,
                'wrist_chamfer_mm': float('nan'), 'has_mesh': 0.0}
    true = sample.c_surface
    if len(true) > SURFACE_POINTS:
        true = true[rng.choice(len(true), SURFACE_POINTS, replace=False)]
    pred = sample_surface(c_verts, faces, SURFACE_POINTS, rng)
    out = point_metrics(pred, true)
    wrist = point_metrics(to_wrist(pred, c_T_w_condition),
                          to_wrist(true, sample.true_pose.c_T_w))
    out.update({f'wrist_{k}': v for k, v in wrist.items()})
    out['intersection_cm3'] = intersection_volume_cm3(hand_verts, hand_faces,
                                                      c_verts.astype(np.float64), faces)
    out['has_mesh'] = 1.0
    return out


def bootstrap_mean(values: np.ndarray, rng: np.random.Generator,
                   resamples: int = 1000) -> tuple[float, float, float]:
    """(mean, 2.5%, 97.5%) of the mean of the finite values, by bootstrap over samples."""
    v = values[np.isfinite(values)]
    if len(v) == 0:
        return float('nan'), float('nan'), float('nan')
    means = v[rng.integers(len(v), size=(resamples, len(v)))].mean(1)
    return float(v.mean()), float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


def bootstrap_ratio(a: np.ndarray, b: np.ndarray, rng: np.random.Generator,
                    resamples: int = 1000) -> tuple[float, float, float]:
    """(mean(a) / mean(b), 2.5%, 97.5%) resampling the paired samples together."""
    ids = rng.integers(len(a), size=(resamples, len(a)))
    ratios = a[ids].mean(1) / np.maximum(b[ids].mean(1), 1e-12)
    return (float(a.mean() / max(b.mean(), 1e-12)), float(np.percentile(ratios, 2.5)),
            float(np.percentile(ratios, 97.5)))


def score_sample(index: int, sample: EvalSample, models: dict[str, SDFObjectModel],
                 conditions: list[str], noise: PoseNoise, seed: int,
                 keep_meshes: bool) -> tuple[list[dict], list[dict]]:
    """The records of one sample under every condition and method, and its meshes if
    keep_meshes. Depends only on (seed, index), not on the order samples are scored in."""
    records, meshes = [], []
    K = sample.K
    intr = sample.intrinsics
    for condition in conditions:
        pose = condition_pose(sample, index, condition, noise, seed)
        if pose is None:
            continue
        hand = hand_result(pose, K)
        rng = np.random.default_rng([seed, index, 7])
        for method in list(models) + [BASELINE]:
            start = time.perf_counter()
            if method == BASELINE:
                c_verts, faces = primitive_mesh(pose)
                status = 'ok'
            else:
                mesh, status = models[method].reconstruct(sample.image, intr, hand)
                c_verts, faces = (mesh.c_vertices, mesh.faces) if mesh else (None, None)
            ms = (time.perf_counter() - start) * 1000.0
            scores = score_mesh(c_verts, faces, sample, hand.c_mesh_vertices, hand.mesh_faces,
                                rng, pose.c_T_w)
            records.append({'sample': index, 'object_id': sample.object_id,
                            'family': sample.family, 'condition': condition, 'method': method,
                            'status': status, 'ms': ms, **scores})
            if keep_meshes:
                meshes.append({'sample': index, 'condition': condition, 'method': method,
                               'c_vertices': c_verts, 'faces': faces, 'hand': hand})
    return records, meshes


_WORKER_MODELS: dict[str, SDFObjectModel] = {}


def _init_worker(models: dict[str, SDFObjectModel]) -> None:
    import torch
    torch.set_num_threads(1)  # one process per core
    _WORKER_MODELS.update(models)


def _score_in_worker(index, sample, conditions, noise, seed, keep_meshes):
    return index, score_sample(index, sample, _WORKER_MODELS, conditions, noise, seed,
                               keep_meshes)


def sheet_samples(count: int, wanted: int) -> set[int]:
    """Indices of `wanted` of `count` samples, spread evenly: the samples come in object
    order, a few grasps of each object, so the first ones would all show one object."""
    if wanted <= 0 or count == 0:
        return set()
    return set(np.linspace(0, count - 1, min(wanted, count)).round().astype(int).tolist())


def evaluate_split(samples: list[EvalSample], models: dict[str, SDFObjectModel],
                   conditions: list[str], noise: PoseNoise, seed: int,
                   keep_meshes: int = 0, workers: int = 1) -> tuple[list[dict], list[dict]]:
    """Per-sample records {'sample', 'condition', 'method', metrics..., 'ms'} and, for
    keep_meshes samples spread over the list (sheet_samples), their meshes for the contact
    sheet. workers > 1 scores the samples in
    that many processes (one torch thread each); the records are the same, in the same order
    ('ms' aside: the timings then come from single-threaded processes)."""
    results: dict[int, tuple[list[dict], list[dict]]] = {}
    sheet = sheet_samples(len(samples), keep_meshes)
    bar = progress_bar(len(samples), 'sample')
    if workers <= 1:
        for i, sample in enumerate(samples):
            results[i] = score_sample(i, sample, models, conditions, noise, seed,
                                      i in sheet)
            bar.set_postfix_str(sample.object_id, refresh=False)
            bar.update()
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed
        with ProcessPoolExecutor(workers, multiprocessing.get_context('spawn'),
                                 initializer=_init_worker, initargs=(models,)) as pool:
            futures = [pool.submit(_score_in_worker, i, sample, conditions, noise, seed,
                                   i in sheet) for i, sample in enumerate(samples)]
            for future in as_completed(futures):
                i, result = future.result()
                results[i] = result
                bar.set_postfix_str(samples[i].object_id, refresh=False)
                bar.update()
    bar.close()
    records = [r for i in sorted(results) for r in results[i][0]]
    meshes = [m for i in sorted(results) for m in results[i][1]]
    return records, meshes


def summarize(records: list[dict], seed: int) -> dict:
    """{condition: {method: {metric: {'mean', 'ci95'}, 'no_mesh_rate', 'count', 'median_ms'}}}
    plus paired F5 ratios of 'ours' to each other method, in both frames."""
    rng = np.random.default_rng(seed)
    out: dict = {}
    conditions = sorted({r['condition'] for r in records}, key=CONDITIONS.index)
    for condition in conditions:
        rows = [r for r in records if r['condition'] == condition]
        methods = list(dict.fromkeys(r['method'] for r in rows))
        out[condition] = {}
        for method in methods:
            sel = [r for r in rows if r['method'] == method]
            entry = {'count': len(sel), 'no_mesh_rate': 1.0 - float(np.mean([r['has_mesh']
                                                                            for r in sel])),
                     'median_ms': float(np.median([r['ms'] for r in sel]))}
            for m in METRICS:
                mean, lo, hi = bootstrap_mean(np.array([r[m] for r in sel], float), rng)
                entry[m] = {'mean': mean, 'ci95': [lo, hi]}
            out[condition][method] = entry
        if 'ours' in methods:
            for metric in ('f5', 'wrist_f5'):
                ours = np.array([r[metric] for r in rows if r['method'] == 'ours'])
                ratios = {}
                for method in methods:
                    if method != 'ours':
                        other = np.array([r[metric] for r in rows if r['method'] == method])
                        ratio, lo, hi = bootstrap_ratio(ours, other, rng)
                        ratios[method] = {'ratio': ratio, 'ci95': [lo, hi]}
                out[condition][f'{metric}_ratio_ours_to'] = ratios
    return out


def evaluate(data_dir: Path, out_dir: Path, models: dict[str, SDFObjectModel], splits: list[str],
             conditions: list[str], max_samples: int, seed: int = 0,
             contact_sheet_samples: int = 6, log=print, workers: int = 1) -> dict:
    """Run every split and condition, write report.json, report.md, robustness.png and the
    contact sheets into out_dir; returns the report."""
    from ihoi_core.evaluation.report import (write_contact_sheet, write_markdown,
                                             write_robustness_plot)
    out_dir.mkdir(parents=True, exist_ok=True)
    report = {'data': str(data_dir), 'seed': seed, 'methods': list(models) + [BASELINE],
              'splits': {}}
    per_sample = {}
    noise = None
    for split in splits:
        everything = load_eval_samples(data_dir, split)
        if not everything:
            raise ValueError(f'split {split!r} of {data_dir} has no samples')
        # Measured on the whole first split (not the subset scored), used for all splits.
        noise = noise or _noise_model(everything)
        samples = random_subset(everything, max_samples, np.random.default_rng(seed))
        del everything
        log(f'{split}: {len(samples)} samples of {len({s.object_id for s in samples})} objects; '
            f'pose noise {noise.source}')
        records, meshes = evaluate_split(samples, models, conditions, noise, seed,
                                         contact_sheet_samples, workers)
        report['splits'][split] = {
            'num_samples': len(samples), 'num_objects': len({s.object_id for s in samples}),
            'num_families': len({s.family for s in samples}), 'noise_model': asdict(noise),
            'results': summarize(records, seed)}
        per_sample[split] = records
        if 'noise1' in conditions:  # the pose error at the fit's own size
            write_contact_sheet(samples, meshes, out_dir / f'contact_sheet_{split}.png')
        if 'true' in conditions:  # the shapes themselves, without the pose error
            write_contact_sheet(samples, meshes, out_dir / f'contact_sheet_{split}_true_pose.png',
                                'true')
        if 'mediapipe' in conditions:  # on the hands a user gets
            write_contact_sheet(samples, meshes, out_dir / f'contact_sheet_{split}_mediapipe.png',
                                'mediapipe')
    (out_dir / 'report.json').write_text(json.dumps(report, indent=1))
    (out_dir / 'per_sample.json').write_text(json.dumps(per_sample))
    write_markdown(report, out_dir / 'report.md')
    write_robustness_plot(report, out_dir / 'robustness.png')
    return report


def _noise_model(samples: list[EvalSample]) -> PoseNoise:
    with_mp = [s for s in samples if s.mp_pose is not None]
    if not with_mp:
        return measure_estimator_error(np.zeros(0, bool), *([np.zeros((0, 15, 3))] * 2),
                                       *([np.zeros((0, 4, 4))] * 2), np.zeros(0), np.zeros(0))
    return measure_estimator_error(
        np.ones(len(with_mp), bool),
        np.stack([s.true_pose.articulation for s in with_mp]),
        np.stack([s.mp_pose.articulation for s in with_mp]),
        np.stack([s.true_pose.c_T_w for s in with_mp]),
        np.stack([s.mp_pose.c_T_w for s in with_mp]),
        np.array([s.true_pose.scale for s in with_mp]),
        np.array([s.mp_pose.scale for s in with_mp]))
