"""One Euro filters: constant signals pass exactly, noise shrinks, a step follows the lag its
parameters imply, and the SO(3) filter stays a rotation."""
import numpy as np
import pytest

from ihoi_core.geometry import axis_angle_to_matrix_np, matrix_to_axis_angle_np
from ihoi_core.smoothing import (HandSmoother, OneEuroFilter, RotationFilter, SmoothingConfig,
                                 smoothing_factor)

DT = 1.0 / 30.0


def test_a_constant_signal_passes_exactly():
    f = OneEuroFilter(1.0, 0.5)
    x = np.full((15, 3), 0.37)
    for _ in range(20):
        assert np.array_equal(f(x, DT), x)


def test_noise_is_reduced():
    rng = np.random.default_rng(1)
    f = OneEuroFilter(1.0, 0.0)
    noisy = 0.5 + rng.normal(0.0, 0.05, (300, 4))
    out = np.stack([f(x, DT) for x in noisy])
    assert out[30:].std() < 0.4 * noisy[30:].std()


def test_a_step_is_followed_with_the_lag_the_parameters_imply():
    f = OneEuroFilter(2.0, 0.0)  # beta 0: a plain exponential filter
    alpha = smoothing_factor(DT, 2.0)
    f(np.zeros(1), DT)
    out = np.array([f(np.ones(1), DT)[0] for _ in range(10)])
    assert np.allclose(out, 1.0 - (1.0 - alpha) ** np.arange(1, 11))


def test_speed_raises_the_cutoff():
    slow, fast = OneEuroFilter(1.0, 0.0), OneEuroFilter(1.0, 2.0)
    ramp = [np.array([0.1 * k]) for k in range(30)]  # 3 rad/s
    lag_slow = ramp[-1][0] - [slow(x, DT) for x in ramp][-1][0]
    lag_fast = ramp[-1][0] - [fast(x, DT) for x in ramp][-1][0]
    assert lag_fast < 0.5 * lag_slow


def test_rotation_filter_stays_a_rotation_and_converges():
    rng = np.random.default_rng(2)
    f = RotationFilter(1.0, 0.5)
    target = axis_angle_to_matrix_np(np.array([0.3, -1.2, 2.0]))
    raw_errors, errors = [], []
    for _ in range(200):
        noise = rng.normal(0.0, 0.05, 3)
        rot = f(target @ axis_angle_to_matrix_np(noise), DT)
        assert np.allclose(rot @ rot.T, np.eye(3), atol=1e-9)
        assert np.linalg.det(rot) == pytest.approx(1.0)
        raw_errors.append(np.linalg.norm(noise))
        errors.append(np.linalg.norm(matrix_to_axis_angle_np(target.T @ rot)))
    assert np.mean(errors[50:]) < 0.5 * np.mean(raw_errors[50:])


def test_rotation_step_follows_the_exponential_filter():
    f = RotationFilter(2.0, 0.0)
    alpha = smoothing_factor(DT, 2.0)
    f(np.eye(3), DT)
    target = axis_angle_to_matrix_np(np.array([0.0, 0.0, 1.0]))
    rot = f(target, DT)
    assert matrix_to_axis_angle_np(rot)[2] == pytest.approx(alpha)


def test_hand_smoother_filters_each_part():
    s = HandSmoother(SmoothingConfig(min_cutoff_hz=1.0, beta=0.0))
    c_T_w = np.eye(4)
    s(np.zeros((15, 3)), 1.0, c_T_w, DT)
    c_T_w2 = np.eye(4)
    c_T_w2[:3, 3] = [0.1, 0.0, 0.0]
    art, scale, out_T = s(np.ones((15, 3)), 1.2, c_T_w2, DT)
    alpha = smoothing_factor(DT, 1.0)
    assert np.allclose(art, alpha) and scale == pytest.approx(1.0 + 0.2 * alpha)
    assert out_T[0, 3] == pytest.approx(0.1 * alpha) and np.allclose(out_T[:3, :3], np.eye(3))
