"""Simulation displacement: a supported object stays, an unsupported one falls."""
import numpy as np
import trimesh

from ihoi_core.evaluation.simulation import FREE_FALL_MM, simulation_displacement_mm


def _box(extents, centre):
    box = trimesh.creation.box(extents=extents)
    return box.vertices + np.asarray(centre), box.faces


def test_an_object_resting_on_a_support_barely_moves():
    cube_v, cube_f = _box((0.04, 0.04, 0.04), (0.0, 0.0, 0.5))
    # A 'hand' slab under the cube: gravity is camera +y, so below means larger y.
    slab_v, slab_f = _box((0.2, 0.01, 0.2), (0.0, 0.0205 + 0.005, 0.5))
    assert simulation_displacement_mm(slab_v, slab_f, cube_v, cube_f) < 5.0


def test_an_unsupported_object_falls_freely():
    cube_v, cube_f = _box((0.04, 0.04, 0.04), (0.0, 0.0, 0.5))
    slab_v, slab_f = _box((0.2, 0.01, 0.2), (0.0, -0.2, 0.5))  # above it: no support
    moved = simulation_displacement_mm(slab_v, slab_f, cube_v, cube_f)
    assert 0.99 * FREE_FALL_MM < moved < 1.01 * FREE_FALL_MM
    assert 100.0 < FREE_FALL_MM < 110.0  # 35 steps of 1/240 s: 0.146 s


def test_the_end_pose_moves_the_object_by_the_displacement():
    from ihoi_core.evaluation.simulation import simulate_object
    cube_v, cube_f = _box((0.04, 0.04, 0.04), (0.0, 0.0, 0.5))
    slab_v, slab_f = _box((0.2, 0.01, 0.2), (0.0, -0.2, 0.5))  # no support: it falls along +y
    moved_mm, c_T_c = simulate_object(slab_v, slab_f, cube_v, cube_f)
    end_v = cube_v @ c_T_c[:3, :3].T + c_T_c[:3, 3]
    shift = (end_v.mean(0) - cube_v.mean(0)) * 1000.0
    np.testing.assert_allclose(shift, [0.0, moved_mm, 0.0], atol=0.5)
    assert moved_mm == simulation_displacement_mm(slab_v, slab_f, cube_v, cube_f)
