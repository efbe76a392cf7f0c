"""`ihoi eval-video`: the video layer (tracks, smoothing, fusion) on rendered sequences.

Each sequence (ihoi_core/data/sequence.py) runs through the real pipeline (MediaPipe, the fit,
the shipped object model); each frame's raw result is kept before VideoPipeline.update turns it
into the tracked one, so raw and filtered come from the same fits. Per true hand (matched to a
fitted hand by its 2D keypoints) it reports:
- jitter: RMS of the second difference over frames, of the joint angles (rad/frame^2) and of the
  wrist position (mm/frame^2), raw, filtered and of the truth itself (its motion);
- lag: the shift (frames, to 0.05) that best aligns the estimate with the truth (the peak of
  their cross-correlation, as the least squared difference), over the joint angles and over
  the wrist position; positive = the estimate is late. MediaPipe's own errors are not white and
  often larger than the motion, so the raw fits' lag against the truth is not 0 either: the
  filter's own lag is also measured against the raw fits it was given ('vs raw');
- id switches: changes of the matched track id along a true hand (a new id after leaving the
  image counts), and the frames it carried another id than its most frequent one (a one-frame
  mix-up is 2 switches and 1 frame; another hand's id kept for a while is many frames);
- object ('grasp' and 'turn' sequences, steady part): F@5 in the wrist frame per frame (raw)
  and fused, and the mesh's frame-to-frame change (Chamfer between consecutive meshes, mm);
- the object an asynchronous object stage would publish (VideoConfig.object_async): the fused
  mesh of AGES_FRAMES frames before, moved with this frame's hand; its camera-frame F@5 against
  the frame's own on the same frames;
- the extra time per frame of VideoPipeline.update.
With `depth`, each frame's exact depth goes through the RGB-D sensor model (data/depth_sensor.py,
fresh noise per frame) and into the pipeline with the image: the hands are placed by depth and
the object model gets the depth too (the RGB-D weights by default).
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ihoi_core.evaluation.metrics import nearest_distances, point_metrics, sample_surface
from ihoi_core.frames import NORM_CENTER_W, NORM_HALF_SIZE_M
from ihoi_core.fusion import FusionConfig, inside_iou
from ihoi_core.geometry import invert_transform, transform_points
from ihoi_core.sdf.meshing import mesh_from_grid

MATCH_FRACTION = 0.25  # a fit matches a true hand within this share of its keypoint box
MAX_LAG = 6  # frames searched either way
SURFACE_POINTS = 20000  # per sampling of a mesh, for the F-scores
# Per sampling of a steady-grasp mesh, for the mesh change: two samplings of one mesh are
# ~1 mm apart at 20,000 points and ~0.5 mm at 100,000 (the measure's floor).
CHANGE_POINTS = 100_000
ORACLE_RESOLUTION = 64  # points per side of the oracle fusion's grid around the object
OBSERVED_WEIGHT = 10.0  # in the oracle fusion, a grid point the depth saw counts this many frames
AGES_FRAMES = (2, 4, 6)  # object_async's shape ages measured (ihoi bench --stream-hz: ~4 at 30 Hz)


@dataclass
class _Frame:
    """What one frame gave for one true hand (None where unmatched)."""

    raw_articulation: np.ndarray
    raw_c_T_w: np.ndarray
    articulation: np.ndarray
    c_T_w: np.ndarray
    track_id: int
    raw_mesh: np.ndarray | None  # (S, 3) surface points of the per-frame object, wrist frame
    mesh: np.ndarray | None  # the fused object, wrist frame
    grid: tuple | None = None  # (grid, mirrored) of the first hand in a steady grasp frame
    depth: np.ndarray | None = None  # ... and the depth it was predicted from (with depth)
    raw_dense: np.ndarray | None = None  # (2 CHANGE_POINTS, 3) float32 of raw_mesh's surface
    dense: np.ndarray | None = None  # ... and of mesh's (the first hand, steady grasp frames)


def second_difference_rms(series: np.ndarray, runs: list[slice]) -> float:
    """RMS of the second difference along axis 0 over runs of consecutive frames."""
    values = [np.diff(series[run], 2, axis=0).ravel() for run in runs if
              run.stop - run.start >= 3]
    values = np.concatenate(values) if values else np.zeros(0)
    return float(np.sqrt((values ** 2).mean())) if len(values) else float('nan')


def lag_frames(estimate: np.ndarray, truth: np.ndarray, runs: list[slice]) -> float:
    """The shift s (frames, in 0.05 steps) that best aligns estimate (N, C) with truth (N, C):
    the peak of their cross-correlation, taken as the least mean squared difference of
    estimate[k + s] (linear between frames) and truth[k], each channel's mean offset removed,
    over the runs; > 0 = the estimate is late."""
    shifts = np.arange(-MAX_LAG, MAX_LAG + 1e-9, 0.05)
    cost = np.zeros(len(shifts))
    count = 0
    for run in runs:
        e, t = estimate[run], truth[run]
        n = len(e)
        if n <= 2 * MAX_LAG + 2:
            continue
        k = np.arange(MAX_LAG, n - MAX_LAG - 1)  # frames every shift can reach
        count += len(k)
        for i, shift in enumerate(shifts):
            position = k + shift
            low = np.floor(position).astype(int)
            w = (position - low)[:, None]
            shifted = e[low] * (1 - w) + e[low + 1] * w
            difference = shifted - t[k]
            cost[i] += ((difference - difference.mean(0)) ** 2).sum()
    if count == 0:
        return float('nan')
    return float(shifts[int(np.argmin(cost))])


def _runs(mask: np.ndarray) -> list[slice]:
    """Slices of the consecutive True stretches of a (N,) mask."""
    runs, start = [], None
    for k, on in enumerate([*mask, False]):
        if on and start is None:
            start = k
        elif not on and start is not None:
            runs.append(slice(start, k))
            start = None
    return runs


def match_truth(true_keypoints: list[np.ndarray], hands: list) -> list[int | None]:
    """For each true hand's (21, 2) keypoints, the index of its fitted hand (one-to-one, by
    mean keypoint error, within MATCH_FRACTION of its box), or None."""
    from scipy.optimize import linear_sum_assignment
    out = [None] * len(true_keypoints)
    if not hands:
        return out
    errors = np.array([[np.linalg.norm(h.keypoints_2d - kp, axis=1).mean() for h in hands]
                       for kp in true_keypoints])
    limits = np.array([MATCH_FRACTION * np.ptp(kp, 0).max() for kp in true_keypoints])
    errors = np.where(errors <= limits[:, None], errors, 1e9)
    for j, i in zip(*linear_sum_assignment(errors)):
        if errors[j, i] < 1e9:
            out[j] = int(i)
    return out


def _w_points(mesh, c_T_w: np.ndarray, rng: np.random.Generator,
              points: int = SURFACE_POINTS, dtype=np.float64) -> np.ndarray | None:
    """(2 points, 3) wrist-frame points on a camera-frame mesh: two independent samplings,
    whose distance is the sampling floor of the mesh-change measure."""
    if mesh is None or len(mesh.faces) == 0:
        return None
    c_points = sample_surface(mesh.c_vertices, mesh.faces, 2 * points, rng)
    return transform_points(invert_transform(np.asarray(c_T_w, np.float64)),
                            c_points).astype(dtype, copy=False)


def run_sequence(sequence, video, rng: np.random.Generator, depth: bool = False
                 ) -> tuple[list, list[float], list[float]]:
    """Per true hand a list (per frame) of _Frame or None, the update times (ms) and the times
    of the per-frame meshing that fusion skips (ms, with fusion on). depth: feed each frame's
    depth through the sensor model (the sequence must have it)."""
    from ihoi_core.data.depth_sensor import simulate_depth
    from ihoi_core.sdf.object_model import grid_mesh
    if depth and sequence.depth is None:
        raise ValueError('this sequence has no depth: render it again with ihoi data sequence')
    n = len(sequence.images)
    frames = [[None] * n for _ in sequence.hands]
    update_ms, skipped_ms = [], []
    for k, image in enumerate(sequence.images):
        depth_kw = {'depth': simulate_depth(sequence.depth[k], rng)} if depth else {}
        result = video.pipeline(image, sequence.intrinsics, **depth_kw)
        grids = video.recorder.take() if video.recorder is not None else {}
        raw_hands = list(result.hands)
        raw_meshes = {id(item.hand): item.mesh for item in result.objects}
        if grids:
            start = time.perf_counter()
            max_gap = video.recorder.model.config.max_gap_to_hand_m
            for hand in raw_hands:
                if id(hand) in grids and raw_meshes.get(id(hand)) is None:
                    grid, mirrored = grids[id(hand)]
                    raw_meshes[id(hand)] = grid_mesh(grid, hand, mirrored, max_gap)[0]
            skipped_ms.append((time.perf_counter() - start) * 1000.0)
        start = time.perf_counter()
        video.update(result, k / sequence.fps, grids)
        update_ms.append((time.perf_counter() - start) * 1000.0)
        meshes = {id(item.hand): item.mesh for item in result.objects}
        matches = match_truth([t.keypoints_2d[k] for t in sequence.hands], raw_hands)
        for j, i in enumerate(matches):
            if i is None:
                continue
            raw, hand = raw_hands[i], result.hands[i]
            frame = _Frame(
                raw.articulation, raw.c_T_w, hand.articulation, hand.c_T_w, hand.track_id,
                _w_points(raw_meshes.get(id(raw)), raw.c_T_w, rng),
                _w_points(meshes.get(id(hand)), hand.c_T_w, rng))
            if j == 0 and sequence.grasped[k]:
                if id(raw) in grids:
                    frame.grid, frame.depth = grids[id(raw)], depth_kw.get('depth')
                frame.raw_dense = _w_points(raw_meshes.get(id(raw)), raw.c_T_w, rng,
                                            CHANGE_POINTS, np.float32)
                frame.dense = _w_points(meshes.get(id(hand)), hand.c_T_w, rng, CHANGE_POINTS,
                                        np.float32)
            frames[j][k] = frame
    return frames, update_ms, skipped_ms


def hand_figures(truth, frames: list) -> dict:
    """Jitter, lag and id switches of one true hand."""
    matched = np.array([f is not None for f in frames])
    runs = _runs(matched)
    idx = np.flatnonzero(matched)
    out = {'handedness': truth.handedness, 'frames': len(frames),
           'matched_frames': int(matched.sum())}
    if len(idx) < 3:
        return out

    def series(get):
        values = np.zeros((len(frames),) + np.shape(get(frames[idx[0]])))
        for k in idx:
            values[k] = get(frames[k])
        return values.reshape(len(frames), -1)
    raw_art, art = series(lambda f: f.raw_articulation), series(lambda f: f.articulation)
    raw_t = series(lambda f: f.raw_c_T_w[:3, 3]) * 1000.0
    t = series(lambda f: f.c_T_w[:3, 3]) * 1000.0
    true_art = truth.articulation.reshape(len(frames), -1)
    true_t = truth.c_T_w[:, :3, 3] * 1000.0
    out['joint_jitter_raw'] = second_difference_rms(raw_art, runs)
    out['joint_jitter_filtered'] = second_difference_rms(art, runs)
    out['joint_jitter_truth'] = second_difference_rms(true_art, runs)
    out['wrist_jitter_raw_mm'] = second_difference_rms(raw_t, runs)
    out['wrist_jitter_filtered_mm'] = second_difference_rms(t, runs)
    out['wrist_jitter_truth_mm'] = second_difference_rms(true_t, runs)
    out['joint_lag_raw'] = lag_frames(raw_art, true_art, runs)
    out['joint_lag_filtered'] = lag_frames(art, true_art, runs)
    out['wrist_lag_raw'] = lag_frames(raw_t, true_t, runs)
    out['wrist_lag_filtered'] = lag_frames(t, true_t, runs)
    # The filter's own lag: the filtered against the raw fits it was given (no fitting error).
    out['joint_lag_vs_raw'] = lag_frames(art, raw_art, runs)
    out['wrist_lag_vs_raw'] = lag_frames(t, raw_t, runs)
    ids = [frames[k].track_id for k in idx]
    out['track_ids'] = sorted(set(ids))
    out['id_switches'] = int(sum(a != b for a, b in zip(ids, ids[1:])))
    out['frames_off_id'] = frames_off_id(ids)
    return out


def frames_off_id(ids: list[int]) -> int:
    """Frames whose id is not the most frequent one of the sequence (ties: the first seen)."""
    if not ids:
        return 0
    main = max(dict.fromkeys(ids), key=ids.count)
    return sum(i != main for i in ids)


def object_figures(sequence, frames: list) -> dict:
    """Per-frame against fused object over the steady grasp (first hand, wrist frame)."""
    steady = [k for k in np.flatnonzero(sequence.grasped) if frames[k] is not None]
    if not len(sequence.o_surface) or not steady:
        return {}
    raw_f, fused_f, raw_change, fused_change, raw_floor, fused_floor = [], [], [], [], [], []
    raw_c, fused_c = [], []
    c_truths, fused_c_by_frame = {}, {}  # for the aged objects: the truth, the own F@5
    previous = None
    for k in steady:
        w_truth = transform_points(sequence.w_T_o[k], sequence.o_surface)
        c_truths[k] = c_truth = transform_points(sequence.hands[0].c_T_w[k], w_truth)
        frame = frames[k]
        for points, c_T_w, scores, c_scores in ((frame.raw_mesh, frame.raw_c_T_w, raw_f, raw_c),
                                                (frame.mesh, frame.c_T_w, fused_f, fused_c)):
            if points is not None:
                scores.append(point_metrics(points[:SURFACE_POINTS], w_truth)['f5'])
                c_points = transform_points(np.asarray(c_T_w, np.float64),
                                            points[:SURFACE_POINTS])
                c_scores.append(point_metrics(c_points, c_truth)['f5'])
        if frame.mesh is not None:
            fused_c_by_frame[k] = fused_c[-1]
        if previous is not None:
            for now, before, changes, floors in (
                    (frame.raw_dense, previous.raw_dense, raw_change, raw_floor),
                    (frame.dense, previous.dense, fused_change, fused_floor)):
                if now is not None and before is not None:
                    n = CHANGE_POINTS
                    changes.append(chamfer_mm(now[:n], before[:n]))
                    floors.append(0.5 * (chamfer_mm(now[:n], now[n:])
                                         + chamfer_mm(before[:n], before[n:])))
        previous = frame
    mean = (lambda v: float(np.mean(v)) if v else float('nan'))
    aged = {f'f5_camera_aged_{age}': aged_f5_ratio(frames, c_truths, fused_c_by_frame, age)
            for age in AGES_FRAMES}
    return {'steady_frames': len(steady), 'f5_per_frame': mean(raw_f), 'f5_fused': mean(fused_f),
            **aged,
            'f5_fused_last': fused_f[-1] if fused_f else float('nan'),
            'f5_camera_per_frame': mean(raw_c), 'f5_camera_fused': mean(fused_c),
            'f5_best_frame': max(raw_f) if raw_f else float('nan'),
            **bias_figures(sequence, [(k, frames[k].grid) for k in steady]),
            'f5_oracle_fusion': oracle_fusion_f5(sequence, [(k, frames[k]) for k in steady]),
            'mesh_change_per_frame_mm': mean(raw_change), 'mesh_change_fused_mm':
            mean(fused_change), 'mesh_change_floor_per_frame_mm': mean(raw_floor),
            'mesh_change_floor_fused_mm': mean(fused_floor)}


def aged_f5_ratio(frames: list, c_truths: dict[int, np.ndarray], own_f5: dict[int, float],
                  age: int) -> float:
    """Camera-frame F@5 of the fused object `age` frames old, moved with each frame's hand (the
    wrist-frame shape of frame k - age at frame k's pose), over the frame's own (`own_f5`, by
    frame), on the frames of `c_truths` (their true camera-frame surfaces) where both exist."""
    aged, now = [], []
    for k, c_truth in c_truths.items():
        old = frames[k - age] if k >= age else None
        if old is None or old.mesh is None or k not in own_f5:
            continue
        c_points = transform_points(np.asarray(frames[k].c_T_w, np.float64),
                                    old.mesh[:SURFACE_POINTS])
        aged.append(point_metrics(c_points, c_truth)['f5'])
        now.append(own_f5[k])
    return float(np.mean(aged) / np.mean(now)) if now and np.mean(now) > 0 else float('nan')


def chamfer_mm(a_points: np.ndarray, b_points: np.ndarray) -> float:
    """Symmetric mean nearest distance of two point sets (metres), in mm."""
    return 500.0 * (nearest_distances(a_points, b_points).mean()
                    + nearest_distances(b_points, a_points).mean())


def sdf_at(grid: np.ndarray, mirrored: bool, w_points: np.ndarray) -> np.ndarray:
    """(N,) SDF (metres) of a normalized-box grid (indexed [x, y, z]) at wrist-frame points,
    trilinear; points outside the box take the nearest border value."""
    import torch
    n_points = (w_points @ np.diag([1.0, 1.0, -1.0]) if mirrored else w_points) - NORM_CENTER_W
    n_points = n_points / NORM_HALF_SIZE_M
    volume = torch.from_numpy(np.ascontiguousarray(grid, np.float32))[None, None]
    coords = torch.from_numpy(np.ascontiguousarray(n_points[:, ::-1], np.float32))
    values = torch.nn.functional.grid_sample(volume, coords.reshape(1, 1, 1, -1, 3),
                                             padding_mode='border', align_corners=True)
    return values.reshape(-1).numpy().astype(np.float64) * NORM_HALF_SIZE_M


def oracle_fusion_f5(sequence, rows: list[tuple[int, _Frame]]) -> float:
    """F@5 of the steady frames' grids fused in the object's true frame: what a fusion with a
    perfect registration of the object could reach (against the camera-frame F@5 per frame).
    Each grid is placed by its own fitted hand; with depth, the grid points that the frame's
    depth saw (free space in front of a reading, or its surface) count OBSERVED_WEIGHT times."""
    rows = [(k, f) for k, f in rows if f.grid is not None]
    if len(rows) < 2:
        return float('nan')
    from skimage import measure
    lo, hi = sequence.o_surface.min(0) - 0.03, sequence.o_surface.max(0) + 0.03
    n = ORACLE_RESOLUTION
    axes = [np.linspace(lo[i], hi[i], n) for i in range(3)]
    o_points = np.stack(np.meshgrid(*axes, indexing='ij'), -1).reshape(-1, 3)
    truncation = FusionConfig().truncation * NORM_HALF_SIZE_M
    total, weight = np.zeros(len(o_points)), np.zeros(len(o_points))
    K = sequence.intrinsics
    for k, frame in rows:
        c_points = transform_points(sequence.hands[0].c_T_w[k] @ sequence.w_T_o[k], o_points)
        w_points = transform_points(invert_transform(np.asarray(frame.raw_c_T_w, np.float64)),
                                    c_points)
        values = np.clip(sdf_at(frame.grid[0], frame.grid[1], w_points), -truncation,
                         truncation)
        weights = np.ones(len(o_points))
        if frame.depth is not None:
            uv = np.rint(K.project(c_points)).astype(np.int64)
            inside = ((uv >= 0) & (uv < [K.width, K.height])).all(1) & (c_points[:, 2] > 0)
            reading = np.zeros(len(o_points))
            reading[inside] = frame.depth[uv[inside, 1], uv[inside, 0]]
            seen = (reading > 0) & (reading - c_points[:, 2] > -truncation)
            weights[seen] = OBSERVED_WEIGHT
        total += weights * values
        weight += weights
    fused = (total / weight).reshape(n, n, n)
    if not (fused < 0).any() or not (fused > 0).any():
        return 0.0
    verts, faces, _, _ = measure.marching_cubes(fused, 0.0, spacing=tuple((hi - lo) / (n - 1)))
    o_pred = sample_surface(verts + lo, faces, SURFACE_POINTS, np.random.default_rng(0))
    return point_metrics(o_pred, sequence.o_surface)['f5']


def bias_figures(sequence, grids: list[tuple[int, tuple | None]], points: int = 4000) -> dict:
    """What averaging or choosing the per-frame grids can reach: their SDF at the true surface
    (wrist frame, where the per-frame F@5 compares them), split into the part shared by all frames
    (the bias, which the average keeps) and the frame-to-frame part (which it removes).
    'within_5mm' is the share of the true surface where |SDF| < 5 mm: per frame, and of the
    frames' mean field (the limit of an average over many frames). 'f5_mean_field': F@5 of
    the mesh of that mean (truncated as the fusion does, every steady frame at weight 1, no
    resets), against each frame's truth; 'f5_medoid_field': the same of the steady frames'
    medoid (the grid whose occupancy overlaps the others' most), chosen once the grasp is over."""
    rows = [(k, g) for k, g in grids if g is not None]
    if len(rows) < 2:
        return {}
    step = max(len(sequence.o_surface) // points, 1)
    o_points = sequence.o_surface[::step]
    errors = np.stack([sdf_at(g[0], g[1], transform_points(sequence.w_T_o[k], o_points))
                       for k, g in rows]) * 1000.0  # (K, P) mm; the truth is 0 there
    bias = errors.mean(0)
    rms = (lambda v: float(np.sqrt((v ** 2).mean())))
    truncation = FusionConfig().truncation
    clipped = [np.clip(g[0], -truncation, truncation) for _, g in rows]
    insides = [(grid < 0).ravel() for grid in clipped]
    overlaps = [sum(inside_iou(a, b) for b in insides) for a in insides]
    medoid_grid = clipped[int(np.argmax(overlaps))]
    same_side = all(g[1] == rows[0][1][1] for _, g in rows)
    f5 = {name: _steady_f5(sequence, grid, rows) if same_side else float('nan')
          for name, grid in (('mean', np.mean(clipped, axis=0)), ('medoid', medoid_grid))}
    return {'f5_mean_field': f5['mean'], 'f5_medoid_field': f5['medoid'],
            'sdf_error_rms_mm': rms(errors), 'sdf_bias_rms_mm': rms(bias),
            'sdf_deviation_rms_mm': rms(errors - bias),
            'within_5mm_per_frame': float((np.abs(errors) < 5.0).mean()),
            'within_5mm_mean_field': float((np.abs(bias) < 5.0).mean())}


def _steady_f5(sequence, grid: np.ndarray, rows: list[tuple[int, tuple]]) -> float:
    """Mean F@5 (wrist frame) of one grid's mesh against the truth of each of `rows`' frames
    (the side of the first row's hand)."""
    mesh, _ = mesh_from_grid(grid)
    if mesh is None:
        return float('nan')
    n_verts, faces = mesh
    w_verts = n_verts.astype(np.float64) * NORM_HALF_SIZE_M + NORM_CENTER_W
    if rows[0][1][1]:  # mirrored: a left hand's box
        w_verts, faces = w_verts @ np.diag([1.0, 1.0, -1.0]), faces[:, ::-1]
    w_points = sample_surface(w_verts, faces, SURFACE_POINTS, np.random.default_rng(0))
    return float(np.mean([point_metrics(w_points, transform_points(
        sequence.w_T_o[k], sequence.o_surface))['f5'] for k, _ in rows]))


def evaluate_sequences(paths: list[Path], video_config, checkpoint: str = '',
                       seed: int = 0, depth: bool = False) -> dict:
    """The figures of every sequence file, and their summary over the sequences (with `depth`:
    RGB-D, module doc)."""
    from ihoi_core.data.sequence import load_sequence
    from ihoi_core.object_loading import load_object_model
    from ihoi_core.pipeline import Pipeline, PipelineConfig
    from ihoi_core.video import VideoPipeline
    object_model = load_object_model(checkpoint)
    pipeline = Pipeline(PipelineConfig(hand='all'), object_model)
    rng = np.random.default_rng(seed)
    report = {'sequences': []}
    try:
        for path in paths:
            sequence = load_sequence(path)
            video = VideoPipeline(pipeline, video_config)
            frames, update_ms, skipped_ms = run_sequence(sequence, video, rng, depth)
            if video.recorder is not None:
                pipeline.object_model = video.recorder.model  # the next sequence wraps anew
            report['sequences'].append({
                'path': str(path), 'kind': sequence.kind,
                'hands': [hand_figures(t, f) for t, f in zip(sequence.hands, frames)],
                'object': object_figures(sequence, frames[0]),
                'update_ms_median': float(np.median(update_ms)),
                'skipped_mesh_ms_median': float(np.median(skipped_ms)) if skipped_ms else 0.0,
                'update_ms_p90': float(np.percentile(update_ms, 90))})
    finally:
        pipeline.close()
    report['summary'] = summary(report['sequences'])
    return report


def summary(sequences: list[dict]) -> dict:
    """Means over hands (jitter ratios, lags), totals (id switches), object ratios."""
    hands = [h for s in sequences for h in s['hands'] if 'joint_jitter_raw' in h]
    mean = (lambda key: float(np.nanmean([h[key] for h in hands])) if hands else float('nan'))
    out = {'hands': len(hands),
           'joint_jitter_ratio': float(np.nanmean([h['joint_jitter_filtered']
                                                   / h['joint_jitter_raw'] for h in hands])),
           'wrist_jitter_ratio': float(np.nanmean([h['wrist_jitter_filtered_mm']
                                                   / h['wrist_jitter_raw_mm'] for h in hands])),
           'joint_lag_filtered': mean('joint_lag_filtered'),
           'wrist_lag_filtered': mean('wrist_lag_filtered'),
           'joint_lag_raw': mean('joint_lag_raw'), 'wrist_lag_raw': mean('wrist_lag_raw'),
           'joint_lag_vs_raw': mean('joint_lag_vs_raw'),
           'wrist_lag_vs_raw': mean('wrist_lag_vs_raw'),
           'id_switches': int(sum(h.get('id_switches', 0) for h in hands)),
           'id_switches_two_hands': int(sum(h.get('id_switches', 0) for s in sequences
                                            if len(s['hands']) > 1 for h in s['hands'])),
           'frames_off_id': int(sum(h.get('frames_off_id', 0) for h in hands)),
           'update_ms_median': float(np.median([s['update_ms_median'] for s in sequences])),
           'skipped_mesh_ms_median': float(np.median([s.get('skipped_mesh_ms_median', 0.0)
                                                      for s in sequences]))}
    objects = [s['object'] for s in sequences if s['object']]
    if objects:
        out['f5_ratio'] = float(np.nanmean([o['f5_fused'] / o['f5_per_frame'] for o in objects
                                            if o['f5_per_frame'] > 0]))
        out['f5_camera_ratio'] = float(np.nanmean(
            [o['f5_camera_fused'] / o['f5_camera_per_frame'] for o in objects
             if o['f5_camera_per_frame'] > 0]))
        out['f5_camera_ratio_oracle_fusion'] = float(np.nanmean(
            [o['f5_oracle_fusion'] / o['f5_camera_per_frame'] for o in objects
             if o['f5_camera_per_frame'] > 0]))
        for age in AGES_FRAMES:
            out[f'f5_camera_aged_{age}'] = float(np.nanmean(
                [o.get(f'f5_camera_aged_{age}', np.nan) for o in objects]))
        out['f5_ratio_mean_field'] = float(np.nanmean(
            [o.get('f5_mean_field', np.nan) / o['f5_per_frame'] for o in objects
             if o['f5_per_frame'] > 0]))
        out['f5_ratio_medoid_field'] = float(np.nanmean(
            [o.get('f5_medoid_field', np.nan) / o['f5_per_frame'] for o in objects
             if o['f5_per_frame'] > 0]))
        out['f5_ratio_best_frame'] = float(np.nanmean(
            [o['f5_best_frame'] / o['f5_per_frame'] for o in objects if o['f5_per_frame'] > 0]))
        with_bias = [o for o in objects if 'sdf_bias_rms_mm' in o]
        for key in ('sdf_error_rms_mm', 'sdf_bias_rms_mm', 'sdf_deviation_rms_mm',
                    'within_5mm_per_frame', 'within_5mm_mean_field'):
            out[key] = float(np.mean([o[key] for o in with_bias])) if with_bias else float('nan')
        # Above the sampling floor (two samplings of one mesh are ~0.5 mm apart at
        # CHANGE_POINTS): the change of the surfaces themselves.
        out['mesh_change_ratio_above_floor'] = float(np.nanmean(
            [max(o['mesh_change_fused_mm'] - o['mesh_change_floor_fused_mm'], 0.0)
             / (o['mesh_change_per_frame_mm'] - o['mesh_change_floor_per_frame_mm'])
             for o in objects]))
        out['mesh_change_ratio'] = float(np.nanmean(
            [o['mesh_change_fused_mm'] / o['mesh_change_per_frame_mm'] for o in objects]))
    return out


def format_report(report: dict) -> str:
    """A few lines per sequence and the summary against the goals."""
    lines = []
    for s in report['sequences']:
        lines.append(f"{s['path']} ({s['kind']}): update {s['update_ms_median']:.1f} ms median, "
                     f"per-frame meshing skipped {s.get('skipped_mesh_ms_median', 0.0):.1f} ms")
        for h in s['hands']:
            if 'joint_jitter_raw' not in h:
                lines.append(f"  {h['handedness']}: matched in {h['matched_frames']} frames")
                continue
            lines.append(
                f"  {h['handedness']}: {h['matched_frames']}/{h['frames']} frames; joint jitter "
                f"{h['joint_jitter_raw']:.4f} -> {h['joint_jitter_filtered']:.4f} rad/frame^2 "
                f"(truth {h['joint_jitter_truth']:.4f}); wrist {h['wrist_jitter_raw_mm']:.2f} -> "
                f"{h['wrist_jitter_filtered_mm']:.2f} mm (truth {h['wrist_jitter_truth_mm']:.2f});"
                f" lag joints {h['joint_lag_raw']:+.2f} -> {h['joint_lag_filtered']:+.2f}, wrist "
                f"{h['wrist_lag_raw']:+.2f} -> {h['wrist_lag_filtered']:+.2f} frames (vs raw "
                f"{h['joint_lag_vs_raw']:+.2f}, {h['wrist_lag_vs_raw']:+.2f}); ids "
                f"{h['track_ids']}, {h['id_switches']} switches, {h['frames_off_id']} frames on "
                f"another id")
        o = s['object']
        if o:
            lines.append(f"  object over {o['steady_frames']} steady frames: F@5 per frame "
                         f"{o['f5_per_frame']:.3f}, fused {o['f5_fused']:.3f} (last "
                         f"{o['f5_fused_last']:.3f}); camera frame "
                         f"{o['f5_camera_per_frame']:.3f}, fused {o['f5_camera_fused']:.3f}, "
                         f"fused in the true object frame {o['f5_oracle_fusion']:.3f}; "
                         f"mesh change "
                         f"{o['mesh_change_per_frame_mm']:.2f}"
                         f" -> {o['mesh_change_fused_mm']:.2f} mm (sampling floor "
                         f"{o['mesh_change_floor_per_frame_mm']:.2f}, "
                         f"{o['mesh_change_floor_fused_mm']:.2f}); mean field "
                         f"{o.get('f5_mean_field', float('nan')):.3f}, medoid "
                         f"{o.get('f5_medoid_field', float('nan')):.3f}, best frame "
                         f"{o['f5_best_frame']:.3f}; SDF at the true surface: error "
                         f"{o.get('sdf_error_rms_mm', float('nan')):.1f} mm RMS = bias "
                         f"{o.get('sdf_bias_rms_mm', float('nan')):.1f} + deviation "
                         f"{o.get('sdf_deviation_rms_mm', float('nan')):.1f}; within 5 mm "
                         f"{o.get('within_5mm_per_frame', float('nan')):.2f} per frame, "
                         f"{o.get('within_5mm_mean_field', float('nan')):.2f} for the mean")
    m = report['summary']
    lines.append(f"summary over {m['hands']} hands: jitter ratio joints "
                 f"{m['joint_jitter_ratio']:.2f}, wrist {m['wrist_jitter_ratio']:.2f} (goal <= "
                 f"0.5); lag joints {m['joint_lag_filtered']:+.2f}, wrist "
                 f"{m['wrist_lag_filtered']:+.2f} frames (raw {m['joint_lag_raw']:+.2f}, "
                 f"{m['wrist_lag_raw']:+.2f}; filtered vs raw {m['joint_lag_vs_raw']:+.2f}, "
                 f"{m['wrist_lag_vs_raw']:+.2f}; goal <= 1); id switches {m['id_switches']} (two-"
                 f"hand sequences {m['id_switches_two_hands']}; goal 0), {m['frames_off_id']} "
                 f"frames on another id; update "
                 f"{m['update_ms_median']:.1f} ms/frame median (goal <= 10), per-frame meshing "
                 f"skipped {m['skipped_mesh_ms_median']:.1f} ms")
    if 'f5_ratio' in m:
        lines.append(f"object: fused/per-frame F@5 {m['f5_ratio']:.2f} (goal >= 1.2; camera "
                     f"frame {m['f5_camera_ratio']:.2f}; fused in the true object frame "
                     f"{m['f5_camera_ratio_oracle_fusion']:.2f}), mesh "
                     f"change ratio {m['mesh_change_ratio']:.2f}, above the sampling floor "
                     f"{m['mesh_change_ratio_above_floor']:.2f} (goal <= 0.3); ceiling: the mean "
                     f"of all steady frames' grids {m['f5_ratio_mean_field']:.2f}x, their "
                     f"medoid {m['f5_ratio_medoid_field']:.2f}x, the best "
                     f"single frame {m['f5_ratio_best_frame']:.2f}x; SDF at the true "
                     f"surface: bias {m['sdf_bias_rms_mm']:.1f} mm RMS, deviation "
                     f"{m['sdf_deviation_rms_mm']:.1f} mm (of {m['sdf_error_rms_mm']:.1f}); "
                     f"within 5 mm {m['within_5mm_per_frame']:.2f} per frame, "
                     f"{m['within_5mm_mean_field']:.2f} for the mean field")
        aged = ', '.join(f"{age} frames {m[f'f5_camera_aged_{age}']:.3f}x" for age in AGES_FRAMES)
        lines.append(f'object_async: camera-frame F@5 of the fused object moved with the hand '
                     f'from {aged} (against its own frame)')
    return '\n'.join(lines)


def write_report(report: dict, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=1))
