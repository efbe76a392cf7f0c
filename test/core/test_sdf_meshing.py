"""Coarse-to-fine marching cubes on analytic SDFs."""
import numpy as np
import pytest

from ihoi_core.sdf.meshing import (dense_grid, marching_cubes, mesh_sdf, sparse_grid,
                                   update_grid)

CENTRE = np.array([0.1, -0.05, 0.07])


def sphere(radius):
    return lambda p: (np.linalg.norm(p - CENTRE, axis=1) - radius).astype(np.float32)


@pytest.mark.parametrize('radius', [0.2, 0.45])
def test_sphere_radius_within_a_voxel(radius):
    mesh, status = mesh_sdf(sphere(radius), chunk_size=5000)
    assert status == 'ok'
    verts, faces = mesh
    voxel = 2.0 / 64
    r = np.linalg.norm(verts - CENTRE, axis=1)
    assert np.abs(r - radius).max() < voxel
    assert verts.dtype == np.float32 and faces.dtype == np.int32
    # Outward faces: the signed volume is positive and close to the sphere's.
    tri = verts[faces].astype(np.float64)
    volume = np.einsum('ij,ij->i', tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6
    assert volume == pytest.approx(4 / 3 * np.pi * radius ** 3, rel=0.03)


def test_coarse_to_fine_equals_dense_near_the_surface():
    fn = sphere(0.37)
    fine, queried = sparse_grid(fn, 4096, coarse_resolution=9, levels=3, band_factor=0.5)
    dense = dense_grid(fn, 65, 1 << 16)
    near = np.abs(dense) < 2 * (2.0 / 64)
    np.testing.assert_array_equal(fine[near], dense[near])
    assert queried < 0.15 * dense.size
    mesh_c2f = marching_cubes(fine)
    mesh_dense = marching_cubes(dense)
    np.testing.assert_allclose(np.sort(mesh_c2f[0], axis=0), np.sort(mesh_dense[0], axis=0),
                               atol=1e-6)
    assert len(mesh_c2f[1]) == len(mesh_dense[1])


def test_empty_level_sets_give_none_with_a_reason():
    mesh, status = mesh_sdf(lambda p: np.full(len(p), 0.5, np.float32), 4096)
    assert mesh is None and 'positive everywhere' in status
    mesh, status = mesh_sdf(lambda p: np.full(len(p), -0.5, np.float32), 4096)
    assert mesh is None and 'negative everywhere' in status


def test_non_finite_sdf_gives_none():
    def fn(p):
        out = sphere(0.3)(p)
        out[p[:, 0] > 0.9] = np.nan
        return out
    mesh, status = mesh_sdf(fn, 4096)
    assert mesh is None and 'non-finite' in status


def test_object_touching_the_box_is_closed():
    mesh, status = mesh_sdf(lambda p: (np.linalg.norm(p, axis=1) - 1.2).astype(np.float32), 4096)
    verts, faces = mesh
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), 1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2)  # every edge shared by two faces: watertight


def test_the_point_budget_caps_queries_and_keeps_the_surface():
    """A field that is 'near zero' everywhere would refine every cell; the cap keeps the cells
    nearest the zero level, so the sphere is still found."""
    def flat_sphere(p):
        return (0.05 * (np.linalg.norm(p - CENTRE, axis=1) - 0.3)).astype(np.float32)
    _, uncapped = sparse_grid(flat_sphere, 4096)
    grid, capped = sparse_grid(flat_sphere, 4096, max_points=20000)
    assert uncapped > 100000 and capped <= 20000
    verts, _ = marching_cubes(grid)
    assert np.abs(np.linalg.norm(verts - CENTRE, axis=1) - 0.3).max() < 2.0 / 16


def test_small_floating_pieces_are_dropped():
    from ihoi_core.sdf.meshing import keep_large_components
    big = lambda p: np.linalg.norm(p, axis=1) - 0.5  # noqa: E731
    speck = lambda p: np.linalg.norm(p - [0.8, 0.8, 0.8], axis=1) - 0.06  # noqa: E731
    mesh, status = mesh_sdf(lambda p: np.minimum(big(p), speck(p)).astype(np.float32), 4096)
    assert status == 'ok'
    verts, faces = mesh
    assert np.linalg.norm(verts, axis=1).max() < 0.6  # only the ball is left
    v2, f2 = keep_large_components(verts, faces)
    assert len(f2) == len(faces)  # idempotent


def test_update_grid_follows_a_surface_that_moved_a_little():
    before, _ = sparse_grid(sphere(0.37), 4096, 9, 3, 0.5)
    moved = sphere(0.39)  # the surface moves by 0.02, under a voxel (0.031)
    after, queried = update_grid(moved, before, chunk_size=4096)
    full, full_queried = sparse_grid(moved, 4096, 9, 3, 0.5)
    assert queried < 0.5 * full_queried
    verts, _ = marching_cubes(after)
    r = np.linalg.norm(verts - CENTRE, axis=1)
    assert np.abs(r - 0.39).max() < 2.0 / 64
    assert len(marching_cubes(after)[1]) == len(marching_cubes(full)[1])


def test_only_the_pieces_near_the_hand_are_kept():
    from ihoi_core.sdf.meshing import keep_components_near
    left = lambda p: np.linalg.norm(p - [-0.5, 0, 0], axis=1) - 0.3  # noqa: E731
    right = lambda p: np.linalg.norm(p - [0.5, 0, 0], axis=1) - 0.3  # noqa: E731
    verts, faces = marching_cubes(dense_grid(
        lambda p: np.minimum(left(p), right(p)).astype(np.float32), 33, 4096))
    hand = np.array([[0.85, 0.0, 0.0], [0.9, 0.1, 0.0]])  # 5 cm from the right ball
    near_verts, near_faces = keep_components_near(verts, faces, hand, max_gap=0.1)
    assert near_verts[:, 0].min() > 0.1 and 0 < len(near_faces) < len(faces)
    assert near_faces.max() == len(near_verts) - 1  # reindexed, nothing unused
    far_hand = hand + [1.0, 0, 0]  # no piece within max_gap: the nearest one is kept
    far_verts, _ = keep_components_near(verts, faces, far_hand, max_gap=0.1)
    np.testing.assert_array_equal(far_verts, near_verts)
    both_verts, both_faces = keep_components_near(verts, faces, hand, max_gap=2.0)
    assert len(both_faces) == len(faces)


@pytest.mark.parametrize('shape', [(17, 17, 17), (65, 65, 65), (4, 5, 6)])
def test_cube_dilation_equals_scipy_binary_dilation(shape):
    from scipy import ndimage

    from ihoi_core.sdf.meshing import _dilate_cube
    mask = np.random.default_rng(1).random(shape) < 0.02
    mask[0, 0, 0] = mask[-1, -1, -1] = True  # the borders too
    expected = ndimage.binary_dilation(mask, np.ones((3, 3, 3), bool))
    assert expected.sum() > mask.sum()
    np.testing.assert_array_equal(_dilate_cube(mask), expected)
