"""Benchmarks of the data engine, printed as figures (`ihoi data bench ...`).

`detection_rate`: how often MediaPipe Hands finds the rendered hand, on the same grasps, cameras
and looks rendered twice: with the held object and without it. A detection counts when its mean
keypoint error is below a share of the true keypoint box (SampleConfig.mp_match_fraction). With
imported meshes it cycles through them instead of the procedural families.
`throughput`: seconds per finished sample (MediaPipe included, as in `ihoi data generate`) for
imported meshes against procedural objects, alternated in one process so that a shared machine
slows both alike.
"""
from __future__ import annotations

import time
from collections import defaultdict

import numpy as np

from ihoi_core.data.grasp import GraspStats, synthesize
from ihoi_core.data.objects import FAMILIES
from ihoi_core.data.sample import ObjectSpec, SampleConfig, SampleMaker
from ihoi_core.data.scene import render_grasp


def _matched(detector, image: np.ndarray, keypoints_2d: np.ndarray, fraction: float
             ) -> tuple[bool, bool, float]:
    """(found, called right, mean keypoint error px) of the detection nearest the truth."""
    box = float((keypoints_2d.max(0) - keypoints_2d.min(0)).max())
    best, err = None, np.inf
    for det in detector.detect(image):
        e = float(np.linalg.norm(det.keypoints_2d - keypoints_2d, axis=1).mean())
        if e < err:
            best, err = det, e
    found = best is not None and err <= fraction * box
    return found, bool(found and best.handedness == 'right'), err if found else float('nan')


def _spec(i: int, seed: int, n_user: int) -> ObjectSpec:
    """The i-th object of a benchmark: the imported meshes in turn, else the families in turn."""
    if n_user:
        return ObjectSpec(f'user{i % n_user:04d}', 'user', 0, i % n_user)
    family = list(FAMILIES)[i % len(FAMILIES)]
    return ObjectSpec(f'{family}_{i:05d}', family, seed * 100003 + i)


def detection_rate(n: int, seed: int, config: SampleConfig = SampleConfig(),
                   out_dir=None, objects: list | None = None) -> dict:
    """Render n random grasps with and without their object and run MediaPipe on both."""
    from ihoi_core.mediapipe_hands import DetectorConfig, MediaPipeHands
    detector = MediaPipeHands(DetectorConfig(retry_padded=False))
    maker = SampleMaker(config, objects)
    stats = GraspStats()
    rows = []
    start = time.perf_counter()
    i = 0
    while len(rows) < n and i < 4 * n:
        spec = _spec(i, seed, len(objects or []))
        family = spec.family
        obj, geo = maker.object(spec)
        rng = np.random.default_rng([seed, i])
        i += 1
        grasp = synthesize(maker.geom, geo, rng, config.grasp, stats)
        if grasp is None:
            continue
        view_seed = int(rng.integers(2 ** 63))
        views = [render_grasp(np.random.default_rng(view_seed), maker.geom, grasp, obj,
                              config.scene, with_object=w, occluded=geo.occluder(grasp.w_T_o))
                 for w in (True, False)]
        if views[0] is None:
            continue
        row = {'family': family, 'object': obj.object_id, 'grasp_type': grasp.grasp_type,
               'viewpoint': views[0].viewpoint,
               'box_fraction': float((views[0].keypoints_2d.max(0)
                                      - views[0].keypoints_2d.min(0)).max()) / max(
                                          config.scene.width, config.scene.height)}
        for name, view in zip(('with_object', 'without_object'), views):
            found, right, err = _matched(detector, view.image, view.keypoints_2d,
                                         config.mp_match_fraction)
            row[name] = found
            row[name + '_right'] = right
            row[name + '_error_px'] = err
        if out_dir is not None and len(rows) < 24:
            import cv2
            cv2.imwrite(f'{out_dir}/bench_{len(rows):03d}.png',
                        np.concatenate([v.image for v in views], 1)[..., ::-1])
        rows.append(row)
    detector.close()
    return summarize(rows, time.perf_counter() - start)


def summarize(rows: list[dict], seconds: float) -> dict:
    """Rates overall and by viewpoint, grasp type and hand size."""
    out = {'renders': len(rows), 'seconds': round(seconds, 1)}
    for key in ('with_object', 'without_object'):
        out[key] = float(np.mean([r[key] for r in rows])) if rows else 0.0
        out[key + '_right'] = float(np.mean([r[key + '_right'] for r in rows])) if rows else 0.0
        errs = [r[key + '_error_px'] for r in rows if r[key]]
        out[key + '_median_error_px'] = float(np.median(errs)) if errs else float('nan')
    groups = defaultdict(list)
    for r in rows:
        groups['viewpoint=' + r['viewpoint']].append(r)
        groups['grasp=' + r['grasp_type']].append(r)
        if r['family'] == 'user':
            groups['object=' + r['object']].append(r)
        size = 'box<0.25' if r['box_fraction'] < 0.25 else (
            'box<0.32' if r['box_fraction'] < 0.32 else 'box>=0.32')
        groups[size].append(r)
    out['by_group'] = {k: {'n': len(v), 'with_object': round(float(np.mean(
        [r['with_object'] for r in v])), 3), 'without_object': round(float(np.mean(
            [r['without_object'] for r in v])), 3)} for k, v in sorted(groups.items())}
    return out


def throughput(n: int, seed: int, objects: list, config: SampleConfig = SampleConfig(),
               grasps_per_object: int = 4) -> dict:
    """Samples per second, imported meshes against procedural objects: n objects of each kind,
    alternated, each prepared and then grasped grasps_per_object times (as `generate` does)."""
    makers = {'real': SampleMaker(config, objects), 'procedural': SampleMaker(config)}
    stats = GraspStats()
    seconds = {'real': [], 'procedural': []}
    made = {'real': 0, 'procedural': 0}
    for i in range(n):
        for kind in ('real', 'procedural') if i % 2 == 0 else ('procedural', 'real'):
            spec = _spec(i, seed, len(objects) if kind == 'real' else 0)
            start = time.perf_counter()
            for g in range(grasps_per_object):
                sample = makers[kind].make(spec, np.random.default_rng([seed, i, g]), stats)
                made[kind] += sample is not None
            seconds[kind].append((time.perf_counter() - start) / grasps_per_object)
    out = {'objects_each': n, 'grasps_per_object': grasps_per_object}
    for kind, values in seconds.items():
        out[kind] = {'samples_per_s': round(made[kind] / (float(np.sum(values))
                                                          * grasps_per_object), 3),
                     'median_s_per_slot': round(float(np.median(values)), 3),
                     'dropped': n * grasps_per_object - made[kind]}
    out['real_over_procedural_time'] = round(float(np.sum(seconds['real'])
                                                   / np.sum(seconds['procedural'])), 2)
    return out
