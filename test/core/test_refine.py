"""Refinement against an analytic sphere the hand penetrates."""
import numpy as np
import torch

from ihoi_core.hand_mesh import hand_mesh
from ihoi_core.hand_model import forward_kinematics_np
from ihoi_core.refine import RefineConfig, refine_hand
from ihoi_core.types import CameraIntrinsics

INTR = CameraIntrinsics.default_for(640, 480)


def _scene():
    art = np.zeros((15, 3))
    art[[0, 3, 9, 6], 1] = 0.9  # fingers curled at the knuckles, into the ball below the palm
    art[[1, 4, 10, 7], 1] = 0.9
    c_T_w = np.eye(4)
    c_T_w[:3, 3] = [0.0, 0.0, 0.5]
    _, w_kp = forward_kinematics_np(art)
    c_kp = w_kp + c_T_w[:3, 3]
    uv = np.stack([INTR.fx * c_kp[:, 0] / c_kp[:, 2] + INTR.cx,
                   INTR.fy * c_kp[:, 1] / c_kp[:, 2] + INTR.cy], 1)
    c_centre = torch.tensor([0.075, 0.0, 0.5 - 0.06])  # a 4 cm ball just under the palm

    def sdf_fn(c_points):
        return (c_points - c_centre).norm(dim=-1) - 0.04

    return art, c_T_w, uv, sdf_fn


def _penetration_mm(art, c_T_w, sdf_fn):
    w_v = hand_mesh().pose_np(art)
    d = sdf_fn(torch.tensor(w_v + c_T_w[:3, 3])).numpy()
    return float(np.clip(-d, 0, None).max() * 1000), float((d < 0).mean())


def test_refinement_reduces_penetration_and_keeps_keypoints():
    art, c_T_w, uv, sdf_fn = _scene()
    depth0, frac0 = _penetration_mm(art, c_T_w, sdf_fn)
    assert depth0 > 5.0  # the fixture really penetrates
    out = refine_hand(hand_mesh(), art, 1.0, c_T_w, False, uv, INTR, sdf_fn,
                      RefineConfig(iterations=40))
    depth1, frac1 = _penetration_mm(out.articulation, c_T_w, sdf_fn)
    assert depth1 < 0.6 * depth0 and frac1 < 0.6 * frac0
    assert out.loss_end['penetration'] < 0.5 * out.loss_start['penetration']
    _, w_kp = forward_kinematics_np(out.articulation)
    c_kp = w_kp + c_T_w[:3, 3]
    proj = np.stack([INTR.fx * c_kp[:, 0] / c_kp[:, 2] + INTR.cx,
                     INTR.fy * c_kp[:, 1] / c_kp[:, 2] + INTR.cy], 1)
    assert np.linalg.norm(proj - uv, axis=1).mean() < 8.0  # pixels: still on the detected hand


def test_wrist_refinement_moves_a_misplaced_hand_back_onto_its_keypoints():
    art, c_T_w, uv, _ = _scene()
    far = lambda p: torch.full((len(p),), 1.0)  # noqa: E731  no object: keypoints only
    start = c_T_w.copy()
    start[:3, 3] += [0.012, -0.008, 0.0]  # 12 mm and 8 mm off sideways: ~15 px in the image
    out = refine_hand(hand_mesh(), art, 1.0, start, False, uv, INTR, far,
                      RefineConfig(iterations=20, optimize_wrist=True))
    lateral_mm = lambda T: 1000 * np.linalg.norm(T[:2, 3] - c_T_w[:2, 3])  # noqa: E731
    assert lateral_mm(out.c_T_w) < 0.5 * lateral_mm(start)
    # Steps of lr_translation_m: the wrist cannot run away in a few iterations.
    assert np.linalg.norm(out.c_T_w[:3, 3] - start[:3, 3]) < 20 * 0.005 + 1e-6


def test_trust_region_bounds_every_articulation_change():
    art, c_T_w, uv, sdf_fn = _scene()
    free = refine_hand(hand_mesh(), art, 1.0, c_T_w, False, uv, INTR, sdf_fn,
                       RefineConfig(iterations=40, max_change_rad=None))
    assert np.abs(free.articulation - art).max() > 0.1  # unbounded, the fixture moves further
    bounded = refine_hand(hand_mesh(), art, 1.0, c_T_w, False, uv, INTR, sdf_fn,
                          RefineConfig(iterations=40, max_change_rad=0.1))
    assert np.abs(bounded.articulation - art).max() <= 0.1 + 1e-6
    assert bounded.loss_end['penetration'] < bounded.loss_start['penetration']


def test_refinement_works_after_the_skeleton_was_first_built_in_inference_mode():
    """The object model runs forward kinematics under inference_mode before any refinement;
    the cached rest skeleton must still be usable by autograd (it once was not)."""
    from ihoi_core.hand_model import default_skeleton, forward_kinematics
    default_skeleton.cache_clear()
    with torch.inference_mode():
        forward_kinematics(torch.zeros(1, 15, 3))
    art, c_T_w, uv, sdf_fn = _scene()
    out = refine_hand(hand_mesh(), art, 1.0, c_T_w, False, uv, INTR, sdf_fn,
                      RefineConfig(iterations=2))
    assert out.loss_end['penetration'] < out.loss_start['penetration']


def test_contact_depth_keeps_finger_pads_pressed_on_the_object():
    """With contact_depth_m the pads may stay a little inside (and so keep touching), while
    the deep penetration is still removed; without it the fixture's hand lets go of the ball."""
    art, c_T_w, uv, sdf_fn = _scene()
    mesh = hand_mesh()
    pads = np.unique(np.concatenate(list(mesh.contact_regions.values())))
    others = np.setdiff1d(np.arange(len(mesh.rest_vertices)), pads)

    def depth_mm(articulation):
        return -1000 * sdf_fn(torch.tensor(mesh.pose_np(articulation) + c_T_w[:3, 3])).numpy()

    assert depth_mm(art).max() > 8.0
    for contact_depth_m, touching in ((0.0, False), (0.002, True)):
        out = refine_hand(mesh, art, 1.0, c_T_w, False, uv, INTR, sdf_fn,
                          RefineConfig(iterations=40, contact_depth_m=contact_depth_m))
        depth = depth_mm(out.articulation)
        assert depth.max() < 3.5  # the 9 mm deep fingers came out
        assert (depth[others] > 0).mean() < 0.005  # only the pads may stay inside
        pressed = (depth[pads] > -1.0) & (depth[pads] < 1000 * contact_depth_m + 1.0)
        assert (pressed.sum() >= 10) == touching
