"""Fusing SDF grids: the medoid is the most typical frame, two noisy spheres average closer to
the sphere, a grasp change resets."""
import numpy as np
import pytest

from ihoi_core.fusion import METHODS, FusedObject, FusionConfig
from ihoi_core.sdf.meshing import grid_axis

RES = 33


def _sphere_grid(radius: float, centre=(0.0, 0.0, 0.0)) -> np.ndarray:
    axis = grid_axis(RES)
    points = np.stack(np.meshgrid(axis, axis, axis, indexing='ij'), -1)
    return (np.linalg.norm(points - np.asarray(centre), axis=-1) - radius).astype(np.float32)


def _surface_error(grid: np.ndarray, truth: np.ndarray) -> float:
    near = np.abs(truth) < 0.1
    return float(np.abs(grid[near] - truth[near]).mean())


def test_fusing_two_noisy_grids_is_closer_to_the_sphere_than_either():
    rng = np.random.default_rng(3)
    truth = _sphere_grid(0.5)
    noisy = [truth + rng.normal(0.0, 0.03, truth.shape).astype(np.float32) for _ in range(2)]
    fused = FusedObject(FusionConfig(truncation=1.0))
    for grid in noisy:
        out = fused.add(grid, np.zeros((15, 3)))
    errors = [_surface_error(g, truth) for g in noisy]
    assert _surface_error(out, truth) < 0.8 * min(errors)
    assert fused.frames == 2 and fused.resets == 0


@pytest.mark.parametrize('method', METHODS)
def test_a_large_articulation_change_resets(method):
    fused = FusedObject(FusionConfig(method=method, max_articulation_change_rad=0.25))
    fused.add(_sphere_grid(0.5), np.zeros((15, 3)))
    fused.add(_sphere_grid(0.5), np.full((15, 3), 0.05))  # 0.09 rad per joint: same grasp
    assert fused.frames == 2
    out = fused.add(_sphere_grid(0.3), np.full((15, 3), 0.3))  # 0.52 rad per joint
    assert fused.resets == 1 and fused.frames == 1
    assert np.allclose(out, np.clip(_sphere_grid(0.3), -0.1, 0.1))


@pytest.mark.parametrize('method', METHODS)
def test_an_object_moved_in_the_hand_resets_after_three_frames_in_a_row(method):
    fused = FusedObject(FusionConfig(method=method, min_occupancy_iou=0.3,
                                     min_low_overlap_frames=3))
    before = fused.add(_sphere_grid(0.3, (-0.5, 0.0, 0.0)), np.zeros((15, 3)))
    moved = _sphere_grid(0.3, (0.5, 0.0, 0.0))  # no overlap with the first
    for _ in range(2):  # left out as outliers: the fused grid stays
        assert np.array_equal(fused.add(moved, np.zeros((15, 3))), before)
    assert fused.resets == 0 and fused.left_out == 2
    out = fused.add(moved, np.zeros((15, 3)))
    assert fused.resets == 1 and fused.frames == 1
    assert np.allclose(out, np.clip(moved, -0.1, 0.1))


@pytest.mark.parametrize('method', METHODS)
def test_a_single_outlier_is_left_out_and_the_grasp_goes_on(method):
    fused = FusedObject(FusionConfig(method=method, min_occupancy_iou=0.3,
                                     min_low_overlap_frames=3))
    sphere = _sphere_grid(0.5)
    fused.add(sphere, np.zeros((15, 3)))
    fused.add(_sphere_grid(0.2, (0.7, 0.0, 0.0)), np.zeros((15, 3)))  # a flicker elsewhere
    out = fused.add(sphere, np.zeros((15, 3)))
    assert fused.resets == 0 and fused.left_out == 1 and fused.frames == 2
    assert np.allclose(out, np.clip(sphere, -0.1, 0.1))
    assert fused.low_overlap_frames == 0  # the count starts again


def test_the_weight_is_capped_so_old_frames_fade():
    fused = FusedObject(FusionConfig(max_weight=4.0, truncation=2.0, min_occupancy_iou=0.0))
    for _ in range(10):
        fused.add(_sphere_grid(0.5), np.zeros((15, 3)))
    out = fused.add(_sphere_grid(0.4), np.zeros((15, 3)))
    assert fused.weight == 4.0
    assert np.allclose(out, _sphere_grid(0.475), atol=1e-5)  # 3:1


def test_the_medoid_is_the_frame_that_overlaps_the_others_most():
    fused = FusedObject(FusionConfig(method='medoid', min_occupancy_iou=0.0))
    radii = [0.30, 0.45, 0.50, 0.55, 0.70]  # nested spheres: 0.50 overlaps the rest best
    for radius in radii:
        out = fused.add(_sphere_grid(radius), np.zeros((15, 3)))
    assert np.array_equal(out, np.clip(_sphere_grid(0.50), -0.1, 0.1))
    assert fused.frames == 5 and fused.resets == 0


def test_the_medoid_changes_the_revision_only_when_another_frame_is_chosen():
    fused = FusedObject(FusionConfig(method='medoid'))
    fused.add(_sphere_grid(0.5), np.zeros((15, 3)))
    revision = fused.revision
    fused.add(_sphere_grid(0.5), np.zeros((15, 3)))  # a tie: the first stays chosen
    assert fused.revision == revision


def test_the_oldest_candidate_leaves_the_medoid():
    fused = FusedObject(FusionConfig(method='medoid', medoid_frames=3, min_occupancy_iou=0.0))
    for radius in (0.5, 0.3, 0.3, 0.3):
        out = fused.add(_sphere_grid(radius), np.zeros((15, 3)))
    assert len(fused.candidates) == 3 and fused.overlaps.shape == (3, 3)
    assert np.array_equal(out, np.clip(_sphere_grid(0.3), -0.1, 0.1))


def test_an_unknown_method_is_refused():
    with pytest.raises(ValueError, match='medoid'):
        FusionConfig(method='median')
