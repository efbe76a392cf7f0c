"""Training batches from the grasp shards: the conditioning hand (true, jittered or the MediaPipe
fit), the hand crop with its exact camera, and a random subset of the labelled SDF points moved
into the conditioning hand's normalized frame.

Samples are held compactly in memory: the PNG bytes of the image and `points_kept_per_sample`
labelled points in float16 (the stored near-surface/uniform mix is kept by sampling uniformly).
For a depth model also the clean depth as a 16-bit PNG in millimetres; each batch passes it
through the sensor model (data/depth_sensor.py), or drops it with
AugmentConfig.depth_absent_probability.
"""
from __future__ import annotations

import json
import warnings
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from ihoi_core.frames import NORM_CENTER_W, NORM_HALF_SIZE_M
from ihoi_core.geometry import axis_angle_to_matrix_np, invert_transform
from ihoi_core.data.depth_sensor import (DepthSensorConfig, plane_depth, simulate_depth,
                                         with_background)
from ihoi_core.sdf.config import AugmentConfig, InferenceConfig
from ihoi_core.sdf.depth_crop import crop_depth, near_the_hand
from ihoi_core.sdf.hand_view import Pose, hand_crop, model_keypoints_uv
from ihoi_core.sdf.network import HandCondition
from ihoi_core.training.losses import Batch


@dataclass
class CompactSample:
    """What training keeps of one GraspSample."""

    image_png: bytes  # the RGB image, PNG-encoded
    K: np.ndarray  # (3, 3) float64
    c_T_w: np.ndarray  # (4, 4) float64 true camera-from-wrist
    articulation: np.ndarray  # (15, 3) float32 true
    hand_scale: float
    mp_detected: bool
    mp_articulation: np.ndarray  # (15, 3) float32
    mp_c_T_w: np.ndarray  # (4, 4) float64
    mp_hand_scale: float
    n_points: np.ndarray  # (M, 3) float16, normalized frame of the true hand
    sdf_m: np.ndarray  # (M,) float16 metres
    object_id: str
    family: str
    depth_png: bytes | None = None  # clean depth, uint16 millimetres PNG, 0 = background


DEPTH_PNG_UNIT_M = 0.001  # the unit of CompactSample.depth_png
# the object model's range at run time (object_model.py), in training too
NETWORK_DEPTH_BEHIND_WRIST_M = InferenceConfig().network_depth_behind_wrist_m


def encode_depth_png(depth_m: np.ndarray) -> bytes:
    """(H, W) metres, 0 = background -> 16-bit PNG bytes in DEPTH_PNG_UNIT_M (beyond 65 m:
    background)."""
    units = np.round(np.asarray(depth_m, np.float64) / DEPTH_PNG_UNIT_M)
    units[~(units <= np.iinfo(np.uint16).max) | (units < 0)] = 0
    ok, buf = cv2.imencode('.png', units.astype(np.uint16))
    if not ok:
        raise RuntimeError('PNG encoding of a depth image failed')
    return buf.tobytes()


def decode_depth_png(data: bytes) -> np.ndarray:
    """encode_depth_png's bytes -> (H, W) float32 metres."""
    units = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    return units.astype(np.float32) * np.float32(DEPTH_PNG_UNIT_M)


def split_shards(data_dir: Path, split: str | None) -> list[Path]:
    """The shards of one split, from manifest.json ('splits' -> name -> 'shards', as written by
    ihoi_core/data/generate.py); split None: every shard_*.npz in the folder."""
    if split is None:
        paths = sorted(data_dir.glob('shard_*.npz'))
        if not paths:
            raise FileNotFoundError(f'no shards (shard_*.npz) in {data_dir}')
        return paths
    manifest = data_dir / 'manifest.json'
    if not manifest.exists():
        raise FileNotFoundError(f'{manifest} is missing (is the generation finished?): cannot '
                                f'select split {split!r}')
    splits = json.loads(manifest.read_text()).get('splits', {})
    if split not in splits:
        raise ValueError(f'split {split!r} not in {manifest} (has {sorted(splits)})')
    return [data_dir / name for name in splits[split]['shards']]


def load_compact(data_dir: Path, split: str | None, points_kept: int,
                 rng: np.random.Generator, with_depth: bool = False) -> list[CompactSample]:
    """Read the shards of one split. Reads the shard columns directly (the layout documented in
    ihoi_core/data/format.py) to keep each image as its PNG bytes instead of decoding it.
    with_depth: keep the clean depth too (a shard without it trains without depth, warned)."""
    out = []
    for path in split_shards(data_dir, split):
        with np.load(path, allow_pickle=True) as data:
            cols = {k: data[k] for k in data.files}
        if with_depth and 'depth' not in cols:
            warnings.warn(f'{path} has no depth column (made before depth was stored): its '
                          f'samples train without depth', RuntimeWarning)
        for i in range(len(cols['object_id'])):
            depth_png = (encode_depth_png(cols['depth'][i]) if with_depth and 'depth' in cols
                         else None)
            n = len(cols['sdf'][i])
            keep = rng.choice(n, size=min(points_kept, n), replace=False)
            out.append(CompactSample(
                bytes(cols['image'][i]), cols['K'][i].astype(np.float64),
                cols['c_T_w'][i].astype(np.float64), cols['articulation'][i].astype(np.float32),
                float(cols['hand_scale'][i]), bool(cols['mp_detected'][i]),
                cols['mp_articulation'][i].astype(np.float32),
                cols['mp_c_T_w'][i].astype(np.float64), float(cols['mp_hand_scale'][i]),
                cols['n_points'][i][keep].astype(np.float16),
                cols['sdf'][i][keep].astype(np.float16), str(cols['object_id'][i]),
                str(cols['family'][i]), depth_png))
    return out


def decode_png(data: bytes) -> np.ndarray:
    """PNG bytes -> (H, W, 3) uint8 RGB."""
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]


def perturb_pose(pose: Pose, rng: np.random.Generator, articulation_sigma: float,
                 rotation_sigma: float, translation_sigma: np.ndarray,
                 scale_sigma: float) -> Pose:
    """Gaussian noise on every articulation parameter, the wrist rotation (applied in the camera
    frame), the wrist translation (camera x, y, z, metres) and the scale (relative)."""
    c_T_w = pose.c_T_w.copy()
    c_T_w[:3, :3] = axis_angle_to_matrix_np(rng.normal(0.0, rotation_sigma, 3)) @ c_T_w[:3, :3]
    c_T_w[:3, 3] += rng.normal(0.0, 1.0, 3) * np.asarray(translation_sigma)
    articulation = pose.articulation + rng.normal(0.0, articulation_sigma, (15, 3))
    scale = pose.scale * float(np.exp(rng.normal(0.0, scale_sigma)))
    return Pose(articulation.astype(np.float32), scale, c_T_w)


def to_hand_frame(n_points: np.ndarray, true_c_T_w: np.ndarray, c_T_w: np.ndarray,
                  camera_scale: float = 1.0) -> np.ndarray:
    """(N, 3) points in the true hand's normalized frame -> the normalized frame of c_T_w,
    scaled by camera_scale about the camera centre on the way."""
    w_points = n_points * NORM_HALF_SIZE_M + NORM_CENTER_W
    c_scale = np.diag([camera_scale] * 3 + [1.0])
    w_T_true = invert_transform(c_T_w) @ c_scale @ true_c_T_w
    return ((w_points @ w_T_true[:3, :3].T + w_T_true[:3, 3]) - NORM_CENTER_W) / NORM_HALF_SIZE_M


def depth_ratio(true_c_T_w: np.ndarray, c_T_w: np.ndarray) -> float:
    """How much farther from the camera c_T_w's wrist is than the true one's: one image cannot
    tell a fit scaled about the camera centre from the truth."""
    return float(np.linalg.norm(c_T_w[:3, 3]) / max(np.linalg.norm(true_c_T_w[:3, 3]), 1e-6))


def placed_by_depth(fit: Pose, true_c_T_w: np.ndarray, rng: np.random.Generator,
                    sigma: float) -> Pose:
    """A fit scaled about the camera centre (every projection stays) to the true wrist's
    distance times 1 + N(0, sigma): where the run-time depth placement puts it."""
    return fit.scaled_about_camera((1.0 + rng.normal(0.0, sigma))
                                   / depth_ratio(true_c_T_w, fit.c_T_w))


def collate(crops: list[np.ndarray], crop_Ks: list[np.ndarray], n_points: list[np.ndarray],
            sdf_n: list[np.ndarray], poses: list[Pose],
            depth_crops: list[np.ndarray] | None = None) -> Batch:
    """Stack per-sample numpy arrays into a float32 Batch (depth_crops: (S, S) metres each, or
    None for an RGB-only model)."""
    image = torch.from_numpy(np.stack(crops)).permute(0, 3, 1, 2).float() / 255.0
    hand = HandCondition(torch.tensor(np.stack([p.articulation for p in poses]),
                                      dtype=torch.float32),
                         torch.tensor([p.scale for p in poses], dtype=torch.float32),
                         torch.tensor(np.stack([p.c_T_w for p in poses]), dtype=torch.float32))
    return Batch(image, torch.tensor(np.stack(crop_Ks), dtype=torch.float32),
                 torch.tensor(np.stack(n_points), dtype=torch.float32),
                 torch.tensor(np.stack(sdf_n), dtype=torch.float32), hand,
                 None if depth_crops is None else torch.from_numpy(np.stack(depth_crops))[:, None])


def sensed_depth(s: CompactSample, rng: np.random.Generator, augment: AugmentConfig | None,
                 sensor: DepthSensorConfig) -> np.ndarray | None:
    """The sensor's reading (H, W) metres of a sample's clean depth, or None: no stored depth,
    or dropped (augment.depth_absent_probability; never for validation, augment None)."""
    if s.depth_png is None:
        return None
    if augment is not None and rng.random() < augment.depth_absent_probability:
        return None
    clean = decode_depth_png(s.depth_png)
    if augment is not None and augment.background_probability > 0 and \
            rng.random() < augment.background_probability:
        clean = background_plane(clean, s.K, float(s.c_T_w[2, 3]), rng,
                                 augment.background_behind_m)
    return simulate_depth(clean, rng, sensor)


def background_plane(depth_m: np.ndarray, K: np.ndarray, wrist_z: float,
                     rng: np.random.Generator, behind: tuple[float, float]) -> np.ndarray:
    """The clean depth (H, W) metres with its empty pixels (0) on a random plane: through
    the optical axis at wrist_z + U(*behind), slopes U(-1, 1) per image axis, never nearer
    than wrist_z + behind[0]."""
    z0 = wrist_z + rng.uniform(*behind)
    slope_x, slope_y = rng.uniform(-1.0, 1.0, 2)
    plane = plane_depth(depth_m.shape, K, np.array([0.0, 0.0, z0]), slope_x, slope_y)
    return with_background(depth_m, np.maximum(plane, wrist_z + behind[0]))


def _color_jitter(crop: np.ndarray, rng: np.random.Generator, amount: float) -> np.ndarray:
    img = crop.astype(np.float32)
    mean = img.mean()
    contrast = rng.uniform(1 - amount, 1 + amount)
    gain = rng.uniform(1 - amount, 1 + amount) * rng.uniform(1 - amount / 2, 1 + amount / 2, 3)
    return np.clip(((img - mean) * contrast + mean) * gain, 0, 255).astype(np.uint8)


def make_batch(samples: list[CompactSample], indices: np.ndarray, rng: np.random.Generator,
               crop_size: int, crop_scale: float, points_per_sample: int,
               augment: AugmentConfig | None, depth_inputs: bool = False,
               sensor: DepthSensorConfig = DepthSensorConfig()) -> Batch:
    """A batch of the given samples; augment=None gives the true pose, no jitter (validation).
    depth_inputs: the batch carries each sample's sensed depth crop (sensed_depth; zeros where
    absent), for a depth model."""
    chosen = []
    for i in indices:
        s = samples[i]
        true_pose = Pose(s.articulation, s.hand_scale, s.c_T_w)
        camera_scale, fitted = 1.0, False
        if augment is None:
            pose = true_pose
        elif s.mp_detected and rng.random() < augment.mp_pose_probability:
            pose, fitted = Pose(s.mp_articulation, s.mp_hand_scale, s.mp_c_T_w), True
            if augment.scale_mp_targets and not depth_inputs:
                camera_scale = depth_ratio(s.c_T_w, s.mp_c_T_w)
        else:
            pose = perturb_pose(true_pose, rng, augment.articulation_sigma_rad,
                                augment.rotation_sigma_rad,
                                np.asarray(augment.translation_sigma_m), augment.scale_sigma)
        chosen.append((s, pose, camera_scale, fitted))
    all_uv = model_keypoints_uv([c[1] for c in chosen], [c[0].K for c in chosen])
    crops, Ks, pts, sdfs, depths, poses = [], [], [], [], [], []
    for (s, pose, camera_scale, fitted), uv in zip(chosen, all_uv):
        scale_factor, shift = 1.0, (0.0, 0.0)
        if augment is not None:
            jitter = augment.crop_scale_jitter
            scale_factor = rng.uniform(1 - jitter, 1 + jitter)
            shift = tuple(rng.uniform(-augment.crop_shift_jitter, augment.crop_shift_jitter, 2))
        crop, crop_K = hand_crop(decode_png(s.image_png), s.K, pose, crop_size, crop_scale,
                                 scale_factor, shift, uv)
        if augment is not None and augment.color_jitter > 0:
            crop = _color_jitter(crop, rng, augment.color_jitter)
        pick = rng.choice(len(s.sdf_m), size=points_per_sample,
                          replace=len(s.sdf_m) < points_per_sample)
        n_true = s.n_points[pick].astype(np.float64)
        if depth_inputs:
            depth_m = sensed_depth(s, rng, augment, sensor)
            if fitted and depth_m is not None and augment.place_mp_by_depth:
                pose = placed_by_depth(pose, s.c_T_w, rng, augment.placement_sigma)
            depths.append(np.zeros((crop_size, crop_size), np.float32) if depth_m is None
                          else near_the_hand(crop_depth(depth_m, s.K, crop_K, crop_size),
                                             pose.c_T_w[2, 3], NETWORK_DEPTH_BEHIND_WRIST_M))
        pts.append(to_hand_frame(n_true, s.c_T_w, pose.c_T_w, camera_scale))
        sdfs.append(s.sdf_m[pick].astype(np.float32) * np.float32(camera_scale / NORM_HALF_SIZE_M))
        crops.append(crop)
        Ks.append(crop_K)
        poses.append(pose)
    return collate(crops, Ks, pts, sdfs, poses, depths if depth_inputs else None)
