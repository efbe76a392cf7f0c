"""`ihoi eval-refine DATA --split test -o report/`: the hand and object before and after
test-time refinement (refine.py), under a noisy hand pose.

Per sample: the conditioning pose is the true pose with Gaussian noise at `level` x the measured
MediaPipe-fit error (noise.py), or with level 'mediapipe' MediaPipe's own fit. The 2D keypoints
the refinement keeps the hand on are the true keypoints plus `keypoint_sigma_px` of pixel noise
(about MediaPipe's error on the renders). The synthetic noise does not agree with those
keypoints, so the keypoint term alone corrects part of it; MediaPipe's fit already agrees with
them (it was fitted to them), the harder and more realistic case. Reported before and
after, means with bootstrap 95% intervals:
- EPE: mean 3D keypoint error against the true hand, camera frame, mm;
- intersection volume between the hand and the predicted object, cm^3;
- contact ratio: share of samples where the hand touches or enters the predicted object
  (some hand vertex within 2 mm of its surface or inside it);
- object F@5mm, F@10mm and Chamfer distance;
- simulation displacement: how far the object's centre moves under gravity with the hand
  fixed, mm (simulation.py documents the physics set-up); mean and median.
The report's last row is the per-sample change, after - before, with its paired interval: read
that one for whether refinement changed a metric (the spread between samples cancels there).
The object is recomputed after refinement as the pipeline does (near the first surface,
meshing.update_grid). `refine_before_after.png` shows the first samples before and after.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from ihoi_core.evaluation.eval_data import hand_result, load_eval_samples, random_subset
from ihoi_core.evaluation.evaluate import (_noise_model, bootstrap_mean, condition_pose,
                                           score_mesh, sheet_samples)
from ihoi_core.evaluation.simulation import (FREE_FALL_MM, FRICTION, MASS_KG, STEPS,
                                             simulation_displacement_mm)
from ihoi_core.hand_mesh import hand_mesh
from ihoi_core.progress import progress_bar
from ihoi_core.refine import RefineConfig, refine_hand
from ihoi_core.sdf.hand_view import Pose
from ihoi_core.sdf.object_model import SDFObjectModel
from ihoi_core.types import CameraIntrinsics

PICTURE_SAMPLES = 4
# --level -> the condition of `ihoi eval` (evaluate.condition_pose) that draws the pose
LEVEL_CONDITIONS = {0.5: 'noise0.5', 1.0: 'noise1', 1.5: 'noise1.5', 'mediapipe': 'mediapipe'}

CONTACT_MM = 2.0


def hand_touches(hand_c_verts: np.ndarray, sdf_fn) -> bool:
    """Whether some hand vertex lies within CONTACT_MM of the object's surface or inside it."""
    with torch.no_grad():
        d = sdf_fn(torch.as_tensor(hand_c_verts, dtype=torch.float32)).numpy()
    return bool(d.min() < CONTACT_MM / 1000.0)


def keypoint_targets(true_hand, seed: int, index: int, sigma_px: float) -> np.ndarray:
    """(21, 2) the detected 2D keypoints the refinement keeps the hand on: the true ones plus
    sigma_px of pixel noise, drawn per sample."""
    rng = np.random.default_rng([seed, index, 11])
    return true_hand.keypoints_2d + rng.normal(0, sigma_px, (21, 2))


def evaluate_refinement(data_dir: Path, out_dir: Path, model: SDFObjectModel, split: str,
                        max_samples: int, level: float | str = 1.0,
                        keypoint_sigma_px: float = 4.0, config: RefineConfig = RefineConfig(),
                        seed: int = 0, simulate: bool = True) -> dict:
    """level: 0.5, 1.0 or 1.5 (synthetic pose noise) or 'mediapipe' (the MediaPipe fits, on the
    samples where MediaPipe found the hand)."""
    everything = load_eval_samples(data_dir, split)
    noise = _noise_model(everything)  # measured on the whole split, as `ihoi eval` does
    samples = random_subset(everything, max_samples, np.random.default_rng(seed))
    condition = LEVEL_CONDITIONS[level]
    mesh = hand_mesh()
    rows, picture = [], []
    # Spread over the split: the first scored sample at or after each of these indices.
    picture_from = sorted(sheet_samples(len(samples), PICTURE_SAMPLES))
    bar = progress_bar(len(samples), 'sample')
    for i, sample in enumerate(samples):
        bar.set_postfix_str(sample.object_id, refresh=False)
        K = sample.K
        intr = sample.intrinsics
        true_hand = hand_result(sample.true_pose, K)
        pose = condition_pose(sample, i, condition, noise, seed)
        if pose is None:  # no MediaPipe fit
            bar.update()
            continue
        hand0 = hand_result(pose, K)
        hand0.keypoints_2d = keypoint_targets(true_hand, seed, i, keypoint_sigma_px)
        mesh0, _, sdf_fn = model.reconstruct_with_field(sample.image, intr, hand0)
        if mesh0 is None:
            bar.update()
            continue
        start = time.perf_counter()
        out = refine_hand(mesh, hand0.articulation, hand0.scale, hand0.c_T_w, False,
                          hand0.keypoints_2d, intr, sdf_fn, config)
        refine_ms = (time.perf_counter() - start) * 1000.0
        hand1 = hand_result(Pose(out.articulation.astype(np.float32), hand0.scale, out.c_T_w), K)
        start = time.perf_counter()
        mesh1, _, sdf_fn1 = model.reconstruct_with_field(sample.image, intr, hand1,
                                                         previous=sdf_fn)
        recompute_ms = (time.perf_counter() - start) * 1000.0
        row = {'sample': i, 'object_id': sample.object_id, 'refine_ms': refine_ms,
               'recompute_ms': recompute_ms}
        for tag, hand, obj, fn in (('before', hand0, mesh0, sdf_fn), ('after', hand1, mesh1,
                                                                      sdf_fn1)):
            epe = np.linalg.norm(hand.c_keypoints - true_hand.c_keypoints, axis=1).mean() * 1e3
            scores = score_mesh(obj.c_vertices if obj else None, obj.faces if obj else None,
                                sample, hand.c_mesh_vertices, hand.mesh_faces,
                                np.random.default_rng([seed, i, 7]), hand.c_T_w)
            sim = (simulation_displacement_mm(hand.c_mesh_vertices, hand.mesh_faces,
                                              obj.c_vertices, obj.faces)
                   if obj is not None and simulate else float('nan'))
            row[tag] = {'epe_mm': float(epe), **scores, 'sim_mm': sim,
                        'contact': float(hand_touches(hand.c_mesh_vertices, fn)) if fn else 0.0}
        rows.append(row)
        if len(picture) < len(picture_from) and i >= picture_from[len(picture)]:
            picture.append(_before_after_row(sample, intr, hand0, mesh0, hand1, mesh1,
                                             true_hand))
        bar.update()
    bar.close()
    report = summarize_refinement(rows, seed)
    report.update({'rows': rows, 'split': split, 'samples': len(samples), 'level': level,
                   'keypoint_sigma_px': keypoint_sigma_px, 'noise_source': noise.source,
                   'config': config.__dict__})
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / 'refine_report.json').write_text(report_json(report))
    (out_dir / 'refine_report.md').write_text(markdown(report))
    if picture:
        cv2.imwrite(str(out_dir / 'refine_before_after.png'),
                    cv2.cvtColor(np.vstack(picture), cv2.COLOR_RGB2BGR))
    return report


def _before_after_row(sample, intr: CameraIntrinsics, hand0, mesh0, hand1, mesh1, true_hand,
                      size: int = 224) -> np.ndarray:
    """The image with hand and object, and a side view, before and after; then the true hand
    and surface from the same side."""
    from ihoi_core.overlay import HAND_COLOR, OBJECT_COLOR, render_mesh
    from ihoi_core.evaluation.report import draw_points, label, novel_view
    centre = sample.c_surface.mean(0)
    tiles = []
    for tag, hand, obj in (('before', hand0, mesh0), ('after', hand1, mesh1)):
        view = np.ascontiguousarray(sample.image.copy())
        side = np.full_like(sample.image, 255)
        render_mesh(view, intr, hand.c_mesh_vertices, hand.mesh_faces, HAND_COLOR, 0.5)
        render_mesh(side, intr, novel_view(hand.c_mesh_vertices, centre, np.pi / 2),
                    hand.mesh_faces, HAND_COLOR, 0.9)
        if obj is not None:
            render_mesh(view, intr, obj.c_vertices, obj.faces, OBJECT_COLOR, 0.6)
            render_mesh(side, intr, novel_view(obj.c_vertices, centre, np.pi / 2), obj.faces,
                        OBJECT_COLOR, 0.6)
        tiles += [label(view, f'{tag}: image view'), label(side, f'{tag}: side view')]
    truth = np.full_like(sample.image, 255)
    render_mesh(truth, intr, novel_view(true_hand.c_mesh_vertices, centre, np.pi / 2),
                true_hand.mesh_faces, HAND_COLOR, 0.9)
    draw_points(truth, intr, novel_view(sample.c_surface, centre, np.pi / 2), (20, 60, 200))
    tiles.append(label(truth, 'true hand and surface, side view'))
    return np.hstack([cv2.resize(t, (size, size)) for t in tiles])


def report_json(report: dict) -> str:
    """The report as JSON: the summary indented, then one line per sample (4 decimals)."""
    def rounded(value):
        if isinstance(value, float):
            return round(value, 4)
        if isinstance(value, dict):
            return {k: rounded(v) for k, v in value.items()}
        return value
    head = json.dumps({k: v for k, v in report.items() if k != 'rows'}, indent=1)
    rows = ',\n'.join('  ' + json.dumps(rounded(r)) for r in report.get('rows', []))
    return head[:-2] + ',\n "rows": [\n' + rows + '\n ]\n}\n'


def summarize_refinement(rows: list[dict], seed: int) -> dict:
    rng = np.random.default_rng(seed)
    metrics = ('epe_mm', 'intersection_cm3', 'contact', 'f5', 'f10', 'chamfer_mm', 'wrist_f5',
               'wrist_f10', 'sim_mm')
    table = {tag: {m: bootstrap_mean(np.array([r[tag][m] for r in rows], float), rng)
                   for m in metrics} for tag in ('before', 'after')}
    # after - before per sample: the noise of the sample draw cancels in the interval
    table['change'] = {m: bootstrap_mean(np.array([r['after'][m] - r['before'][m] for r in rows],
                                                  float), rng) for m in metrics}
    sim_median = {tag: float(np.nanmedian([r[tag]['sim_mm'] for r in rows]))
                  if rows and np.isfinite([r[tag]['sim_mm'] for r in rows]).any() else None
                  for tag in ('before', 'after')}
    return {'evaluated': len(rows), 'table': table, 'sim_median_mm': sim_median,
            'median_refine_ms': float(np.median([r['refine_ms'] for r in rows])) if rows else None,
            'median_recompute_ms': (float(np.median([r['recompute_ms'] for r in rows]))
                                    if rows else None)}


def markdown(report: dict) -> str:
    pose = ("conditioned on the MediaPipe fits" if report['level'] == 'mediapipe' else
            f"pose noise {report['level']}x ({report['noise_source']})")
    lines = [f"# Test-time refinement: {report['split']}, {report['evaluated']} samples, {pose}",
             '',
             '| | EPE mm | IV cm³ | contact ratio | F@5mm | F@10mm | CD mm | wrist F@5mm | '
             'wrist F@10mm | sim. displacement mm (mean) | sim. displacement mm (median) |',
             '|---|---|---|---|---|---|---|---|---|---|---|']
    medians = {tag: 'n/a' if m is None else f'{m:.1f}'
               for tag, m in report['sim_median_mm'].items()}
    for tag, name, fmt in (('before', 'before', '.3f'), ('after', 'after', '.3f'),
                           ('change', 'after - before (paired)', '+.3f')):
        cells = [f'{m:{fmt}} [{lo:{fmt}}, {hi:{fmt}}]'
                 for m, lo, hi in report['table'][tag].values()]
        cells.append(medians.get(tag, ''))  # no median of the change
        lines.append(f'| {name} | ' + ' | '.join(cells) + ' |')
    lines += ['', f"Median added time: refinement {report['median_refine_ms']:.0f} ms + "
              f"object recomputed once {report['median_recompute_ms']:.0f} ms.",
              'Wrist F-scores: the object in its hand\'s wrist frame against the truth in the '
              'true wrist frame (evaluate.py).',
              f'Simulation: hand fixed, object convex hull of {MASS_KG:g} kg, gravity along '
              f'camera +y for {STEPS} steps of 1/240 s, friction {FRICTION:g} (prior work\'s '
              f'settings, docs/experiments/refinement.md); free fall is {FREE_FALL_MM:.0f} mm.']
    return '\n'.join(lines) + '\n'
