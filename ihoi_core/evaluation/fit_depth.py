"""Where the hand fit's depth error comes from, on rendered grasps with known truth.

    python -m ihoi_core.evaluation.fit_depth data/grasps_eval --split test --max-samples 260 \
        [--json out.json]

Runs MediaPipe on each render (the right hand nearest to the true keypoints) and reports the
wrist's relative depth error, fitted z / true z - 1, of:
- 'fit': the pipeline's keypoint fit (hand_fit.fit_hand), size estimated from the image;
- 'fit, known size': the same with the true hand length (HandFitConfig.hand_length_m);
- 'true shape, PnP': the true articulation and size, posed by PnP on MediaPipe's 2D keypoints:
  the error left when only the 2D keypoints are MediaPipe's.
It also reports how far MediaPipe's 2D keypoints are from the true ones (px) and how much
larger they spread around their centre ('extent', relative).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np

from ihoi_core.hand_fit import HandFitConfig, fit_hand
from ihoi_core.hand_model import HAND_LENGTH_M, forward_kinematics_np
from ihoi_core.evaluation.eval_data import EvalSample, load_eval_samples


def _extent(uv: np.ndarray) -> float:
    return float(np.linalg.norm(uv - uv.mean(0), axis=1).mean())


def sample_errors(sample: EvalSample, detections: list) -> dict[str, float] | None:
    """The errors of one render, or None if MediaPipe found no right hand near the truth."""
    pose = sample.true_pose
    _, w_kp = forward_kinematics_np(pose.articulation.astype(np.float64), pose.scale)
    c_true = w_kp @ pose.c_T_w[:3, :3].T + pose.c_T_w[:3, 3]
    uv_true = sample.intrinsics.project(c_true)
    if not detections:
        return None
    det = min(detections, key=lambda d: np.linalg.norm(d.keypoints_2d - uv_true, axis=1).mean())
    if det.handedness != 'right':
        return None
    z_true = pose.c_T_w[2, 3]
    out = {}
    for name, config in (('fit', HandFitConfig()),
                         ('fit, known size', HandFitConfig(hand_length_m=pose.scale
                                                           * HAND_LENGTH_M))):
        fit = fit_hand(det.keypoints_2d, det.world_keypoints, 'right', sample.intrinsics, config)
        out[name] = fit.c_T_w[2, 3] / z_true - 1.0
    rvec = cv2.Rodrigues(pose.c_T_w[:3, :3])[0]
    tvec = pose.c_T_w[:3, 3].reshape(3, 1).copy()
    ok, rvec, tvec = cv2.solvePnP(w_kp, det.keypoints_2d, sample.intrinsics.K, None, rvec, tvec,
                                  useExtrinsicGuess=True, flags=cv2.SOLVEPNP_ITERATIVE)
    out['true shape, PnP'] = float(tvec.ravel()[2]) / z_true - 1.0 if ok else float('nan')
    out['keypoints_px'] = float(np.linalg.norm(det.keypoints_2d - uv_true, axis=1).mean())
    out['extent'] = _extent(det.keypoints_2d) / _extent(uv_true) - 1.0
    return out


def summarize(rows: list[dict[str, float]]) -> dict[str, dict[str, float]]:
    """Mean, RMS and median absolute value of each error over the renders."""
    out = {}
    for key in rows[0]:
        v = np.array([r[key] for r in rows], float)
        v = v[np.isfinite(v)]
        out[key] = {'mean': float(v.mean()), 'rms': float(np.sqrt((v ** 2).mean())),
                    'median_abs': float(np.median(np.abs(v)))}
    return out


def main(argv=None) -> int:
    from ihoi_core.mediapipe_hands import DetectorConfig, MediaPipeHands
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('data', type=Path)
    parser.add_argument('--split', default='test')
    parser.add_argument('--max-samples', type=int, default=260, help='the first N renders')
    parser.add_argument('--json', type=Path, help='also write the summary here')
    args = parser.parse_args(argv)
    try:
        samples = load_eval_samples(args.data, args.split)[:args.max_samples]
    except (FileNotFoundError, ValueError) as error:
        raise SystemExit(f'fit_depth: error: {error}') from None
    detector = MediaPipeHands(DetectorConfig())
    rows = [r for r in (sample_errors(s, detector.detect(np.ascontiguousarray(s.image)))
                        for s in samples) if r is not None]
    if not rows:
        raise SystemExit('MediaPipe found no right hand in these renders')
    summary = summarize(rows)
    print(f'{len(rows)} of {len(samples)} renders with a right hand found')
    for key, s in summary.items():
        print(f"{key:16s} mean {s['mean']:+.3f}  rms {s['rms']:.3f}  median |.| "
              f"{s['median_abs']:.3f}")
    if args.json:
        args.json.write_text(json.dumps({'renders': len(rows), 'split': args.split,
                                         'summary': summary}, indent=1))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
