"""Depth images (units, sizes, files) and the depth placement of the hand fit."""
from dataclasses import replace

import numpy as np
import pytest

from ihoi_core.depth import DepthImage, align_depth, depth_from_raw, load_depth_file
from ihoi_core.depth_fit import DepthFitConfig, place_with_depth
from ihoi_core.geometry import axis_angle_to_matrix_np
from ihoi_core.hand_fit import HandFit
from ihoi_core.hand_mesh import hand_mesh
from ihoi_core.hand_model import forward_kinematics_np, sample_articulation
from ihoi_core.raster import mesh_depth
from ihoi_core.types import CameraIntrinsics, InputError

INTR = CameraIntrinsics.default_for(640, 480)
CONFIG = DepthFitConfig(wrist_offset_w=(0.0, 0.0, 0.0))  # the keypoints are the model's own


def _hand(seed):
    """A random model hand (its exact keypoints are the detections) and the RGB fit that a
    wrong hand size gives: the same hand scaled about the camera centre."""
    rng = np.random.default_rng(seed)
    art = sample_articulation(rng, 1)[0]
    scale = rng.uniform(0.9, 1.1)
    c_T_w = np.eye(4)
    c_T_w[:3, :3] = axis_angle_to_matrix_np(rng.normal(size=3))
    c_T_w[:3, 3] = [rng.uniform(-0.08, 0.08), rng.uniform(-0.06, 0.06), rng.uniform(0.4, 0.8)]
    _, w_kp = forward_kinematics_np(art, scale)
    c_kp = w_kp @ c_T_w[:3, :3].T + c_T_w[:3, 3]
    truth = HandFit(art, scale, c_T_w, c_kp, 0.0)
    return rng, INTR.project(c_kp), truth


def _wrong_size(truth, factor):
    c_T_w = truth.c_T_w.copy()
    c_T_w[:3, 3] *= factor
    return HandFit(truth.articulation, truth.scale * factor, c_T_w, truth.c_keypoints * factor,
                   0.0)


def _rendered_depth(fit):
    """The depth a camera sees of the fit's hand mesh (the model's own surface), metres."""
    mesh = hand_mesh(CONFIG.mesh_voxel_m)
    c_vertices = (mesh.pose_np(fit.articulation, fit.scale) @ fit.c_T_w[:3, :3].T
                  + fit.c_T_w[:3, 3])
    return mesh_depth(c_vertices, mesh.faces, INTR).astype(np.float32)


def _wrist_mm(placed, truth):
    return 1000.0 * np.linalg.norm(placed.fit.c_T_w[:3, 3] - truth.c_T_w[:3, 3])


@pytest.mark.parametrize('seed', range(5))
def test_depth_recovers_a_known_placement(seed):
    _, uv, truth = _hand(seed)
    depth = _rendered_depth(truth)
    wrong = _wrong_size(truth, 1.25)  # MediaPipe's size 25% too large
    assert abs(wrong.c_T_w[2, 3] - truth.c_T_w[2, 3]) > 0.05
    scale_only = place_with_depth(wrong, depth, uv, INTR, replace(CONFIG, icp_iterations=0))
    assert scale_only.used and scale_only.inliers > 100
    np.testing.assert_allclose(scale_only.fit.c_T_w, truth.c_T_w, atol=1e-6)  # exact
    assert scale_only.fit.scale == pytest.approx(truth.scale, rel=1e-6)
    placed = place_with_depth(wrong, depth, uv, INTR, CONFIG)  # the ICP stays on it
    assert placed.used and _wrist_mm(placed, truth) < 1.0
    np.testing.assert_allclose(placed.fit.articulation, wrong.articulation)


def test_a_fit_far_too_small_is_placed_and_a_far_larger_change_is_refused():
    """The RGB fit trades size against distance: the bundled demo's is 0.58x the true size."""
    _, uv, truth = _hand(0)
    depth = _rendered_depth(truth)
    placed = place_with_depth(_wrong_size(truth, 0.58), depth, uv, INTR, CONFIG)
    assert placed.used and placed.factor == pytest.approx(1 / 0.58, rel=1e-3)
    assert _wrist_mm(placed, truth) < 1.0
    too_far = place_with_depth(_wrong_size(truth, 0.58), 1.6 * depth, uv, INTR, CONFIG)
    assert not too_far.used and 'bound 2.5x' in too_far.note  # 2.76x


@pytest.mark.parametrize('seed', range(5))
def test_occluder_holes_and_flying_pixels_do_not_pull_it(seed):
    rng, uv, truth = _hand(seed)
    depth = _rendered_depth(truth)
    v, u = np.nonzero(depth > 0)
    # a nearer occluder (the object) over a third of the hand's box, 3-8 cm in front
    cover = (slice(v.min(), v.min() + (v.max() - v.min()) // 3 + 1), slice(u.min(), u.max() + 1))
    depth[cover] = np.where(depth[cover] > 0, depth[cover] - rng.uniform(0.03, 0.08), 0.0)
    wrong = _wrong_size(truth, 0.8)
    untrimmed = replace(CONFIG, inlier_m=1.0, icp_iterations=0)
    assert _wrist_mm(place_with_depth(wrong, depth, uv, INTR, untrimmed), truth) > 5.0
    depth[rng.random(depth.shape) < 0.3] = 0.0  # random dropouts
    flying = (rng.random(depth.shape) < 0.05) & (depth > 0)  # edge pixels, hand to background
    depth[flying] *= rng.uniform(1.05, 1.6, size=flying.sum())
    placed = place_with_depth(wrong, depth, uv, INTR, CONFIG)
    assert placed.used and _wrist_mm(placed, truth) < 2.0


def test_the_detectors_wrist_offset_moves_the_placed_hand():
    _, uv, truth = _hand(0)
    depth = _rendered_depth(truth)
    exact = replace(CONFIG, icp_iterations=0)
    plain = place_with_depth(truth, depth, uv, INTR, exact)
    offset = place_with_depth(truth, depth, uv, INTR,
                              replace(exact, wrist_offset_w=(0.01, 0.0, 0.0)))
    moved = plain.fit.c_T_w[:3, 3] - offset.fit.c_T_w[:3, 3]
    np.testing.assert_allclose(moved, 0.01 * truth.scale * truth.c_T_w[:3, 0], atol=1e-9)
    np.testing.assert_allclose(plain.fit.c_keypoints - offset.fit.c_keypoints,
                               np.tile(moved, (21, 1)), atol=1e-9)


def test_mesh_depth_is_the_nearest_surface():
    far = np.array([[-0.1, -0.1, 1.0], [0.1, -0.1, 1.0], [0.1, 0.1, 1.0], [-0.1, 0.1, 1.0]])
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    near = far * 0.25 + [0.0, 0.0, 0.25]  # a smaller square at 0.5 m, in front of the centre
    depth = mesh_depth(np.concatenate([far, near]), np.concatenate([faces, faces + 4]), INTR)
    assert depth[240, 320] == pytest.approx(0.5) and depth[240, 380] == pytest.approx(1.0)
    assert depth[0, 0] == 0.0
    side = 0.2 * INTR.fx  # the far square's side in pixels
    assert abs((depth > 0).sum() - side * side) < 4 * side


def test_no_depth_reading_keeps_the_rgb_fit():
    _, uv, fit = _hand(0)
    placed = place_with_depth(fit, np.zeros((INTR.height, INTR.width), np.float32), uv,
                              INTR)
    assert not placed.used and placed.fit is fit and 'have a depth reading' in placed.note


def test_units_and_no_reading_conventions():
    mm = np.array([[0, 500], [1000, 65535]], np.uint16)
    np.testing.assert_allclose(depth_from_raw(mm).depth_m, [[0, 0.5], [1.0, 65.535]], rtol=1e-6)
    metres = np.array([[np.nan, 0.5], [0.0, -1.0]], np.float32)
    np.testing.assert_allclose(depth_from_raw(metres).depth_m, [[0, 0.5], [0, 0]])
    with pytest.raises(InputError) as error:  # a 32FC1 image holding millimetres
        depth_from_raw(np.full((4, 4), 600.0, np.float32))
    assert error.value.kind == 'depth units' and 'millimetres' in str(error.value)
    np.testing.assert_allclose(depth_from_raw(np.full((2, 2), 600.0, np.float32), 0.001).depth_m,
                               0.6, rtol=1e-6)
    for raw, kind in ((np.zeros((4, 4), np.uint16), 'depth all invalid'),
                      (np.zeros((4, 4), np.int32), 'depth encoding'),
                      (np.zeros((4, 4, 3), np.uint16), 'depth shape')):
        with pytest.raises(InputError) as error:
            depth_from_raw(raw)
        assert error.value.kind == kind


def test_depth_of_another_size_is_scaled_if_the_aspect_matches():
    depth = DepthImage(np.arange(1, 13, dtype=np.float32).reshape(3, 4))
    doubled = align_depth(depth, 8, 6).depth_m
    assert doubled.shape == (6, 8)
    np.testing.assert_array_equal(doubled[::2, ::2], depth.depth_m)  # no invented readings
    with pytest.raises(InputError) as error:
        align_depth(depth, 8, 8)
    assert error.value.kind == 'depth size'


def test_depth_files(tmp_path):
    import cv2
    mm = np.full((6, 8), 750, np.uint16)
    cv2.imwrite(str(tmp_path / 'd.png'), mm)
    np.testing.assert_allclose(load_depth_file(tmp_path / 'd.png').depth_m, 0.75, rtol=1e-6)
    np.save(tmp_path / 'd.npy', np.full((6, 8), 0.75, np.float32))
    np.testing.assert_allclose(load_depth_file(tmp_path / 'd.npy').depth_m, 0.75)
    cv2.imwrite(str(tmp_path / 'rgb.png'), np.zeros((6, 8, 3), np.uint8))
    with pytest.raises(InputError) as error:
        load_depth_file(tmp_path / 'rgb.png')
    assert error.value.kind == 'depth encoding'


def test_a_fit_at_the_camera_is_not_placed():
    _, uv, truth = _hand(0)
    depth = _rendered_depth(truth)
    broken = _wrong_size(truth, 0.01)  # the keypoints a few millimetres from the camera
    placed = place_with_depth(broken, depth, uv, INTR, CONFIG)
    assert not placed.used and placed.fit is broken and 'at the camera' in placed.note
