"""Metrics on analytic cases."""
import numpy as np
import pytest
import trimesh

from ihoi_core.evaluation.baseline import primitive_mesh
from ihoi_core.sdf.hand_view import Pose
from ihoi_core.evaluation.metrics import (chamfer_mm, fscore, intersection_volume_cm3,
                                          nearest_distances, point_metrics, sample_surface, solid_voxels)


def _sphere_points(rng, count, radius, centre=(0.0, 0.0, 0.0)):
    d = rng.normal(size=(count, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True) * radius + np.asarray(centre)


def test_identical_point_sets():
    pts = _sphere_points(np.random.default_rng(0), 2000, 0.05)
    m = point_metrics(pts, pts)
    assert m['f5'] == 1.0 and m['f10'] == 1.0 and m['chamfer_mm'] == 0.0


def test_shifted_sphere_chamfer_and_fscore():
    rng = np.random.default_rng(1)
    radius, shift = 0.05, 0.006
    truth = _sphere_points(rng, 200000, radius)  # dense: nearest point ~ nearest surface point
    pred = _sphere_points(rng, 5000, radius, (shift, 0.0, 0.0))
    # Distance from a point of the shifted sphere to the original one, averaged over the sphere
    # (cos of the angle to the shift uniform on [-1, 1]).
    c = np.linspace(-1, 1, 200001)
    dist = np.abs(np.sqrt(radius ** 2 + shift ** 2 + 2 * radius * shift * c) - radius)
    expected_mm = 1000 * dist.mean()  # the same both ways by symmetry
    d_pt = nearest_distances(pred, truth)
    assert 1000 * d_pt.mean() == pytest.approx(expected_mm, abs=0.1)
    m = point_metrics(pred, truth[:20000])
    assert m['chamfer_mm'] == pytest.approx(expected_mm, abs=0.3)
    # F@5mm: a share of the points are further than 5 mm; F@10mm: all are within 6 mm.
    assert 0.0 < m['f5'] < 1.0 and m['f10'] == pytest.approx(1.0, abs=0.01)
    share = (dist < 0.005).mean()
    assert fscore(d_pt, d_pt, 0.005)[1] == pytest.approx(share, abs=0.03)
    assert chamfer_mm(np.full(3, 0.002), np.full(5, 0.004)) == pytest.approx(3.0)


def test_surface_sampling_is_on_the_mesh_and_uniform():
    rng = np.random.default_rng(2)
    box = trimesh.creation.box((0.1, 0.02, 0.02))
    pts = sample_surface(box.vertices, box.faces, 20000, rng)
    assert np.abs(np.abs(pts).max(0) - [0.05, 0.01, 0.01]).max() < 1e-9
    on_big_faces = (np.abs(np.abs(pts[:, 1]) - 0.01) < 1e-9).mean()  # 2 of the 4 long faces
    assert on_big_faces == pytest.approx(0.5 * 0.4 / 0.42 + 0.0, abs=0.02)


def test_intersection_volume_of_two_spheres():
    big, small = trimesh.creation.icosphere(5, 0.05), trimesh.creation.icosphere(5, 0.04)
    d = 0.06
    small.apply_translation([d, 0.002, -0.001])
    R, r = 0.05, 0.04
    lens = np.pi * (R + r - d) ** 2 * (d * d + 2 * d * r - 3 * r * r + 2 * d * R + 6 * r * R
                                       - 3 * R * R) / (12 * d) * 1e6
    v = intersection_volume_cm3(big.vertices, big.faces, small.vertices, small.faces)
    assert v == pytest.approx(lens, rel=0.03)
    far = small.copy()
    far.apply_translation([0.2, 0, 0])
    assert intersection_volume_cm3(big.vertices, big.faces, far.vertices, far.faces) == 0.0


def test_touching_boxes_do_not_intersect():
    a = trimesh.creation.box((0.04, 0.04, 0.04))
    b = trimesh.creation.box((0.04, 0.04, 0.04))
    b.apply_translation([0.04, 0.0, 0.0])
    assert intersection_volume_cm3(a.vertices, a.faces, b.vertices, b.faces) < 0.05
    solid = solid_voxels(a.vertices, a.faces, np.full(3, -0.03), 0.001, (60, 60, 60))
    assert solid.sum() * 1e-3 == pytest.approx(64.0, rel=0.01)


def test_primitive_baseline_is_a_closed_mesh_in_front_of_the_palm():
    c_T_w = np.eye(4)
    c_T_w[:3, 3] = [0.0, 0.0, 0.5]
    verts, faces = primitive_mesh(Pose(np.zeros((15, 3), np.float32), 1.0, c_T_w))
    mesh = trimesh.Trimesh(verts, faces)
    assert mesh.is_watertight and mesh.volume > 0
    assert verts[:, 2].mean() < 0.5  # palm side is -z of the wrist frame


def test_wrist_frame_scores_cancel_the_wrist_pose_error_and_keep_the_rest():
    from ihoi_core.geometry import axis_angle_to_matrix_np
    from ihoi_core.evaluation.eval_data import EvalSample
    from ihoi_core.evaluation.evaluate import score_mesh
    rng = np.random.default_rng(3)
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.03)
    w_verts = np.asarray(sphere.vertices) + [0.0, 0.0, 0.05]  # the object, wrist frame
    c_T_w = np.eye(4)
    c_T_w[:3, 3] = [0.02, -0.01, 0.5]
    c_surface = w_verts @ c_T_w[:3, :3].T + c_T_w[:3, 3]
    sample = EvalSample(np.zeros((8, 8, 3), np.uint8), np.eye(3),
                        Pose(np.zeros((15, 3), np.float32), 1.0, c_T_w), None,
                        c_surface, 'sphere', 'sphere')
    hand_v, hand_f = np.asarray(sphere.vertices) + [1.0, 0, 0], np.asarray(sphere.faces)
    # The conditioning wrist is 4 cm too deep and turned 0.3 rad; the prediction is the true
    # object in that wrong wrist frame: exact in the wrist frame, 4 cm off in the camera frame.
    wrong = np.eye(4)
    wrong[:3, :3] = axis_angle_to_matrix_np(np.array([0.0, 0.3, 0.0]))
    wrong[:3, 3] = c_T_w[:3, 3] + [0.0, 0.0, 0.04]
    c_pred = w_verts @ wrong[:3, :3].T + wrong[:3, 3]
    s = score_mesh(c_pred, sphere.faces, sample, hand_v, hand_f, rng, wrong)
    assert s['f5'] < 0.2 and s['chamfer_mm'] > 10
    assert s['wrist_f5'] > 0.95 and s['wrist_chamfer_mm'] < 1.0
    # Under the true pose the two frames agree exactly.
    t = score_mesh(c_surface, sphere.faces, sample, hand_v, hand_f,
                   np.random.default_rng(4), c_T_w)
    assert t['wrist_f5'] == t['f5'] and t['wrist_chamfer_mm'] == pytest.approx(t['chamfer_mm'])
    # The same misplaced mesh from a hand at the true wrist pose is wrong in both frames.
    off = score_mesh(c_pred, sphere.faces, sample, hand_v, hand_f, np.random.default_rng(5),
                     c_T_w)
    assert off['wrist_f5'] < 0.2
