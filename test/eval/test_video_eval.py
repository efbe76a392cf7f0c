"""The video evaluation's measures on signals with known answers."""
from types import SimpleNamespace

import numpy as np
import pytest

from ihoi_core.evaluation.video import lag_frames, match_truth, second_difference_rms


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
