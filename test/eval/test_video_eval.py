"""The video evaluation's measures on signals with known answers."""
from types import SimpleNamespace

import numpy as np
import pytest

from ihoi_core.evaluation.video import (_Frame, bias_figures, frames_off_id, lag_frames,
                                        match_truth, oracle_fusion_f5, run_sequence,
                                        second_difference_rms)
from ihoi_core.types import CameraIntrinsics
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


def test_frames_off_id_tell_a_one_frame_mix_up_from_a_hand_carried_under_another_id():
    assert frames_off_id([0] * 10 + [1] + [0] * 10) == 1  # 2 switches, 1 frame
    assert frames_off_id([1] * 3 + [0] * 7 + [2] * 8) == 10  # 2 switches, 10 frames
    assert frames_off_id([4, 4, 5, 5]) == 2 and frames_off_id([]) == 0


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


def _centred_sphere(rng: np.random.Generator, radius_n: float, frames: int
                    ) -> tuple[np.ndarray, np.ndarray]:
    """(3000, 3) surface points of a sphere (object frame, metres) and its w_T_o (frames, 4, 4):
    at the box centre in every frame."""
    directions = rng.normal(size=(3000, 3))
    o_surface = directions / np.linalg.norm(directions, axis=1, keepdims=True) * (
        radius_n * NORM_HALF_SIZE_M)
    w_T_o = np.tile(np.eye(4), (frames, 1, 1))
    w_T_o[:, :3, 3] = NORM_CENTER_W
    return o_surface, w_T_o


def test_bias_figures_split_a_shared_offset_from_the_frame_to_frame_part():
    rng = np.random.default_rng(1)
    radius_n, frames = 0.5, 12
    o_surface, w_T_o = _centred_sphere(rng, radius_n, frames)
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


def test_the_medoid_field_is_a_typical_frame_not_an_outlier():
    rng = np.random.default_rng(2)
    radius_n, frames = 0.5, 5
    o_surface, w_T_o = _centred_sphere(rng, radius_n, frames)
    sequence = SimpleNamespace(o_surface=o_surface, w_T_o=w_T_o)
    offsets_n = [0.0, 0.0, 0.0, 0.3, 0.3]  # the last two spheres are far too small
    grids = [(k, (_sphere_grid(radius_n, offset), False)) for k, offset in enumerate(offsets_n)]
    out = bias_figures(sequence, grids)
    assert out['f5_medoid_field'] == pytest.approx(1.0, abs=0.01)
    assert out['f5_mean_field'] < 0.9  # the average is pulled inwards by the outliers


class _DepthProbe:
    """A stand-in VideoPipeline whose pipeline finds no hand and keeps the depth it is given."""

    def __init__(self):
        self.depths, self.recorder = [], None
        self.pipeline = self._pipeline

    def _pipeline(self, image, intrinsics, depth=None):
        self.depths.append(depth)
        return SimpleNamespace(hands=[], objects=[])

    def update(self, result, stamp_s, grids):
        pass


def test_run_sequence_feeds_each_frame_sensor_depth_and_refuses_a_sequence_without():
    clean = np.zeros((3, 32, 32), np.float32)
    clean[:, 8:24, 8:24] = 0.5
    truth = SimpleNamespace(keypoints_2d=np.zeros((3, 21, 2)))
    sequence = SimpleNamespace(images=np.zeros((3, 32, 32, 3), np.uint8), depth=clean,
                               intrinsics=None, hands=[truth], fps=30.0,
                               grasped=np.zeros(3, bool))
    probe = _DepthProbe()
    run_sequence(sequence, probe, np.random.default_rng(0), depth=True)
    assert len(probe.depths) == 3
    for depth in probe.depths:
        assert depth.shape == (32, 32) and (depth[0] == 0).all()  # background: no reading
        inside = depth[12:20, 12:20]
        assert np.abs(inside[inside > 0] - 0.5).max() < 0.01 and (inside > 0).mean() > 0.5
    assert not np.array_equal(probe.depths[0], probe.depths[1])  # fresh noise per frame
    run_sequence(sequence, probe, np.random.default_rng(0), depth=False)
    assert probe.depths[-1] is None
    sequence.depth = None
    with pytest.raises(ValueError, match='no depth'):
        run_sequence(sequence, probe, np.random.default_rng(0), depth=True)


def test_oracle_fusion_of_exact_grids_recovers_the_object_and_weights_what_depth_saw():
    radius_n, frames = 0.25, 3
    o_surface, w_T_o = _centred_sphere(np.random.default_rng(2), radius_n, frames)
    c_T_w = np.tile(np.eye(4), (frames, 1, 1))
    c_T_w[:, :3, 3] = [-0.07, 0.0, 0.5]
    intrinsics = CameraIntrinsics(300.0, 300.0, 64.0, 64.0, 128, 128)
    sequence = SimpleNamespace(o_surface=o_surface, w_T_o=w_T_o, intrinsics=intrinsics,
                               hands=[SimpleNamespace(c_T_w=c_T_w)])

    def frame(offset_n, depth=None):
        return _Frame(None, c_T_w[0], None, c_T_w[0], 0, None, None,
                      (_sphere_grid(radius_n, offset_n), False), depth)
    exact = oracle_fusion_f5(sequence, [(k, frame(0.0)) for k in range(frames)])
    assert exact > 0.95
    shrunk = [(0, frame(0.1)), (1, frame(0.1)), (2, frame(0.0))]  # two grids 12 mm too small
    assert oracle_fusion_f5(sequence, shrunk) < 0.5
    # depth everywhere in front of the sphere's centre: the exact frame's grid points weigh 10x
    seen = np.full((128, 128), 0.5 + NORM_CENTER_W[2], np.float32)
    weighted = [(0, frame(0.1)), (1, frame(0.1)), (2, frame(0.0, seen))]
    assert oracle_fusion_f5(sequence, weighted) > oracle_fusion_f5(sequence, shrunk) + 0.2


def test_an_older_shape_moved_with_the_hand_scores_as_its_own_frame_when_the_object_is_steady():
    from ihoi_core.evaluation.metrics import point_metrics
    from ihoi_core.evaluation.video import aged_f5_ratio
    from ihoi_core.geometry import transform_points
    rng = np.random.default_rng(3)
    o_surface, _ = _centred_sphere(rng, 0.5, 8)
    w_truth = o_surface + NORM_CENTER_W
    c_T_w = np.tile(np.eye(4), (8, 1, 1))
    c_T_w[:, :3, 3] = np.stack([np.linspace(0.0, 0.1, 8), np.zeros(8), np.full(8, 0.5)], 1)
    c_truths = {k: transform_points(c_T_w[k], w_truth) for k in range(8)}

    def frames_of(w_points):
        return [_Frame(np.zeros(45), c_T_w[k], np.zeros(45), c_T_w[k], 0, w_points[k],
                       w_points[k]) for k in range(8)]

    def own_f5(frames):
        return {k: point_metrics(transform_points(c_T_w[k], f.mesh), c_truths[k])['f5']
                for k, f in enumerate(frames)}
    exact = frames_of([w_truth] * 8)
    assert aged_f5_ratio(exact, c_truths, own_f5(exact), 2) == pytest.approx(1.0)
    # The first two frames' shapes were twice the size: aged by 4, frames 4-5 show them.
    grown = frames_of([2.0 * o_surface + NORM_CENTER_W] * 2 + [w_truth] * 6)
    assert aged_f5_ratio(grown, c_truths, own_f5(grown), 4) == pytest.approx(0.5)  # 2 of 4: 0
    assert np.isnan(aged_f5_ratio(exact, c_truths, own_f5(exact), 8))  # no frame that old
