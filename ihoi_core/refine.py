"""Test-time refinement of the hand's articulation against a fixed object SDF (paper Sec. 3.4).

Objective over the 45 articulation parameters (optionally the wrist pose):
- penetration: hand surface points with negative object SDF are pushed out,
- contact: contact-region points already within `tau_m` of the surface are pulled onto it,
  up to a margin `epsilon_m`,
- keypoints: the projected model keypoints stay near the detected 2D keypoints,
- prior: the articulation stays near its starting point.
The object SDF is a fixed callable in the camera frame during the optimization; the caller
recomputes the object once with the refined hand afterwards.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from ihoi_core.geometry import axis_angle_to_matrix, matrix_to_axis_angle_np
from ihoi_core.hand_mesh import HandMesh
from ihoi_core.hand_model import articulation_limits, forward_kinematics
from ihoi_core.types import CameraIntrinsics

SdfFn = Callable[[torch.Tensor], torch.Tensor]  # (N, 3) camera-frame metres -> (N,) metres


@dataclass(frozen=True)
class RefineConfig:
    """Settings of the refinement; the runs that chose the defaults are in
    docs/experiments/refinement.md."""

    iterations: int = 6  # Adam steps; a few large steps do as well as many small ones, faster
    lr: float = 0.06  # Adam step size of the articulation and the wrist rotation, radians
    lr_translation_m: float = 0.005  # Adam step size of the wrist translation, metres
    # A longer, stronger pull (tau 30 mm, contact 2) did not pay with the network's field.
    tau_m: float = 0.01  # contact points nearer than this to the object are pulled onto it
    epsilon_m: float = 0.001  # contact margin: a gap this small counts as touching
    # Contact-region points (finger pads, palm) may sit this deep inside the object without
    # penalty, and the contact term pulls them into that band: skin that presses on an object.
    # Off: it did not keep the object held in the simulation on the held-out family.
    contact_depth_m: float = 0.0
    # High because the predicted field is shallow where fingers overlap the object (1-2 mm
    # deep), so at weight 1 the keypoint term dominates and the intersection rises.
    w_penetration: float = 30.0  # weight of the penetration term (per mm of depth)
    w_contact: float = 0.5  # weight of the contact term (per mm of gap); stronger did not pay
    w_keypoints: float = 0.3  # weight of the 2D keypoint term (per (5% of the hand box)^2)
    w_prior: float = 1.0  # weight of staying near the initial articulation (per rad^2)
    optimize_wrist: bool = False  # also adjust the wrist rotation and translation
    # Trust region: no articulation parameter moves further than this from its start (radians;
    # None: unbounded). Adam moves every parameter by about `lr` per step whatever its gradient,
    # so unbounded, 6 steps can straighten a whole finger to leave a shallow overlap. Off: a
    # bound halved the keypoint gain and the intersection drop.
    max_change_rad: float | None = None
    max_points: int = 1500  # hand surface points used per step (contact regions always kept)


@dataclass
class RefineResult:
    articulation: np.ndarray  # (15, 3) refined
    c_T_w: np.ndarray  # (4, 4) refined (unchanged unless optimize_wrist)
    loss_start: dict[str, float]
    loss_end: dict[str, float]


def _point_subset(mesh: HandMesh, max_points: int) -> np.ndarray:
    """Vertex ids used by the objective: all contact-region vertices plus an even subsample."""
    contact = np.unique(np.concatenate(list(mesh.contact_regions.values())))
    others = np.setdiff1d(np.arange(len(mesh.rest_vertices)), contact)
    step = max(1, len(others) // max(1, max_points - len(contact)))
    return np.concatenate([contact, others[::step]]), len(contact)


def refine_hand(mesh: HandMesh, articulation: np.ndarray, scale: float, c_T_w: np.ndarray,
                left: bool, keypoints_2d: np.ndarray, intrinsics: CameraIntrinsics,
                sdf_fn: SdfFn, config: RefineConfig = RefineConfig()) -> RefineResult:
    """Refine one hand (as fitted: c_T_w maps its wrist frame, mirrored in z for a left hand).

    keypoints_2d: (21, 2) detected pixels; sdf_fn: the fixed object SDF in the camera frame.
    """
    dtype = torch.float32
    ids, n_contact = _point_subset(mesh, config.max_points)
    skinning = HandMesh(mesh.rest_vertices[ids], mesh.faces[:0], mesh.skin_weights[ids],
                        {}).skinning(dtype)  # built once: posed at every step
    w_mirror = torch.tensor([1.0, 1.0, -1.0 if left else 1.0], dtype=dtype)
    art0 = torch.tensor(articulation, dtype=dtype)
    art = art0.clone().requires_grad_(True)
    rvec = torch.tensor(matrix_to_axis_angle_np(c_T_w[:3, :3]), dtype=dtype, requires_grad=True)
    trans = torch.tensor(c_T_w[:3, 3], dtype=dtype, requires_grad=True)
    groups = [{'params': [art]}]
    if config.optimize_wrist:
        groups += [{'params': [rvec]}, {'params': [trans], 'lr': config.lr_translation_m}]
    lower, upper = (torch.tensor(a, dtype=dtype) for a in articulation_limits())
    uv = torch.tensor(keypoints_2d, dtype=dtype)
    box = float(max(np.ptp(keypoints_2d, axis=0).max(), 1.0)) * 0.05

    allowed_mm = torch.zeros(len(ids), dtype=dtype)
    allowed_mm[:n_contact] = config.contact_depth_m * 1000.0
    fixed_c_R_w = None if config.optimize_wrist else axis_angle_to_matrix(rvec).detach()

    def losses() -> dict[str, torch.Tensor]:
        c_R_w = axis_angle_to_matrix(rvec) if fixed_c_R_w is None else fixed_c_R_w
        w_T_j, w_kp = forward_kinematics(art[None], 1.0)  # at scale 1: both scale linearly
        w_v = skinning.pose(w_T_j, scale)[0] * w_mirror
        c_v = w_v @ c_R_w.T + trans
        d_mm = sdf_fn(c_v) * 1000.0
        penetration = torch.relu(-d_mm - allowed_mm).sum() / n_contact
        d_contact = d_mm[:n_contact]
        near = (d_contact.detach().abs() < config.tau_m * 1000.0).to(dtype)
        gap = (torch.relu(d_contact - config.epsilon_m * 1000.0)
               + torch.relu(-d_contact - max(config.contact_depth_m * 1000.0,
                                              config.epsilon_m * 1000.0)))
        contact = (near * gap).sum() / near.sum().clamp_min(1.0)
        c_kp = (w_kp[0] * (scale * w_mirror)) @ c_R_w.T + trans
        proj = torch.stack([intrinsics.fx * c_kp[:, 0] / c_kp[:, 2] + intrinsics.cx,
                            intrinsics.fy * c_kp[:, 1] / c_kp[:, 2] + intrinsics.cy], 1)
        keypoints = ((proj - uv) ** 2).sum(1).mean() / box ** 2
        prior = ((art - art0) ** 2).sum() + 10.0 * (torch.relu(lower - art) ** 2
                                                    + torch.relu(art - upper) ** 2).sum()
        return {'penetration': penetration, 'contact': contact, 'keypoints': keypoints,
                'prior': prior}

    weights = {'penetration': config.w_penetration, 'contact': config.w_contact,
               'keypoints': config.w_keypoints, 'prior': config.w_prior}
    optimizer = torch.optim.Adam(groups, lr=config.lr)
    start = None
    for _ in range(config.iterations):
        optimizer.zero_grad()
        terms = losses()
        if start is None:
            start = {k: float(v.detach()) for k, v in terms.items()}
        sum(weights[k] * v for k, v in terms.items()).backward()
        optimizer.step()
        if config.max_change_rad is not None:
            with torch.no_grad():
                art.copy_(art0 + (art - art0).clamp(-config.max_change_rad, config.max_change_rad))
    with torch.no_grad():
        end = {k: float(v) for k, v in losses().items()}
        out_T = np.eye(4)
        out_T[:3, :3] = axis_angle_to_matrix(rvec).double().numpy()
        out_T[:3, 3] = trans.double().numpy()
    return RefineResult(art.detach().double().numpy(), out_T, start or end, end)


def warm_up_refinement(mesh: HandMesh) -> None:
    """Run one refinement step on a made-up hand and ball: the first refinement of a process
    pays a one-off set-up cost (autograd and optimizer) that the first camera frame of a live
    node should not pay."""
    intrinsics = CameraIntrinsics.default_for(640, 480)
    c_T_w = np.eye(4)
    c_T_w[2, 3] = 0.5
    articulation = np.zeros((15, 3))
    _, w_keypoints = forward_kinematics(torch.zeros(1, 15, 3), 1.0)
    keypoints_2d = intrinsics.project(w_keypoints[0].numpy() + c_T_w[:3, 3])
    c_centre = torch.tensor([0.07, 0.0, 0.5])

    def ball(c_points: torch.Tensor) -> torch.Tensor:
        return (c_points - c_centre).norm(dim=-1) - 0.03

    refine_hand(mesh, articulation, 1.0, c_T_w, False, keypoints_2d, intrinsics, ball,
                RefineConfig(iterations=1))
