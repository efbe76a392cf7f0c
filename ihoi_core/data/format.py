"""On-disk format of the synthetic grasp dataset: one `GraspSample` per rendered grasp.

A dataset folder holds `manifest.json` and shards `shard_XXXXX.npz`; each shard stores its samples'
fields stacked along a first axis (images as PNG bytes to stay small). All geometry is right-hand.
"""
from __future__ import annotations

import io
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np


@dataclass
class GraspSample:
    """One grasp, rendered once. Shapes per sample; frames as in ihoi_core/types.py."""

    image: np.ndarray  # (H, W, 3) uint8 RGB
    hand_mask: np.ndarray  # (H, W) bool
    object_mask: np.ndarray  # (H, W) bool, visible object pixels
    depth: np.ndarray  # (H, W) float32 metres along the optical axis, 0 = background
    K: np.ndarray  # (3, 3) float32 intrinsics, pixels
    c_T_w: np.ndarray  # (4, 4) float32 camera-from-wrist
    articulation: np.ndarray  # (15, 3) float32 true articulation
    hand_scale: np.ndarray  # () float32 true hand scale
    keypoints_2d: np.ndarray  # (21, 2) float32 true keypoints, pixels
    mp_detected: np.ndarray  # () bool: MediaPipe found the hand in `image`
    mp_articulation: np.ndarray  # (15, 3) float32 MediaPipe-fitted articulation (zeros if not found)
    mp_c_T_w: np.ndarray  # (4, 4) float32 MediaPipe-fitted camera-from-wrist (identity if not)
    mp_hand_scale: np.ndarray  # () float32
    n_points: np.ndarray  # (N, 3) float32 SDF query points, normalized frame (frames.py)
    sdf: np.ndarray  # (N,) float32 signed distance in metres (negative inside the object)
    w_surface: np.ndarray  # (S, 3) float32 object surface points, wrist frame, metres
    object_id: np.ndarray  # () str, e.g. 'bottle_0012' or the user's mesh file stem
    family: np.ndarray  # () str, e.g. 'bottle'
    grasp_type: np.ndarray  # () str, e.g. 'power_wrap'


_IMAGE_FIELDS = ('image',)


def _png_bytes(image: np.ndarray) -> bytes:
    import cv2
    ok, buf = cv2.imencode('.png', image[..., ::-1])
    if not ok:
        raise RuntimeError('PNG encoding failed')
    return buf.tobytes()


def _png_decode(data: bytes) -> np.ndarray:
    import cv2
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    return img[..., ::-1].copy()


def write_shard(path: Path, samples: list[GraspSample]) -> None:
    """Write samples to one .npz shard, atomically (a temp file renamed into place)."""
    arrays = {}
    for f in fields(GraspSample):
        values = [getattr(s, f.name) for s in samples]
        if f.name in _IMAGE_FIELDS:
            # Filled element by element: np.array(list, dtype=object) would make a 2-D array of
            # ints when all PNGs happen to have the same length (always so for one sample).
            column = np.empty(len(values), dtype=object)
            for i, v in enumerate(values):
                column[i] = np.frombuffer(_png_bytes(v), np.uint8)
            arrays[f.name] = column
        else:
            arrays[f.name] = np.stack([np.asarray(v) for v in values])
    tmp = path.with_suffix('.tmp.npz')
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    tmp.write_bytes(buf.getvalue())
    tmp.replace(path)


def read_shard(path: Path) -> list[GraspSample]:
    """Read every sample of one shard."""
    with np.load(path, allow_pickle=True) as data:
        columns = {f.name: data[f.name] for f in fields(GraspSample)}
    count = len(columns['image'])
    samples = []
    for i in range(count):
        values = {name: col[i] for name, col in columns.items()}
        values['image'] = _png_decode(bytes(values['image']))
        samples.append(GraspSample(**values))
    return samples
