"""The hand mesh as the grasp synthesizer needs it: fast posing and named vertex groups.

Wraps `ihoi_core.hand_mesh.HandMesh` (linear blend skinning of the rest mesh) with a numpy
skinning path that takes a batch of articulations, and the vertex sets used to detect contact:
one set per finger segment (the bone that carries each vertex), the finger pads and the palm.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import torch

from ihoi_core.hand_mesh import HandMesh, hand_mesh
from ihoi_core.geometry import axis_angle_to_matrix_np
from ihoi_core.hand_model import FINGERS, NUM_JOINTS, PARENTS, default_skeleton, forward_kinematics

PARTS = ('thumb', 'index', 'middle', 'ring', 'pinky', 'palm')  # contact parts, as reported


@dataclass(frozen=True)
class HandGeometry:
    """Cached posing data of the project's hand mesh (scale 1, wrist frame, metres)."""

    mesh: HandMesh
    skin_T_inv_rest: np.ndarray  # (16, 4, 4) inverse rest joint frames
    owner: np.ndarray  # (V,) int joint that carries each vertex most (0 = palm/wrist)
    segment_vertices: dict[tuple[str, int], np.ndarray]  # (finger, 0..2) -> vertex ids
    part_vertices: dict[str, np.ndarray]  # PARTS -> vertex ids
    anchors: dict[str, np.ndarray]  # anchor name -> vertex ids (pads, palm, index side)
    render_faces: np.ndarray  # (F', 3) faces without hand_mesh's wrist stub (x < 0 at rest):
    #                           the rendered forearm replaces it
    coarse_ids: np.ndarray  # vertex subset for the grasp closer (every other vertex + pads)
    coarse_segments: dict[tuple[str, int], np.ndarray]  # segment -> positions in coarse_ids
    coarse_parts: dict[str, np.ndarray]  # PARTS -> positions in coarse_ids

    @property
    def num_vertices(self) -> int:
        return len(self.mesh.rest_vertices)

    def pose(self, articulation: np.ndarray, scale: float = 1.0,
             ids: np.ndarray | None = None) -> np.ndarray:
        """Posed vertices for articulation (15, 3) -> (V, 3), or (B, 15, 3) -> (B, V, 3);
        only the vertices `ids` (in that order) when given."""
        art = np.asarray(articulation, np.float64)
        single = art.ndim == 2
        art = art.reshape(-1, 15, 3)
        skin = joint_frames(art) @ self.skin_T_inv_rest  # (B, 16, 4, 4) rest -> posed
        flat = skin[:, :, :3, :].reshape(len(art), NUM_JOINTS, 12)
        weights = self.mesh.skin_weights.astype(np.float64)
        rest = self.mesh.rest_vertices.astype(np.float64)
        if ids is not None:
            weights, rest = weights[ids], rest[ids]
        blended = (weights @ flat).reshape(len(art), -1, 3, 4)
        posed = (blended[..., :3] * rest[None, :, None, :]).sum(-1) + blended[..., 3]
        posed *= scale
        return posed[0] if single else posed


_SKELETON = default_skeleton(torch.float64)
_OFFSETS = _SKELETON.offsets.numpy()
_REST_ROT = _SKELETON.rest_rot.numpy()


def joint_frames(articulation: np.ndarray) -> np.ndarray:
    """Numpy forward kinematics (same as hand_model.forward_kinematics at scale 1, ~10x faster
    for one pose): articulation (B, 15, 3) -> w_T_j (B, 16, 4, 4)."""
    batch = len(articulation)
    local = _REST_ROT[1:] @ axis_angle_to_matrix_np(articulation)  # (B, 15, 3, 3)
    w_R = np.zeros((batch, NUM_JOINTS, 3, 3))
    w_t = np.zeros((batch, NUM_JOINTS, 3))
    w_R[:, 0] = np.eye(3)
    for j in range(1, NUM_JOINTS):
        p = PARENTS[j]
        w_t[:, j] = w_t[:, p] + w_R[:, p] @ _OFFSETS[j]
        w_R[:, j] = w_R[:, p] @ local[:, j - 1]
    out = np.zeros((batch, NUM_JOINTS, 4, 4))
    out[:, :, :3, :3] = w_R
    out[:, :, :3, 3] = w_t
    out[:, :, 3, 3] = 1.0
    return out


@lru_cache(maxsize=1)
def hand_geometry() -> HandGeometry:
    """Build once per process."""
    mesh = hand_mesh()
    rest_T, _ = forward_kinematics(torch.zeros(1, 15, 3, dtype=torch.float64), 1.0)
    inv_rest = np.linalg.inv(rest_T[0].numpy())
    owner = mesh.skin_weights.argmax(1)
    segments, parts = {}, {}
    for f, finger in enumerate(FINGERS):
        ids = []
        for k in range(3):
            seg = np.flatnonzero(owner == 1 + 3 * f + k)
            segments[(finger, k)] = seg
            ids.append(seg)
        parts[finger] = np.concatenate(ids)
    parts['palm'] = np.flatnonzero(owner == 0)
    anchors = {name: ids for name, ids in mesh.contact_regions.items()}
    # The radial (thumb-facing) side of the index middle phalanx: where a key is pressed.
    rest = mesh.rest_vertices
    mid = segments[('index', 1)]
    anchors['index_side'] = mid[rest[mid, 1] > np.percentile(rest[mid, 1], 80)]
    stub = rest[mesh.faces].mean(1)[:, 0] < -0.003
    keep = np.zeros(len(rest), bool)
    keep[::2] = True
    for ids in anchors.values():
        keep[ids] = True
    coarse = np.flatnonzero(keep)
    position = np.full(len(rest), -1)
    position[coarse] = np.arange(len(coarse))

    def remap(ids):
        return position[ids][position[ids] >= 0]
    return HandGeometry(mesh, inv_rest, owner, segments, {p: parts[p] for p in PARTS}, anchors,
                        mesh.faces[~stub], coarse,
                        {k: remap(v) for k, v in segments.items()},
                        {p: remap(parts[p]) for p in PARTS})

