"""Found rate of MediaPipe on small hands, with and without the tiled second pass.

    python -m ihoi_core.evaluation.small_hands DATA --n 60 --budget-ms 150 [--images DIR]

Test images: each render of DATA (a data engine set) is downscaled so that its true keypoint
box spans a side fraction drawn from U(min, max) of a 640x480 frame, and pasted at a random
place into a random data-engine background. A hand counts as found when a detection's keypoint
box centre lies within half the true box side of the true centre. Both detectors see the same
frames, interleaved, so the timing ratio holds on a busy machine. --images adds the photos of a
folder (no truth: found = any hand).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import cv2
import numpy as np

from ihoi_core.data.backgrounds import random_background
from ihoi_core.evaluation.eval_data import hand_result, load_eval_samples
from ihoi_core.image_io import read_image_rgb
from ihoi_core.mediapipe_hands import DetectorConfig, MediaPipeHands

FRAME_W, FRAME_H = 640, 480


def small_hand_frame(image: np.ndarray, keypoints_2d: np.ndarray, fraction: float,
                     rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """`image` shrunk so that its keypoint box side is `fraction` of FRAME_W, pasted into a
    FRAME_W x FRAME_H background; returns the frame (uint8) and the keypoints in it."""
    box = float((keypoints_2d.max(0) - keypoints_2d.min(0)).max())
    scale = fraction * FRAME_W / box
    h, w = image.shape[:2]
    small = cv2.resize(image, (max(int(round(w * scale)), 1), max(int(round(h * scale)), 1)),
                       interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
    keypoints = keypoints_2d * np.array([small.shape[1] / w, small.shape[0] / h])
    # A render larger than the frame keeps the part around the hand.
    centre = (keypoints.max(0) + keypoints.min(0)) / 2
    crop = []
    for axis, limit in ((0, FRAME_W), (1, FRAME_H)):
        length = small.shape[1 - axis]
        start = int(np.clip(round(centre[axis] - limit / 2), 0, max(length - limit, 0)))
        crop.append((start, min(start + limit, length)))
    (cx0, cx1), (cy0, cy1) = crop
    small, keypoints = small[cy0:cy1, cx0:cx1], keypoints - np.array([cx0, cy0])
    linear = random_background(rng, FRAME_H, FRAME_W)
    frame = (np.clip(linear, 0.0, 1.0) ** (1 / 2.2) * 255).astype(np.uint8)
    x0 = int(rng.integers(0, FRAME_W - small.shape[1] + 1))
    y0 = int(rng.integers(0, FRAME_H - small.shape[0] + 1))
    frame[y0:y0 + small.shape[0], x0:x0 + small.shape[1]] = small
    return frame, keypoints + np.array([x0, y0])


def found(detections: list, keypoints_2d: np.ndarray) -> bool:
    """Whether a detection matches the true hand (box centres within half its side)."""
    centre = (keypoints_2d.max(0) + keypoints_2d.min(0)) / 2
    side = float((keypoints_2d.max(0) - keypoints_2d.min(0)).max())
    return any(np.linalg.norm((d.keypoints_2d.max(0) + d.keypoints_2d.min(0)) / 2 - centre)
               < 0.5 * side for d in detections)


def measure(frames: list, detectors: dict[str, MediaPipeHands]) -> dict:
    """{name: {'found', 'count', 'median_ms', 'mean_ms'}}; frames: (image, keypoints or None)."""
    hits = {name: 0 for name in detectors}
    times = {name: [] for name in detectors}
    for image, keypoints in frames:
        for name, detector in detectors.items():
            start = time.perf_counter()
            detections = detector.detect(image)
            times[name].append((time.perf_counter() - start) * 1e3)
            hits[name] += bool(detections) if keypoints is None else found(detections, keypoints)
    return {name: {'found': hits[name], 'count': len(frames),
                   'median_ms': float(np.median(times[name])),
                   'mean_ms': float(np.mean(times[name]))} for name in detectors}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('data', type=Path, help='data engine folder (renders and true poses)')
    parser.add_argument('--split', default='test')
    parser.add_argument('--n', type=int, default=60, help='renders used')
    parser.add_argument('--fractions', type=float, nargs=2, default=(0.05, 0.15),
                        help='range of the hand box side / frame width')
    parser.add_argument('--budget-ms', type=float, default=150.0, help='second-pass budget')
    parser.add_argument('--max-hands', type=int, default=2)
    parser.add_argument('--images', type=Path, help='also a folder of real photos')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--json', type=Path, help='write the figures here too')
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    frames, fractions = [], []
    for sample in load_eval_samples(args.data, args.split, args.n, rng):
        keypoints = hand_result(sample.true_pose, sample.K).keypoints_2d
        fraction = float(rng.uniform(*args.fractions))
        frames.append(small_hand_frame(sample.image, keypoints, fraction, rng))
        fractions.append(fraction)
    base = DetectorConfig.for_frames(args.max_hands)
    detectors = {'full frame': MediaPipeHands(base),
                 f'+ tiles {args.budget_ms:g} ms': MediaPipeHands(
                     DetectorConfig.for_frames(args.max_hands, False, args.budget_ms))}
    out = {'renders': measure(frames, detectors), 'fractions': list(args.fractions),
           'budget_ms': args.budget_ms, 'n': len(frames)}
    edges = np.linspace(*args.fractions, 3)
    for lo, hi in zip(edges[:-1], edges[1:]):
        chosen = [f for f, x in zip(frames, fractions) if lo <= x <= hi]
        out[f'renders {lo:.3f}-{hi:.3f}'] = measure(chosen, detectors)
    if args.images:
        photos = [(read_image_rgb(str(p)), None) for p in sorted(args.images.iterdir())
                  if p.suffix.lower() in ('.jpg', '.jpeg', '.png')]
        out['photos'] = measure(photos, detectors)
    for key, value in out.items():
        if isinstance(value, dict):
            print(key + ': ' + '; '.join(f"{name} {v['found']}/{v['count']}, median "
                                         f"{v['median_ms']:.0f} ms, mean {v['mean_ms']:.0f} ms"
                                         for name, v in value.items()))
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
