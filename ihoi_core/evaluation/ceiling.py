"""`ihoi eval-ceiling DATA --split test -o report/`: how high the camera-frame object scores of
`ihoi eval` can go when the hand pose is wrong, whatever the network.

The object is predicted in the hand's wrist frame and moved to the camera with the estimated
wrist pose, so the wrist's error moves it too. Two predictions without any shape error show how
much of the score that costs, under the same conditions and the same noise draws as `ihoi eval`
(evaluate.condition_pose, same seed and subset):
- 'exact shape, estimated wrist': the true surface, exact in the estimated hand's wrist frame,
  moved to the camera with the estimated wrist pose: a perfect predictor in the method's frame.
- 'exact shape, depth error only': the true surface shifted only by the estimated wrist's depth
  error (camera z). A network can see where the object is in the image, but not how far away
  it is: the hand's depth sets that.
Neither is a strict bound for every method (a smeared blob can overlap a shifted surface better
than the exact shape does), but both show whether a score is reachable at a noise level.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ihoi_core.sdf.hand_view import Pose
from ihoi_core.evaluation.eval_data import EvalSample, load_eval_samples, random_subset
from ihoi_core.evaluation.evaluate import (SURFACE_POINTS, _noise_model, bootstrap_mean,
                                           condition_pose)
from ihoi_core.evaluation.metrics import point_metrics
from ihoi_core.evaluation.noise import PoseNoise

CEILINGS = {'wrist': 'exact shape, estimated wrist', 'depth': 'exact shape, depth error only'}


def moved_surface(sample: EvalSample, pose: Pose, kind: str, c_points: np.ndarray) -> np.ndarray:
    """True surface points (camera frame) as a shape-perfect prediction conditioned on pose."""
    c_T_true = sample.true_pose.c_T_w
    if kind == 'depth':
        return c_points + np.array([0.0, 0.0, pose.c_T_w[2, 3] - c_T_true[2, 3]])
    c_T_c = pose.c_T_w @ np.linalg.inv(c_T_true)  # true wrist -> estimated wrist, in the camera
    return c_points @ c_T_c[:3, :3].T + c_T_c[:3, 3]


def ceiling_records(samples: list[EvalSample], conditions: list[str], noise: PoseNoise,
                    seed: int) -> list[dict]:
    """Per sample, condition and ceiling: f5, f10, chamfer_mm and the wrist's depth error."""
    records = []
    for index, sample in enumerate(samples):
        for condition in conditions:
            pose = condition_pose(sample, index, condition, noise, seed)
            if pose is None:
                continue
            rng = np.random.default_rng([seed, index, 7])
            n = min(SURFACE_POINTS, len(sample.c_surface))
            truth = sample.c_surface[rng.choice(len(sample.c_surface), n, replace=False)]
            other = sample.c_surface[rng.choice(len(sample.c_surface), n, replace=False)]
            depth_error_mm = 1000.0 * (pose.c_T_w[2, 3] - sample.true_pose.c_T_w[2, 3])
            for kind in CEILINGS:
                scores = point_metrics(moved_surface(sample, pose, kind, other), truth)
                records.append({'sample': index, 'condition': condition, 'ceiling': kind,
                                'depth_error_mm': depth_error_mm, **scores})
    return records


def summarize_ceiling(records: list[dict], seed: int) -> dict:
    """{condition: {ceiling: {metric: {'mean', 'ci95'}}, 'median_abs_depth_error_mm'}}."""
    rng = np.random.default_rng(seed)
    out = {}
    for condition in dict.fromkeys(r['condition'] for r in records):
        rows = [r for r in records if r['condition'] == condition]
        entry = {'count': len(rows) // len(CEILINGS), 'median_abs_depth_error_mm': float(
            np.median([abs(r['depth_error_mm']) for r in rows]))}
        for kind in CEILINGS:
            sel = [r for r in rows if r['ceiling'] == kind]
            entry[kind] = {}
            for metric in ('f5', 'f10', 'chamfer_mm'):
                mean, lo, hi = bootstrap_mean(np.array([r[metric] for r in sel], float), rng)
                entry[kind][metric] = {'mean': mean, 'ci95': [lo, hi]}
        out[condition] = entry
    return out


def markdown(split: str, num_samples: int, summary: dict) -> str:
    lines = [f'# Camera-frame ceiling: {split}, {num_samples} samples', '',
             'The true surface with no shape error, placed by the conditioning hand pose '
             '(ceiling.py). Means with bootstrap 95% intervals.', '',
             '| condition | median abs. wrist depth error mm | ' + ' | '.join(
                 f'{title}: F@5 / F@10' for title in CEILINGS.values()) + ' |',
             '|---|---|' + '---|' * len(CEILINGS)]
    for condition, entry in summary.items():
        cells = [f"{entry[k]['f5']['mean']:.3f} [{entry[k]['f5']['ci95'][0]:.3f}, "
                 f"{entry[k]['f5']['ci95'][1]:.3f}] / {entry[k]['f10']['mean']:.3f}"
                 for k in CEILINGS]
        lines.append(f"| {condition} | {entry['median_abs_depth_error_mm']:.0f} | "
                     + ' | '.join(cells) + ' |')
    return '\n'.join(lines) + '\n'


def evaluate_ceiling(data_dir: Path, out_dir: Path, split: str, conditions: list[str],
                     max_samples: int, seed: int = 0) -> dict:
    """Write ceiling.json and ceiling.md into out_dir; returns the summary. The noise is
    measured on the whole split and the subset drawn as `ihoi eval` does."""
    everything = load_eval_samples(data_dir, split)
    if not everything:
        raise ValueError(f'split {split!r} of {data_dir} has no samples')
    samples = random_subset(everything, max_samples, np.random.default_rng(seed))
    records = ceiling_records(samples, conditions, _noise_model(everything), seed)
    summary = summarize_ceiling(records, seed)
    out_dir.mkdir(parents=True, exist_ok=True)
    report = {'data': str(data_dir), 'split': split, 'samples': len(samples), 'seed': seed,
              'ceilings': CEILINGS, 'results': summary}
    (out_dir / 'ceiling.json').write_text(json.dumps(report, indent=1))
    (out_dir / 'ceiling.md').write_text(markdown(split, len(samples), summary))
    return summary
