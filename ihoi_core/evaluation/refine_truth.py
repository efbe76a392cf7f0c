"""`ihoi eval-refine-truth DATA --split test -o report/`: the refinement and the simulation
displacement with the true object, to see what the simulation metric can show on our grasps.

No network: the object is perfect and the same for every hand below, so only the hand's
articulation changes what the simulation gives. The object is the true surface's convex hull
(the body that simulation.py drops), placed exactly in the conditioning hand's wrist frame
(ceiling.moved_surface 'wrist'). Its signed distance is hull_sdf. Per sample, with the same pose
noise draws and 2D keypoints as `ihoi eval-refine` (same seed and subset):
- 'noisy': the conditioning hand as it comes;
- 'refined': refine_hand against the true object (the RefineConfig given);
- 'true_articulation': the true articulation in the conditioning wrist, at the conditioning
  hand's size: where a perfect refinement of the articulation would end;
- 'true_grasp': the true hand and the true object where the grasp generator put them.
Each: keypoint error against the true hand, intersection volume with the hull, contact (a hand
vertex within refine_eval.CONTACT_MM of the hull or inside it) and the simulation displacement.
`refine_truth.png` shows samples spread over the split from the side, 35 cm away (gravity points
down): each hand with the object where it started (grey) and where the simulation left it
(blue).
"""
from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import cv2
import numpy as np
import torch
import trimesh

from ihoi_core.evaluation.ceiling import moved_surface
from ihoi_core.evaluation.eval_data import (EvalSample, hand_result, load_eval_samples,
                                            random_subset)
from ihoi_core.evaluation.evaluate import (_noise_model, bootstrap_mean, condition_pose,
                                           sheet_samples)
from ihoi_core.evaluation.metrics import intersection_volume_cm3
from ihoi_core.evaluation.noise import PoseNoise
from ihoi_core.evaluation.refine_eval import (LEVEL_CONDITIONS, hand_touches, keypoint_targets,
                                              report_json)
from ihoi_core.evaluation.simulation import FREE_FALL_MM, simulate_object
from ihoi_core.hand_mesh import hand_mesh
from ihoi_core.progress import progress_bar
from ihoi_core.refine import RefineConfig, SdfFn, refine_hand
from ihoi_core.sdf.hand_view import Pose
from ihoi_core.types import CameraIntrinsics

HANDS = {'noisy': 'noisy articulation', 'refined': 'refined against the true object',
         'true_articulation': 'true articulation, noisy wrist and size',
         'true_grasp': 'true hand and object in place'}
METRICS = ('epe_mm', 'intersection_cm3', 'contact', 'sim_mm')
PICTURE_SAMPLES = 4
PICTURE_HANDS = {'noisy': 'noisy', 'refined': 'refined', 'true_articulation': 'true artic.'}


def hull_sdf(hull: trimesh.Trimesh) -> SdfFn:
    """Signed distance to a convex mesh, (N, 3) -> (N,) in its units: the largest distance
    above a face plane. Exact inside and where the nearest point lies on a face; near edges
    and corners outside it is smaller than the true distance (a lower bound)."""
    normals = torch.tensor(hull.face_normals, dtype=torch.float32)
    offsets = (normals * torch.tensor(hull.vertices[hull.faces[:, 0]],
                                      dtype=torch.float32)).sum(1)

    def sdf(points: torch.Tensor) -> torch.Tensor:
        return (points @ normals.T - offsets).max(dim=1).values
    return sdf


def _hand_scores(hand, true_hand, hull: trimesh.Trimesh,
                 simulate: bool) -> tuple[dict[str, float], np.ndarray | None]:
    """The scores of one hand and the simulation's end pose of the object (c_T_c, or None)."""
    verts = np.asarray(hull.vertices)
    faces = np.asarray(hull.faces)
    epe = np.linalg.norm(hand.c_keypoints - true_hand.c_keypoints, axis=1).mean() * 1000.0
    moved = (simulate_object(hand.c_mesh_vertices, hand.mesh_faces, verts, faces) if simulate
             else None)
    scores = {'epe_mm': float(epe),
              'intersection_cm3': intersection_volume_cm3(hand.c_mesh_vertices, hand.mesh_faces,
                                                          verts, faces),
              'contact': float(hand_touches(hand.c_mesh_vertices, hull_sdf(hull))),
              'sim_mm': float('nan') if moved is None else moved[0]}
    return scores, None if moved is None else moved[1]


def truth_record(index: int, sample: EvalSample, condition: str, noise: PoseNoise,
                 config: RefineConfig, seed: int, keypoint_sigma_px: float,
                 simulate: bool = True, picture: bool = False):
    """(record, picture row or None) of one sample: its four hands and their scores; (None,
    None) without a conditioning pose."""
    pose = condition_pose(sample, index, condition, noise, seed)
    if pose is None:
        return None, None
    true_hand = hand_result(sample.true_pose, sample.K)
    noisy = hand_result(pose, sample.K)
    placed = trimesh.convex.convex_hull(moved_surface(sample, pose, 'wrist', sample.c_surface))
    refined = refine_hand(hand_mesh(), noisy.articulation, noisy.scale, noisy.c_T_w, False,
                          keypoint_targets(true_hand, seed, index, keypoint_sigma_px),
                          sample.intrinsics, hull_sdf(placed), config)
    hands = {'noisy': (noisy, placed),
             'refined': (hand_result(Pose(refined.articulation.astype(np.float32), pose.scale,
                                          refined.c_T_w), sample.K), placed),
             'true_articulation': (hand_result(Pose(sample.true_pose.articulation, pose.scale,
                                                    pose.c_T_w), sample.K), placed),
             'true_grasp': (true_hand, trimesh.convex.convex_hull(sample.c_surface))}
    record = {'sample': index, 'object_id': sample.object_id, 'family': sample.family}
    ends = {}
    for name, (hand, hull) in hands.items():
        record[name], ends[name] = _hand_scores(hand, true_hand, hull, simulate)
    row = _picture_row(sample, hands, ends, record) if picture else None
    return record, row


# The side views: a virtual camera SIDE_DISTANCE_M from the object's start centre, looking at
# it from the camera's right (the hand turned 90 degrees about the vertical), gravity down.
SIDE_DISTANCE_M = 0.35
SIDE_VIEW = CameraIntrinsics(500.0, 500.0, 224.0, 224.0, 448, 448)


def _side_view(c_points: np.ndarray, centre: np.ndarray) -> np.ndarray:
    from ihoi_core.evaluation.report import novel_view
    return novel_view(c_points, centre, np.pi / 2) - centre + [0.0, 0.0, SIDE_DISTANCE_M]


def _picture_row(sample: EvalSample, hands: dict, ends: dict, record: dict,
                 size: int = 224) -> np.ndarray:
    """The image, then each of PICTURE_HANDS from the side with the object at its start (grey)
    and where the simulation left it (blue)."""
    from ihoi_core.overlay import HAND_COLOR, OBJECT_COLOR, render_mesh
    from ihoi_core.evaluation.report import label
    _, placed = hands['noisy']
    centre = np.asarray(placed.vertices).mean(0)
    tiles = [label(cv2.resize(sample.image, (size, size)), sample.object_id)]
    for name, title in PICTURE_HANDS.items():
        hand, hull = hands[name]
        side = np.full((SIDE_VIEW.height, SIDE_VIEW.width, 3), 255, np.uint8)
        verts = np.asarray(hull.vertices)
        render_mesh(side, SIDE_VIEW, _side_view(verts, centre), hull.faces,
                    np.array([170.0, 170.0, 170.0], np.float32), 0.5)
        render_mesh(side, SIDE_VIEW, _side_view(hand.c_mesh_vertices, centre), hand.mesh_faces,
                    HAND_COLOR, 0.9)
        if ends[name] is not None:
            end_verts = verts @ ends[name][:3, :3].T + ends[name][:3, 3]
            render_mesh(side, SIDE_VIEW, _side_view(end_verts, centre), hull.faces,
                        OBJECT_COLOR, 0.6)
        scores = record[name]
        tiles.append(label(cv2.resize(side, (size, size)),
                           f"{title}: IV {scores['intersection_cm3']:.1f} cm3, "
                           f"sim {scores['sim_mm']:.0f} mm"))
    return np.hstack(tiles)


def _record_in_worker(*args):
    torch.set_num_threads(1)  # one process per core
    return truth_record(*args)


def truth_records(samples: list[EvalSample], condition: str, noise: PoseNoise,
                  config: RefineConfig, seed: int, keypoint_sigma_px: float,
                  simulate: bool = True, workers: int = 1) -> tuple[list[dict], list]:
    """truth_record of every sample, in order, and the picture rows of PICTURE_SAMPLES spread
    over them; workers > 1 runs them in that many processes, one torch thread each (the
    simulation's chaos makes single results depend on the torch thread count, see
    simulation.py: compare runs made with the same workers and threads)."""
    shown = sheet_samples(len(samples), PICTURE_SAMPLES)
    args = [(i, s, condition, noise, config, seed, keypoint_sigma_px, simulate, i in shown)
            for i, s in enumerate(samples)]
    bar = progress_bar(len(samples), 'sample')
    results: dict[int, tuple] = {}
    if workers <= 1:
        for a in args:
            results[a[0]] = truth_record(*a)
            bar.set_postfix_str(a[1].object_id, refresh=False)
            bar.update()
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor
        with ProcessPoolExecutor(workers, multiprocessing.get_context('spawn')) as pool:
            for i, result in enumerate(pool.map(_record_in_worker, *zip(*args))):
                results[i] = result
                bar.set_postfix_str(samples[i].object_id, refresh=False)
                bar.update()
    bar.close()
    ordered = [results[i] for i in sorted(results)]
    return ([r for r, _ in ordered if r is not None],
            [row for _, row in ordered if row is not None])


def summarize_truth(records: list[dict], seed: int) -> dict:
    """Means with bootstrap 95% intervals per hand, and each hand's paired change from
    'noisy'; sim medians."""
    rng = np.random.default_rng(seed)
    table = {name: {m: bootstrap_mean(np.array([r[name][m] for r in records], float), rng)
                    for m in METRICS} for name in HANDS}
    change = {name: {m: bootstrap_mean(np.array([r[name][m] - r['noisy'][m] for r in records],
                                                float), rng) for m in METRICS}
              for name in HANDS if name != 'noisy'}
    medians = {name: float(np.nanmedian([r[name]['sim_mm'] for r in records]))
               if records else float('nan') for name in HANDS}
    return {'evaluated': len(records), 'table': table, 'change_from_noisy': change,
            'sim_median_mm': medians}


def markdown(summary: dict, split: str, level, config: dict) -> str:
    pose = 'MediaPipe fits' if level == 'mediapipe' else f'pose noise {level}x'
    lines = [f"# Refinement against the true object: {split}, {summary['evaluated']} samples, "
             f'{pose}', '',
             'The object is the true convex hull, exact in the conditioning wrist frame, for '
             'every hand (refine_truth.py). Means with bootstrap 95% intervals; the change '
             'rows are paired per sample.', '',
             '| hand | keypoint error mm | IV cm³ | contact ratio | sim. displacement mm (mean) '
             '| sim. median mm |', '|---|---|---|---|---|---|']

    def cells(values: dict, fmt: str) -> str:
        return ' | '.join(f'{m:{fmt}} [{lo:{fmt}}, {hi:{fmt}}]' for m, lo, hi in values.values())
    for name, title in HANDS.items():
        lines.append(f'| {title} | {cells(summary["table"][name], ".3f")} | '
                     f'{summary["sim_median_mm"][name]:.1f} |')
    for name, values in summary['change_from_noisy'].items():
        lines.append(f'| {HANDS[name]} - noisy (paired) | {cells(values, "+.3f")} | |')
    lines += ['', f"Refinement: {config['iterations']} steps of {config['lr']} rad, contact points "
              f"within {config['tau_m'] * 1000:.0f} mm, weights penetration "
              f"{config['w_penetration']:g}, contact {config['w_contact']:g}, keypoints "
              f"{config['w_keypoints']:g}.",
              f'Free fall in the simulated time: {FREE_FALL_MM:.0f} mm (simulation.py).']
    return '\n'.join(lines) + '\n'


def evaluate_refinement_truth(data_dir: Path, out_dir: Path, split: str, max_samples: int,
                              level: float | str = 1.0, keypoint_sigma_px: float = 4.0,
                              config: RefineConfig = RefineConfig(), seed: int = 0,
                              simulate: bool = True, workers: int = 1) -> dict:
    """Write refine_truth.json (the summary, then one row per sample), refine_truth.md and
    refine_truth.png."""
    everything = load_eval_samples(data_dir, split)
    if not everything:
        raise ValueError(f'split {split!r} of {data_dir} has no samples')
    noise = _noise_model(everything)  # measured on the whole split, as `ihoi eval` does
    samples = random_subset(everything, max_samples, np.random.default_rng(seed))
    records, picture = truth_records(samples, LEVEL_CONDITIONS[level], noise, config, seed,
                                     keypoint_sigma_px, simulate, workers)
    summary = summarize_truth(records, seed)
    report = {**summary, 'split': split, 'samples': len(samples), 'level': level,
              'keypoint_sigma_px': keypoint_sigma_px, 'seed': seed, 'workers': workers,
              'config': asdict(config), 'rows': records}
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / 'refine_truth.json').write_text(report_json(report))
    (out_dir / 'refine_truth.md').write_text(markdown(summary, split, level, asdict(config)))
    if picture:
        cv2.imwrite(str(out_dir / 'refine_truth.png'),
                    cv2.cvtColor(np.vstack(picture), cv2.COLOR_RGB2BGR))
    return summary
