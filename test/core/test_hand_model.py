import numpy as np
import pytest
import torch
import trimesh

from ihoi_core.geometry import axis_angle_to_matrix_np, matrix_to_axis_angle_np, rot_z
from ihoi_core.hand_mesh import hand_mesh, mirror_faces
from ihoi_core.hand_model import (ARTICULATION_NAMES, JOINT_NAMES, KEYPOINT_NAMES,
                                  forward_kinematics, forward_kinematics_np, mirror_wrist_points,
                                  sample_articulation)


def test_names():
    assert len(JOINT_NAMES) == 16 and len(KEYPOINT_NAMES) == 21
    assert len(ARTICULATION_NAMES) == 45 and ARTICULATION_NAMES[:3] == (
        'index_mcp_x', 'index_mcp_y', 'index_mcp_z')
    assert ARTICULATION_NAMES[-1] == 'thumb_ip_z'


def test_rest_joints_hand_computed():
    w_T_j, kp = forward_kinematics_np(np.zeros((15, 3)))
    # Index knuckle at (0.090, 0.024, 0); its proximal bone (42 mm) splayed 8 deg towards the thumb.
    pip = np.array([0.090, 0.024, 0.0]) + rot_z(np.deg2rad(8.0)) @ np.array([0.042, 0, 0])
    np.testing.assert_allclose(kp[5], [0.090, 0.024, 0.0], atol=1e-9)
    np.testing.assert_allclose(kp[6], pip, atol=1e-7)
    # Middle finger straight along +x: tip at 94 + 46 + 29 + 24 mm.
    np.testing.assert_allclose(kp[12], [0.193, 0.002, 0.0], atol=1e-7)
    np.testing.assert_allclose(w_T_j[4, :3, 3], kp[9])


def test_flexion_curls_towards_palm():
    art = np.zeros((15, 3))
    art[3, 1] = np.pi / 2  # middle MCP flexed 90 degrees
    _, kp = forward_kinematics_np(art)
    # The palm faces -z: the proximal phalanx now points straight into the palm side.
    np.testing.assert_allclose(kp[10], [0.094, 0.002, -0.046], atol=1e-7)
    np.testing.assert_allclose(kp[12], [0.094, 0.002, -0.046 - 0.029 - 0.024], atol=1e-7)


def test_scale_and_batch():
    rng = np.random.default_rng(0)
    art = torch.tensor(sample_articulation(rng, 4), dtype=torch.float64)
    w_T_j, kp = forward_kinematics(art, torch.tensor([1.0, 2.0, 1.0, 0.5], dtype=torch.float64))
    _, kp1 = forward_kinematics(art, 1.0)
    assert w_T_j.shape == (4, 16, 4, 4) and kp.shape == (4, 21, 3)
    torch.testing.assert_close(kp[1], 2.0 * kp1[1])
    rot = w_T_j[..., :3, :3]
    torch.testing.assert_close(rot @ rot.transpose(-1, -2), torch.eye(3, dtype=torch.float64)
                               .expand_as(rot), atol=1e-9, rtol=0)


def test_axis_angle_round_trip():
    rng = np.random.default_rng(1)
    aa = rng.normal(size=(100, 3))
    aa *= (rng.uniform(0.0, 3.0, size=(100, 1)) / np.linalg.norm(aa, axis=1, keepdims=True))
    back = matrix_to_axis_angle_np(axis_angle_to_matrix_np(aa))
    np.testing.assert_allclose(axis_angle_to_matrix_np(back), axis_angle_to_matrix_np(aa), atol=1e-9)


def test_mesh_watertight_and_hand_sized():
    mesh = hand_mesh()
    tm = trimesh.Trimesh(mesh.rest_vertices, mesh.faces, process=False)
    assert tm.is_watertight and tm.is_winding_consistent
    assert 300e-6 < tm.volume < 500e-6  # an adult hand is ~400 cm^3
    assert 2000 < len(mesh.faces) < 12000
    np.testing.assert_allclose(mesh.skin_weights.sum(1), 1.0, atol=1e-5)
    for name, ids in mesh.contact_regions.items():
        assert len(ids) > 20, name


def test_posed_mesh_follows_skeleton():
    mesh = hand_mesh()
    art = np.zeros((15, 3))
    art[3, 1] = np.pi / 2
    v = mesh.pose_np(art)
    _, kp = forward_kinematics_np(art)
    tip_near = np.linalg.norm(v - kp[12], axis=1).min()
    assert tip_near < 0.012  # the middle fingertip's surface is within a finger radius
    # Untouched fingers do not move.
    index_tip = np.argmin(np.linalg.norm(mesh.rest_vertices - kp[8], axis=1))
    np.testing.assert_allclose(v[index_tip], mesh.rest_vertices[index_tip], atol=1e-6)


def test_mirror_round_trip():
    mesh = hand_mesh()
    w_left = mirror_wrist_points(mesh.rest_vertices)
    np.testing.assert_array_equal(mirror_wrist_points(w_left), mesh.rest_vertices)
    left = trimesh.Trimesh(w_left, mirror_faces(mesh.faces), process=False)
    assert left.is_watertight and left.volume == pytest.approx(
        trimesh.Trimesh(mesh.rest_vertices, mesh.faces, process=False).volume)
    assert left.volume > 0  # outward normals after mirroring


def test_the_numpy_kinematics_are_the_torch_ones():
    from ihoi_core.geometry import axis_angle_to_matrix
    rng = np.random.default_rng(2)
    aa = np.concatenate([rng.normal(size=(40, 3)), np.zeros((1, 3)),
                         1e-5 * rng.normal(size=(4, 3))])
    np.testing.assert_allclose(axis_angle_to_matrix_np(aa),
                               axis_angle_to_matrix(torch.as_tensor(aa)).numpy(), atol=1e-14)
    for art in sample_articulation(rng, 10, spread=1.5):
        w_T_j, kp = forward_kinematics(torch.as_tensor(art[None]), 1.3)
        np_T_j, np_kp = forward_kinematics_np(art, 1.3)
        np.testing.assert_allclose(np_T_j, w_T_j[0].numpy(), atol=1e-12)
        np.testing.assert_allclose(np_kp, kp[0].numpy(), atol=1e-12)
