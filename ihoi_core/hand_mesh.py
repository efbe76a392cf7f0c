"""The hand's surface: meshed once at rest from a soft union of capsules, posed by skinning.

The rest surface is the zero level set of an SDF built from a rounded-box palm and one capsule per
bone (finger segments taper towards the tip), blended with a smooth minimum so the knuckles and
the thumb's web look like a hand. It is meshed once by marching cubes (cached), then posed for any
articulation by linear blend skinning with weights from the distance to each bone.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import torch
from skimage import measure

from ihoi_core.hand_model import (FINGERS, NUM_JOINTS, TIP_JOINTS, forward_kinematics,
                                  forward_kinematics_np)

_PALM_CENTER = np.array([0.047, -0.004, -0.001])
_PALM_HALF = np.array([0.038, 0.034, 0.006])  # half extents before rounding
_PALM_ROUND = 0.009
_WRIST_STUB = (np.array([-0.015, -0.004, 0.0]), np.array([0.012, -0.004, 0.0]), 0.021)
_RADII = {  # finger: radius at its base joint, at each next joint, and at the tip
    'index': (0.0100, 0.0090, 0.0080, 0.0072),
    'middle': (0.0102, 0.0093, 0.0082, 0.0074),
    'pinky': (0.0088, 0.0078, 0.0070, 0.0064),
    'ring': (0.0096, 0.0088, 0.0079, 0.0071),
    'thumb': (0.0150, 0.0112, 0.0100, 0.0090),
}
CONTACT_REGIONS = ('thumb_pad', 'index_pad', 'middle_pad', 'ring_pad', 'pinky_pad', 'palm')


def _smooth_min(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum of two distance fields with blend radius k (metres)."""
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b * (1 - h) + a * h - k * h * (1 - h)


def _capsule(points: np.ndarray, a: np.ndarray, b: np.ndarray, ra: float, rb: float) -> np.ndarray:
    """Distance to a tapered capsule (round cone approximation) from a to b with radii ra, rb."""
    ab = b - a
    t = np.clip(((points - a) @ ab) / (ab @ ab), 0.0, 1.0)
    closest = a + t[:, None] * ab
    return np.linalg.norm(points - closest, axis=1) - (ra + (rb - ra) * t)


def _rounded_box(points: np.ndarray, center: np.ndarray, half: np.ndarray, r: float) -> np.ndarray:
    q = np.abs(points - center) - half
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0) - r


def _bones() -> list[tuple[int, np.ndarray, np.ndarray, float, float]]:
    """(joint that moves the bone, start, end, start radius, end radius) for the 15 finger bones."""
    w_T_j, w_keypoints = forward_kinematics_np(np.zeros((15, 3)))
    tips = {3: 8, 6: 12, 9: 20, 12: 16, 15: 4}  # distal joint -> fingertip keypoint index
    bones = []
    for f, finger in enumerate(FINGERS):
        radii = _RADII[finger]
        for k in range(3):
            joint = 1 + 3 * f + k
            start = w_T_j[joint, :3, 3]
            end = w_T_j[joint + 1, :3, 3] if k < 2 else w_keypoints[tips[joint]]
            bones.append((joint, start, end, radii[k], radii[k + 1]))
    return bones


def rest_sdf(w_points: np.ndarray) -> np.ndarray:
    """Signed distance (metres, approximately) to the rest-pose hand surface. (N, 3) -> (N,)."""
    palm = _rounded_box(w_points, _PALM_CENTER, _PALM_HALF, _PALM_ROUND)
    palm = _smooth_min(palm, _capsule(w_points, *_WRIST_STUB[:2], _WRIST_STUB[2], _WRIST_STUB[2]),
                       0.01)
    fingers = None
    for joint, start, end, ra, rb in _bones():
        d = _capsule(w_points, start, end, ra, rb)
        if joint in (13, 14, 15):  # the thumb blends into the palm over its metacarpal (web)
            palm = _smooth_min(palm, d, 0.012 if joint == 13 else 0.002)
            continue
        if joint in (1, 4, 7, 10):  # proximal phalanges join the palm at the knuckles
            d = _smooth_min(palm, d, 0.006)
        fingers = d if fingers is None else np.minimum(fingers, d)
    return np.minimum(palm, fingers)


@dataclass(frozen=True)
class HandMesh:
    """The hand surface at rest and the data to pose it (scale 1, wrist frame, metres)."""

    rest_vertices: np.ndarray  # (V, 3) float32
    faces: np.ndarray  # (F, 3) int32, counter-clockwise seen from outside
    skin_weights: np.ndarray  # (V, 16) float32, rows sum to 1
    contact_regions: dict[str, np.ndarray]  # region name -> vertex ids

    def pose(self, articulation: torch.Tensor, scale: torch.Tensor | float = 1.0,
             w_T_j: torch.Tensor | None = None) -> torch.Tensor:
        """Posed vertices (B, V, 3) in the wrist frame for articulation (B, 15, 3) radians.

        w_T_j: the articulation's joint frames at scale 1 when the caller already has them.
        """
        if w_T_j is None:
            w_T_j, _ = forward_kinematics(articulation, 1.0)
        return self.skinning(articulation.dtype).pose(w_T_j, scale)

    def skinning(self, dtype: torch.dtype = torch.float32) -> 'Skinning':
        """The skinning data as tensors, for posing the mesh many times (refinement)."""
        rest = torch.as_tensor(self.rest_vertices, dtype=dtype)
        return Skinning(torch.cat([rest, torch.ones(len(rest), 1, dtype=dtype)], 1),
                        torch.as_tensor(self.skin_weights, dtype=dtype),
                        _rest_T_j_inv().to(dtype))

    def pose_np(self, articulation: np.ndarray, scale: float = 1.0) -> np.ndarray:
        """(15, 3) -> (V, 3) float32 posed vertices, wrist frame: `pose` in numpy, whose
        single-threaded loops are cheap for one hand (torch's thread pool is not, on busy
        cores)."""
        w_T_j, _ = forward_kinematics_np(articulation, 1.0)
        skin_T = (w_T_j @ _rest_T_j_inv().numpy())[:, :3].reshape(NUM_JOINTS, 12)
        # float32 like the weights and vertices: mixed types cost einsum 6x the time
        skin_T = skin_T.astype(np.float32)
        vertex_T = np.einsum('vj,jm->vm', self.skin_weights, skin_T).reshape(-1, 3, 4)
        w_vertices = np.einsum('vkl,vl->vk', vertex_T[..., :3], self.rest_vertices)
        return ((w_vertices + vertex_T[..., 3]) * np.float32(scale)).astype(np.float32, copy=False)


@dataclass(frozen=True)
class Skinning:
    """Linear blend skinning of a HandMesh, as tensors (scale 1, wrist frame)."""

    rest_vertices_h: torch.Tensor  # (V, 4) homogeneous rest vertices
    weights: torch.Tensor  # (V, 16) skin weights, rows sum to 1
    rest_T_j_inv: torch.Tensor  # (16, 4, 4) inverse joint frames of the rest pose

    def pose(self, w_T_j: torch.Tensor, scale: torch.Tensor | float = 1.0) -> torch.Tensor:
        """Posed vertices (B, V, 3) from joint frames w_T_j (B, 16, 4, 4) at scale 1."""
        skin_T = (w_T_j @ self.rest_T_j_inv)[:, :, :3]  # (B, 16, 3, 4) rest -> posed, per bone
        # Blend the bones' transforms per vertex first, then move each vertex once: the same
        # sum as moving every vertex by every bone, at a twentieth of the cost.
        batch, bones = skin_T.shape[:2]
        vertex_T = (self.weights @ skin_T.reshape(batch, bones, 12)).reshape(batch, -1, 3, 4)
        posed = (vertex_T @ self.rest_vertices_h[None, :, :, None])[..., 0]  # (B, V, 3)
        scale_t = torch.as_tensor(scale, dtype=posed.dtype).reshape(-1, 1, 1)
        return posed * scale_t


@lru_cache(maxsize=1)
def _rest_T_j_inv() -> torch.Tensor:
    """(16, 4, 4) inverse joint frames of the rest pose (float64)."""
    rest_T_j, _ = forward_kinematics(torch.zeros(1, 15, 3, dtype=torch.float64), 1.0)
    return torch.linalg.inv(rest_T_j[0])


def _skin_weights(vertices: np.ndarray) -> np.ndarray:
    """Weights from the distance to each bone's surface, softmax over the three nearest."""
    dists = np.full((len(vertices), NUM_JOINTS), np.inf)
    dists[:, 0] = _rounded_box(vertices, _PALM_CENTER, _PALM_HALF, _PALM_ROUND)
    for joint, start, end, ra, rb in _bones():
        dists[:, joint] = _capsule(vertices, start, end, ra, rb)
    falloff = 0.003  # metres: blends over a few millimetres around each joint
    order = np.argsort(dists, axis=1)[:, :3]
    near = np.take_along_axis(dists, order, axis=1)
    logits = -(near - near[:, :1]) / falloff
    w = np.exp(logits)
    w[w < 0.01 * w.sum(1, keepdims=True)] = 0.0  # far bones get no influence at all
    w /= w.sum(1, keepdims=True)
    weights = np.zeros_like(dists)
    np.put_along_axis(weights, order, w, axis=1)
    return weights.astype(np.float32)


def _vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    tri = vertices[faces]
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(normals, faces[:, k], face_n)
    return normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)


def _contact_regions(vertices: np.ndarray, faces: np.ndarray,
                     weights: np.ndarray) -> dict[str, np.ndarray]:
    """Finger pads: palm-facing vertices of each distal bone; palm: palm-facing palm vertices."""
    w_T_j, _ = forward_kinematics_np(np.zeros((15, 3)))
    normals = _vertex_normals(vertices, faces)
    owner = weights.argmax(1)
    regions = {}
    pad_names = {3: 'index_pad', 6: 'middle_pad', 9: 'pinky_pad', 12: 'ring_pad', 15: 'thumb_pad'}
    for joint in TIP_JOINTS:
        j_normals = normals @ w_T_j[joint, :3, :3]  # normals in the joint's local frame
        on_pad = (owner == joint) & (j_normals[:, 2] < -0.5)
        regions[pad_names[joint]] = np.flatnonzero(on_pad)
    in_palm = (vertices[:, 0] > 0.02) & (vertices[:, 0] < 0.085)
    regions['palm'] = np.flatnonzero((owner == 0) & (normals[:, 2] < -0.7) & in_palm)
    return {name: regions[name] for name in CONTACT_REGIONS}


@lru_cache(maxsize=1)
def hand_mesh(voxel_m: float = 0.004) -> HandMesh:
    """Mesh the rest hand once (about a second) and cache it for the process."""
    lo = np.array([-0.045, -0.075, -0.08])  # a box with a margin all round: the surface is closed
    hi = np.array([0.215, 0.105, 0.035])
    axes = [np.arange(lo[i], hi[i] + voxel_m, voxel_m) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing='ij'), -1).reshape(-1, 3)
    sdf = rest_sdf(grid).reshape([len(a) for a in axes])
    verts, faces, _, _ = measure.marching_cubes(sdf, 0.0, spacing=(voxel_m,) * 3)
    verts = verts + lo
    weights = _skin_weights(verts)
    regions = _contact_regions(verts, faces, weights)
    return HandMesh(verts.astype(np.float32), faces.astype(np.int32), weights, regions)


def mirror_faces(faces: np.ndarray) -> np.ndarray:
    """Face winding for a mirrored mesh, so that normals still point outwards."""
    return faces[:, ::-1].copy()
