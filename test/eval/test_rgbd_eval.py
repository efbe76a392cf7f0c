"""`ihoi eval-rgbd --hands-only` on fake grasps whose stored depth is the hand mesh's own."""
import json
from dataclasses import replace

import numpy as np
from sdf_fakes import K, fake_sample, write_fake_dataset

from ihoi_core.data.depth_sensor import with_background
from ihoi_core.data.format import write_shard
from ihoi_core.depth_fit import DepthFitConfig
from ihoi_core.evaluation.rgbd import evaluate_rgbd, with_room
from ihoi_core.hand_mesh import hand_mesh
from ihoi_core.raster import mesh_depth
from ihoi_core.types import CameraIntrinsics


def _with_hand_depth(sample):
    """The sample with its depth: the true hand mesh rendered (the object is left unseen)."""
    size = sample.image.shape[0]
    intr = CameraIntrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], size, size)
    mesh = hand_mesh(DepthFitConfig().mesh_voxel_m)
    c_T_w = sample.c_T_w.astype(np.float64)
    c_vertices = mesh.pose_np(sample.articulation.astype(np.float64), 1.0) @ c_T_w[:3, :3].T \
        + c_T_w[:3, 3]
    return replace(sample, depth=mesh_depth(c_vertices, mesh.faces, intr).astype(np.float32))


def test_hands_only_places_the_true_hand_and_pulls_the_noisy_one_in(tmp_path):
    data = write_fake_dataset(tmp_path / 'data', 4)
    rng = np.random.default_rng(0)
    write_shard(data / 'shard_00000.npz', [_with_hand_depth(fake_sample(rng, i))
                                           for i in range(4)])
    summary = evaluate_rgbd(data, tmp_path / 'out', 'test', 4, 0, hands_only=True)
    true, noisy = summary['true'], summary['noise1']
    assert true['rgb']['wrist_mm_median'] == 0.0 and true['rgbd']['depth_used_rate'] == 1.0
    assert true['rgbd']['wrist_mm_median'] < 3.0  # the sensor model's noise and holes only
    assert noisy['rgbd']['wrist_mm_median'] < 0.5 * noisy['rgb']['wrist_mm_median']
    assert len(true['rgbd']['wrist_xyz_mm_median']) == 3
    report = (tmp_path / 'out' / 'rgbd.md').read_text()
    assert 'hand placement' in report and 'F@5' not in report
    records = json.loads((tmp_path / 'out' / 'per_sample.json').read_text())
    assert {r['condition'] for r in records} >= {'true', 'noise1'}


def test_the_background_wall_fills_only_the_empty_pixels():
    depth = np.array([[0.0, 0.4], [np.nan, 0.6]], np.float32)
    walled = with_background(depth, 1.5)
    assert walled.dtype == np.float32
    assert np.array_equal(walled, np.array([[1.5, 0.4], [1.5, 0.6]], np.float32))
    assert np.isnan(depth[1, 0])  # the stored depth is not changed


def test_the_wall_behind_the_wrist_follows_each_wrist():
    depth = np.array([[0.0, 0.4], [np.nan, 0.6]], np.float32)
    for wrist_z in (0.35, 0.8):
        walled = with_room(depth, np.array([0.0, 0.0, wrist_z]), K, behind_wrist_m=0.2)
        assert np.allclose(walled[[0, 1], [0, 0]], wrist_z + 0.2)
        assert np.array_equal(walled[:, 1], depth[:, 1])
    wrist = np.array([0.0, 0.0, 0.8])
    assert np.allclose(with_room(depth, wrist, K, 1.5, 0.2)[1, 0], 1.5)  # a fixed wall wins
    assert with_room(depth, wrist, K) is depth


def test_a_tilted_wall_is_a_plane_through_the_point_behind_the_wrist():
    size = 64
    depth = np.zeros((size, size), np.float32)
    c_wrist = np.array([0.03, -0.02, 0.5])
    k = K * [[size / 256], [size / 256], [1]]
    walled = with_room(depth, c_wrist, k, 0.0, 0.15, slope=0.5, angle=0.3)
    v, u = np.mgrid[0:size, 0:size]
    z = walled.astype(np.float64)
    points = np.stack([(u + 0.5 - k[0, 2]) / k[0, 0] * z, (v + 0.5 - k[1, 2]) / k[1, 1] * z, z],
                      -1).reshape(-1, 3)
    free = (z > c_wrist[2] + 0.05 + 1e-4).reshape(-1)  # where the clamp does not hold
    grad = 0.5 * np.array([np.cos(0.3), np.sin(0.3)])
    expected = c_wrist[2] + 0.15 + (points[:, :2] - c_wrist[:2]) @ grad
    assert free.mean() > 0.5
    np.testing.assert_allclose(points[free, 2], expected[free], atol=1e-5)
