"""`ihoi data preview`: a contact sheet of a dataset's samples, to look at.

Each tile pair: the rendered image with the hand mask outlined in green, the object mask in
magenta and the true keypoints; beside it the same grasp from a second viewpoint (the camera
turned 90 degrees about the hand): the posed hand mesh, shaded, and the sample's object surface
points, depth-tested against the hand, so that contacts and penetrations can be judged; then
the stored depth and what the RGB-D sensor model (depth_sensor.py) reads of it, colour-mapped
over a shared range (black: no reading).
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ihoi_core.data.depth_sensor import simulate_depth
from ihoi_core.data.format import GraspSample, read_shard
from ihoi_core.data.hand_geometry import hand_geometry
from ihoi_core.data.render import Lighting, SceneMesh, render, solid
from ihoi_core.data.scene import look_at, project
from ihoi_core.geometry import transform_points
from ihoi_core.hand_model import KEYPOINT_CHAINS
from ihoi_core.types import CameraIntrinsics


def _outline(image: np.ndarray, mask: np.ndarray, color) -> None:
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(image, contours, -1, color, 1)


def annotated(sample: GraspSample) -> np.ndarray:
    """The sample's image (BGR) with mask outlines and keypoints."""
    img = np.ascontiguousarray(sample.image[..., ::-1])
    _outline(img, sample.hand_mask, (0, 255, 0))
    _outline(img, sample.object_mask, (255, 0, 255))
    kp = sample.keypoints_2d
    for chain in KEYPOINT_CHAINS:
        for a, b in zip(chain[:-1], chain[1:]):
            cv2.line(img, tuple(np.round(kp[a]).astype(int)), tuple(np.round(kp[b]).astype(int)),
                     (255, 255, 0), 1, cv2.LINE_AA)
    return img


def second_view(sample: GraspSample, size: int) -> np.ndarray:
    """The grasp seen from the side (BGR): hand mesh plus object surface points."""
    geom = hand_geometry()
    w_hand = geom.pose(sample.articulation, float(sample.hand_scale))
    w_obj = np.asarray(sample.w_surface, np.float64)
    w_centre = 0.5 * w_hand.mean(0) + 0.5 * w_obj.mean(0)
    w_T_c = np.linalg.inv(sample.c_T_w.astype(np.float64))
    w_cam_dir = w_T_c[:3, 3] - w_centre
    w_down = w_T_c[:3, 1]
    side = np.cross(w_down, w_cam_dir)  # turn 90 degrees about the image's vertical
    side /= np.linalg.norm(side)
    extent = np.ptp(np.concatenate([w_hand, w_obj]), axis=0).max()
    intr = CameraIntrinsics(size * 1.2, size * 1.2, size / 2, size / 2, size, size)
    c_T_w = look_at(w_centre + side * extent * 1.4, w_centre, w_down)
    light = Lighting(np.array([0.3, -0.5, -0.8]) / np.linalg.norm([0.3, -0.5, -0.8]),
                     np.full(3, 0.8), np.array([0.0, 0.0, -1.0]), np.full(3, 0.2),
                     np.full(3, 0.3), np.full(3, 0.1), shadows=False)
    out = render([SceneMesh(transform_points(c_T_w, w_hand), geom.mesh.faces, 1,
                            solid([0.8, 0.55, 0.42]), wrap=0.3)], intr, light, 1)
    img = (np.clip(out.radiance + 0.25 * (1 - out.coverage[..., None]), 0, 1) ** (1 / 2.2)
           * 255).astype(np.uint8)[..., ::-1].copy()
    c_obj = transform_points(c_T_w, w_obj)
    uv = np.round(project(intr, c_obj)).astype(int)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < size) & (uv[:, 1] >= 0) & (uv[:, 1] < size)
    for (u, v), z in zip(uv[inside], c_obj[inside, 2]):
        hand_z = out.depth[v, u]
        if hand_z == 0 or z < hand_z + 0.002:
            cv2.circle(img, (int(u), int(v)), 1, (255, 120, 40), -1)
    return img


def depth_tiles(sample: GraspSample, seed: int = 0) -> np.ndarray:
    """The clean depth and the sensor model's reading of it, side by side (BGR), colour-mapped
    over the depth range of the sample's readings; black where there is no reading."""
    clean = np.asarray(sample.depth, np.float32)
    sensed = simulate_depth(clean, np.random.default_rng(seed))
    valid = clean[clean > 0]
    lo, hi = (float(valid.min()), float(valid.max())) if len(valid) else (0.0, 1.0)
    tiles = []
    for depth in (clean, sensed):
        scaled = np.clip((depth - lo) / max(hi - lo, 1e-6), 0, 1)
        tile = cv2.applyColorMap((255 * (1 - scaled)).astype(np.uint8), cv2.COLORMAP_TURBO)
        tile[depth <= 0] = 0
        tiles.append(tile)
    return np.concatenate(tiles, 1)


def sample_label(sample: GraspSample) -> str:
    """Family (or, for an imported mesh, its file stem), grasp type, and MP if MediaPipe saw it."""
    name = str(sample.family)
    if name == 'user':
        name = str(sample.object_id).split('user_', 1)[-1]
    return f'{name} {sample.grasp_type}' + (' MP' if bool(sample.mp_detected) else '')


def contact_sheet(folder: Path, count: int = 24, columns: int = 2, seed: int = 0,
                  family: str | None = None) -> np.ndarray:
    """Up to `count` random samples of the dataset in `folder` (of one family, e.g. 'user' for
    imported meshes, if given), as one BGR image."""
    shards = sorted(Path(folder).glob('shard_*.npz'))
    if not shards:
        raise SystemExit(f'no shards in {folder}')
    rng = np.random.default_rng(seed)
    picks = rng.permutation(len(shards))
    samples = []
    per_shard = -(-count // min(len(shards), count))  # ceil: enough to fill the sheet
    for k in picks:
        shard = [s for s in read_shard(shards[k]) if family is None or str(s.family) == family]
        for i in rng.choice(len(shard), size=min(per_shard, len(shard)), replace=False):
            samples.append(shard[i])
        if len(samples) >= count:
            break
    if not samples:
        raise SystemExit(f'no {family} samples in {folder}')
    samples = samples[:count]
    tiles = []
    for s in samples:
        img = annotated(s)
        h = img.shape[0]
        pair = np.concatenate([img, second_view(s, h), depth_tiles(s, seed)], 1)
        cv2.putText(pair, sample_label(s), (3, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (255, 255, 255), 1,
                    cv2.LINE_AA)
        tiles.append(cv2.copyMakeBorder(pair, 2, 2, 2, 2, cv2.BORDER_CONSTANT, value=(0, 0, 0)))
    while len(tiles) % columns:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.concatenate(tiles[i:i + columns], 1) for i in range(0, len(tiles), columns)]
    return np.concatenate(rows, 0)


def write_preview(folder: Path, out_png: Path, count: int = 24, seed: int = 0,
                  family: str | None = None) -> Path:
    sheet = contact_sheet(folder, count, seed=seed, family=family)
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out_png), sheet)
    return out_png
