"""Depth images (units, sizes, files) and the depth placement of the hand fit."""
import numpy as np
import pytest

from ihoi_core.depth import DepthImage, align_depth, depth_from_raw, load_depth_file
from ihoi_core.depth_fit import place_with_depth, skin_radii
from ihoi_core.geometry import axis_angle_to_matrix_np
from ihoi_core.hand_fit import HandFit
from ihoi_core.hand_model import forward_kinematics_np, sample_articulation
from ihoi_core.types import CameraIntrinsics, InputError

INTR = CameraIntrinsics.default_for(640, 480)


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


def _depth_image(uv, skin_depth, half=4):
    """A depth image that is `skin_depth` in a square around each keypoint, empty elsewhere."""
    depth = np.zeros((INTR.height, INTR.width), np.float32)
    for (u, v), d in sorted(zip(np.round(uv).astype(int), skin_depth), key=lambda x: -x[1]):
        depth[max(v - half, 0):v + half + 1, max(u - half, 0):u + half + 1] = d
    return depth


@pytest.mark.parametrize('seed', range(5))
def test_depth_recovers_the_true_placement_exactly(seed):
    _, uv, truth = _hand(seed)
    depth = _depth_image(uv, truth.c_keypoints[:, 2] - truth.scale * skin_radii())
    wrong = _wrong_size(truth, 1.25)  # MediaPipe's size 25% too large
    assert abs(wrong.c_T_w[2, 3] - truth.c_T_w[2, 3]) > 0.05
    placed = place_with_depth(wrong, depth, uv, INTR)
    assert placed.used and placed.inliers >= 4  # a patch may hide behind a nearer one
    np.testing.assert_allclose(placed.fit.c_T_w, truth.c_T_w, atol=1e-6)
    assert placed.fit.scale == pytest.approx(truth.scale, rel=1e-6)
    np.testing.assert_allclose(placed.fit.articulation, wrong.articulation)


@pytest.mark.parametrize('seed', range(5))
def test_occluder_holes_and_flying_pixels_do_not_pull_it(seed):
    rng, uv, truth = _hand(seed)
    skin = truth.c_keypoints[:, 2] - truth.scale * skin_radii()
    occluded = rng.choice(21, 6, replace=False)  # 30% of the keypoints behind a nearer object
    observed = skin.copy()
    observed[occluded] -= rng.uniform(0.03, 0.08, size=6)
    depth = _depth_image(uv, observed)
    holes = rng.random(depth.shape) < 0.3  # random dropouts
    depth[holes] = 0.0
    flying = rng.random(depth.shape) < 0.05  # edge pixels between the hand and the background
    depth[flying & (depth > 0)] *= rng.uniform(1.05, 1.6, size=(flying & (depth > 0)).sum())
    placed = place_with_depth(_wrong_size(truth, 0.8), depth, uv, INTR)
    assert placed.used
    assert placed.inliers <= 21 - len(occluded)  # no occluded keypoint agrees
    assert np.linalg.norm(placed.fit.c_T_w[:3, 3] - truth.c_T_w[:3, 3]) < 1e-3


def test_no_depth_reading_keeps_the_rgb_fit():
    _, uv, fit = _hand(0)
    placed = place_with_depth(fit, np.zeros((INTR.height, INTR.width), np.float32), uv,
                              INTR)
    assert not placed.used and placed.fit is fit and '0 of 6' in placed.note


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
