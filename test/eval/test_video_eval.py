"""The video evaluation's measures on signals with known answers."""
from types import SimpleNamespace

import numpy as np
import pytest

from ihoi_core.evaluation.video import (bias_figures, lag_frames, match_truth,
                                        second_difference_rms)
from ihoi_core.frames import NORM_CENTER_W, NORM_HALF_SIZE_M
from ihoi_core.sdf.meshing import grid_axis


def test_lag_of_a_delayed_signal_is_its_delay():
    t = np.arange(80, dtype=float)
    truth = np.stack([np.sin(t / 6.0), np.cos(t / 9.0)], 1)
    late = np.stack([np.sin((t - 2.5) / 6.0), np.cos((t - 2.5) / 9.0)], 1) + 0.3  # offset too
    runs = [slice(0, 80)]
    assert lag_frames(late, truth, runs) == pytest.approx(2.5, abs=0.05)
    assert lag_frames(truth, truth, runs) == pytest.approx(0.0, abs=1e-9)
    assert np.isnan(lag_frames(truth, truth, [slice(0, 10)]))  # too short to shift


def test_second_difference_rms_of_a_ramp_is_zero_and_of_alternation_is_two():
    ramp = np.arange(10, dtype=float)[:, None]
    assert second_difference_rms(ramp, [slice(0, 10)]) == pytest.approx(0.0)
    alternating = np.array([0.0, 1.0] * 5)[:, None]
    assert second_difference_rms(alternating, [slice(0, 10)]) == pytest.approx(2.0)
    assert np.isnan(second_difference_rms(ramp, [slice(0, 2)]))


def test_truth_is_matched_one_to_one():
    base = np.random.default_rng(0).uniform(0, 80, (21, 2))
    fits = [SimpleNamespace(keypoints_2d=base + [3.0, 0.0])]
    # Two true hands near the one fit: only the closer gets it.
    assert match_truth([base + [10.0, 0.0], base], fits) == [None, 0]
    assert match_truth([base + [200.0, 0.0]], fits) == [None]
    assert match_truth([base], []) == [None]


def _sphere_grid(radius_n: float, offset_n: float = 0.0) -> np.ndarray:
    """A sphere's SDF on the 65-point grid, normalized units, centred in the box, every value
    raised by offset_n (a prediction that is off by that much everywhere)."""
    axis = grid_axis(65)
    points = np.stack(np.meshgrid(axis, axis, axis, indexing='ij'), -1)
    return (np.linalg.norm(points, axis=-1) - radius_n + offset_n).astype(np.float32)


def test_bias_figures_split_a_shared_offset_from_the_frame_to_frame_part():
    rng = np.random.default_rng(1)
    radius_n, frames = 0.5, 12
    directions = rng.normal(size=(3000, 3))
    o_surface = directions / np.linalg.norm(directions, axis=1, keepdims=True) * (
        radius_n * NORM_HALF_SIZE_M)
    w_T_o = np.tile(np.eye(4), (frames, 1, 1))
    w_T_o[:, :3, 3] = NORM_CENTER_W  # the object at the box centre, every frame
    sequence = SimpleNamespace(o_surface=o_surface, w_T_o=w_T_o)
    bias_m, deviation_m = 0.004, 0.002
    offsets_m = bias_m + deviation_m * rng.choice([-1.0, 1.0], frames)
    grids = [(k, (_sphere_grid(radius_n, offsets_m[k] / NORM_HALF_SIZE_M), False))
             for k in range(frames)]
    out = bias_figures(sequence, grids)
    assert out['sdf_bias_rms_mm'] == pytest.approx(1000 * offsets_m.mean(), abs=0.1)
    assert out['sdf_deviation_rms_mm'] == pytest.approx(1000 * offsets_m.std(), abs=0.1)
    assert out['within_5mm_mean_field'] == pytest.approx(1.0)  # the mean is 4 mm off
    assert out['within_5mm_per_frame'] == pytest.approx(np.mean(np.abs(offsets_m) < 0.005),
                                                        abs=0.01)
    assert 0.0 < out['f5_mean_field'] <= 1.0
