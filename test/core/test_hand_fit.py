"""Round trip: plausible articulation -> keypoints -> fit -> compare with the truth."""
import numpy as np
import pytest

from ihoi_core.geometry import axis_angle_to_matrix_np
from ihoi_core.hand_fit import MIRROR_CAMERA, fit_hand
from ihoi_core.hand_model import forward_kinematics_np, sample_articulation
from ihoi_core.types import CameraIntrinsics

INTR = CameraIntrinsics.default_for(640, 480)


def _project(c_points):
    return np.stack([INTR.fx * c_points[:, 0] / c_points[:, 2] + INTR.cx,
                     INTR.fy * c_points[:, 1] / c_points[:, 2] + INTR.cy], 1)


def _random_hands(seed, n):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        art = sample_articulation(rng, 1)[0]
        art[:, 0] = 0.0  # twist about the bone is invisible in keypoints
        scale = rng.uniform(0.85, 1.15)
        c_R_w = axis_angle_to_matrix_np(rng.normal(size=3))
        c_t_w = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.4, 0.8)])
        _, w_kp = forward_kinematics_np(art, scale)
        yield rng, art, scale, w_kp @ c_R_w.T + c_t_w


def test_exact_keypoints_round_trip():
    art_err, kp_err, reproj = [], [], []
    for _, art, scale, c_kp in _random_hands(0, 100):
        fit = fit_hand(_project(c_kp), c_kp - c_kp.mean(0), 'right', INTR)
        art_err.append(np.degrees(np.abs(fit.articulation - art)).mean())
        kp_err.append(np.linalg.norm(fit.c_keypoints - c_kp, axis=1).mean())
        reproj.append(fit.reprojection_error_px)
        assert fit.scale == pytest.approx(scale, rel=1e-6)
    # Analytic IK recovers twist-free articulations up to the clipping at the joint limits;
    # measured 0.29 deg, 0.94 mm (the depth of a 60 cm hand), 0.32 px.
    assert np.mean(art_err) < 1.0
    assert np.mean(kp_err) < 0.002
    assert np.mean(reproj) < 1.0


def test_noisy_keypoints_stay_bounded():
    # MediaPipe-like noise: ~4 px on the image keypoints, ~5 mm on the metric keypoints.
    lateral_err, depth_err, art_err = [], [], []
    for rng, art, _, c_kp in _random_hands(1, 100):
        uv = _project(c_kp) + rng.normal(0.0, 4.0, size=(21, 2))
        world = c_kp - c_kp.mean(0) + rng.normal(0.0, 0.005, size=(21, 3))
        fit = fit_hand(uv, world, 'right', INTR)
        err = np.abs(fit.c_keypoints - c_kp).mean(0)
        lateral_err.append(err[:2].mean())
        depth_err.append(err[2])
        art_err.append(np.degrees(np.abs(fit.articulation - art)).mean())
    # Measured: 4.6 mm lateral (4 px at f=640, 60 cm is 3.8 mm), 21 mm in depth, 5.9 deg.
    # Depth follows the hand's size, which 5 mm noise on 8 cm palm spans knows to ~5%.
    assert np.median(lateral_err) < 0.008
    assert np.median(depth_err) < 0.035
    assert np.median(art_err) < 8.0


def test_left_hand_is_the_mirror_of_the_right():
    for _, art, _, c_kp in _random_hands(2, 10):
        c_left = c_kp @ MIRROR_CAMERA  # the same hand seen in a mirror is a left hand
        uv_left = _project(c_left)
        fit_r = fit_hand(_project(c_kp), c_kp - c_kp.mean(0), 'right', INTR)
        fit_l = fit_hand(uv_left, c_left - c_left.mean(0), 'left', INTR)
        np.testing.assert_allclose(fit_l.articulation, fit_r.articulation, atol=1e-6)
        np.testing.assert_allclose(fit_l.c_keypoints, c_left, atol=0.005)
        rot = fit_l.c_T_w[:3, :3]
        assert np.linalg.det(rot) == pytest.approx(1.0)


def test_a_known_hand_length_fixes_the_size_and_the_depth_follows():
    from ihoi_core.hand_fit import HandFitConfig
    from ihoi_core.hand_model import HAND_LENGTH_M
    from ihoi_core.sdf.hand_view import Pose
    from ihoi_core.evaluation.evaluate import with_known_size
    for _, art, scale, c_kp in _random_hands(2, 20):
        uv = _project(c_kp)
        wrong = (c_kp - c_kp.mean(0)) * 1.2  # MediaPipe's metric keypoints, 20% too large
        guessed = fit_hand(uv, wrong, 'right', INTR)
        assert guessed.scale == pytest.approx(1.2 * scale, rel=1e-6)
        assert guessed.c_T_w[2, 3] > 1.15 * c_kp[0, 2]  # a larger hand, further away
        config = HandFitConfig(hand_length_m=scale * HAND_LENGTH_M)
        known = fit_hand(uv, wrong, 'right', INTR, config)
        assert known.scale == pytest.approx(scale, rel=1e-9)
        error_m = lambda fit: np.linalg.norm(fit.c_keypoints - c_kp, axis=1).mean()  # noqa: E731
        assert error_m(guessed) > 0.05 and error_m(known) < 0.003  # the depth is right again
        # ihoi eval's 'mediapipe_known_size' condition makes the same fit from the guessed one.
        redone = with_known_size(Pose(guessed.articulation, guessed.scale, guessed.c_T_w), scale)
        np.testing.assert_allclose(redone.c_T_w, known.c_T_w, atol=1e-4)
        np.testing.assert_allclose(redone.articulation, known.articulation, atol=1e-9)
