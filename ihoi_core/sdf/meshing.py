"""Coarse-to-fine marching cubes of an SDF over the normalized box [-1, 1]^3.

A dense coarse grid is evaluated first; at each refinement the spacing halves and only the cells
whose corners come within `band_factor` cell diagonals of the zero level (or change sign) are
evaluated on the finer grid; the others take the trilinear upsampling of the coarser level. For a
true SDF a band of half a diagonal is exact: any surface point in a cell lies within half a
diagonal of one of its corners, whose |sdf| is then below the band. With 9 points per axis and
three refinements the result equals marching cubes on a dense 65^3 grid near the surface, at a
fraction of the queries. The grid is padded with one layer of 'outside' so meshes are always closed
(objects touching the box get a cap there).
"""
from __future__ import annotations

from typing import Callable

import numpy as np
import torch
import torch.nn.functional as F
from skimage import measure

SDFFunction = Callable[[np.ndarray], np.ndarray]  # (N, 3) float32 normalized -> (N,) SDF
Mesh = tuple[np.ndarray, np.ndarray]  # (V, 3) float32 vertices, (F, 3) int32 faces


def grid_axis(resolution: int) -> np.ndarray:
    """(resolution,) coordinates of the grid points along one axis of [-1, 1]."""
    return np.linspace(-1.0, 1.0, resolution, dtype=np.float32)


def _evaluate(sdf_fn: SDFFunction, points: np.ndarray, chunk_size: int) -> np.ndarray:
    out = np.empty(len(points), np.float32)
    for start in range(0, len(points), chunk_size):
        out[start:start + chunk_size] = sdf_fn(points[start:start + chunk_size])
    return out


def dense_grid(sdf_fn: SDFFunction, resolution: int, chunk_size: int) -> np.ndarray:
    """SDF on the full (resolution,)*3 grid over [-1, 1]^3, indexed [x, y, z]."""
    axis = grid_axis(resolution)
    points = np.stack(np.meshgrid(axis, axis, axis, indexing='ij'), -1).reshape(-1, 3)
    return _evaluate(sdf_fn, points, chunk_size).reshape((resolution,) * 3)


def _cell_scores(grid: np.ndarray) -> np.ndarray:
    """(r-1,)*3: each cell's smallest corner |sdf|, 0 where its corners change sign."""
    corners = [grid[i:grid.shape[0] - 1 + i, j:grid.shape[1] - 1 + j, k:grid.shape[2] - 1 + k]
               for i in (0, 1) for j in (0, 1) for k in (0, 1)]
    stack = np.stack(corners)
    crossing = (stack.min(0) < 0) & (stack.max(0) > 0)
    return np.where(crossing, 0.0, np.abs(stack).min(0))


def _active_cells(grid: np.ndarray, band: float, max_cells: int | None) -> np.ndarray:
    """(r-1,)*3 bool: cells with a sign change or a corner within band of the zero level; at most
    max_cells of them, those nearest the zero level first."""
    scores = _cell_scores(grid)
    active = scores <= band
    if max_cells is not None and active.sum() > max_cells:
        flat = scores.ravel()
        keep = np.argpartition(flat, max_cells)[:max_cells] if max_cells > 0 else []
        active = np.zeros(flat.shape, bool)
        active[keep] = True
        active = active.reshape(scores.shape) & (scores <= band)
    return active


def _dilate_cube(mask: np.ndarray) -> np.ndarray:
    """Binary dilation of a 3D mask by the 3x3x3 cube (zero outside): as
    ndimage.binary_dilation with that structure, one axis at a time."""
    for axis in range(3):
        out = mask.copy()
        lo, hi = [slice(None)] * 3, [slice(None)] * 3
        lo[axis], hi[axis] = slice(0, -1), slice(1, None)
        out[tuple(lo)] |= mask[tuple(hi)]
        out[tuple(hi)] |= mask[tuple(lo)]
        mask = out
    return mask


def _upsample(grid: np.ndarray) -> np.ndarray:
    """Trilinear upsampling of an (r,)*3 grid to (2r - 1,)*3 (coarse points stay exact)."""
    r = grid.shape[0]
    t = torch.from_numpy(np.ascontiguousarray(grid))[None, None]
    return F.interpolate(t, size=(2 * r - 1,) * 3, mode='trilinear',
                         align_corners=True)[0, 0].numpy()


def sparse_grid(sdf_fn: SDFFunction, chunk_size: int, coarse_resolution: int = 9,
                levels: int = 3, band_factor: float = 0.5,
                max_points: int | None = None) -> tuple[np.ndarray, int]:
    """SDF on the fine grid of (coarse_resolution - 1) 2^levels + 1 points per axis, evaluated
    only near the zero level. Returns the grid and the number of points queried.

    max_points caps the queries (the latency) when the field is far from a distance function
    (e.g. an undertrained model): each level then refines only the cells nearest the zero level
    that the remaining budget allows (a cell adds at most 19 points).
    """
    grid = dense_grid(sdf_fn, coarse_resolution, chunk_size)
    queried = grid.size
    for _ in range(levels):
        res = grid.shape[0]
        band = band_factor * np.sqrt(3.0) * 2.0 / (res - 1)
        max_cells = None if max_points is None else max(max_points - queried, 0) // 19
        active = _active_cells(grid, band, max_cells)
        fine = _upsample(grid)
        known = np.zeros(fine.shape, bool)
        known[::2, ::2, ::2] = True
        centres = np.zeros(fine.shape, bool)  # fine point at the centre of each active cell
        centres[1::2, 1::2, 1::2] = active
        need = _dilate_cube(centres) & ~known
        ids = np.argwhere(need)
        if len(ids):
            axis = grid_axis(fine.shape[0])
            fine[need] = _evaluate(sdf_fn, axis[ids], chunk_size)
            queried += len(ids)
        grid = fine
    return grid, queried


def surface_points(grid: np.ndarray) -> np.ndarray:
    """Bool mask of the grid points at either end of an edge whose sign changes: the points
    marching cubes places the surface between."""
    negative = grid < 0
    mask = np.zeros(grid.shape, bool)
    for axis in range(3):
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis], hi[axis] = slice(0, -1), slice(1, None)
        change = negative[tuple(lo)] != negative[tuple(hi)]
        mask[tuple(lo)] |= change
        mask[tuple(hi)] |= change
    return mask


def update_grid(sdf_fn: SDFFunction, grid: np.ndarray, chunk_size: int
                ) -> tuple[np.ndarray | None, int]:
    """A grid from sparse_grid re-evaluated with a new sdf_fn at its surface_points only; the
    other values stay. For a field that changed a little (the same image and a refined hand)
    this moves the surface by up to about a cell, at a fraction of sparse_grid's queries.
    Returns the new grid, or None when the new values no longer straddle the zero level (the
    surface moved further than that: use sparse_grid), and the number of points queried."""
    near = surface_points(grid)
    ids = np.argwhere(near)
    values = _evaluate(sdf_fn, grid_axis(grid.shape[0])[ids], chunk_size)
    if not ((values < 0).any() and (values > 0).any()):
        return None, len(ids)
    out = grid.copy()
    out[near] = values
    return out, len(ids)


def marching_cubes(grid: np.ndarray) -> Mesh | None:
    """Zero level set of an (r,)*3 grid over [-1, 1]^3 -> closed mesh in the normalized frame,
    outward (counter-clockwise) faces, or None if the grid has no negative value."""
    negative = grid < 0
    if not negative.any():
        return None
    spacing = 2.0 / (grid.shape[0] - 1)
    pad_value = max(float(np.abs(grid).max()), spacing)
    # Only the box around the negative points (plus one point, where their edges end) can hold
    # the surface: marching cubes over that box alone gives the same triangles, in the same
    # order, at a fraction of the cells.
    box = _box_around(negative)
    padded = np.pad(grid[box], 1, constant_values=pad_value)
    verts, faces, _, _ = measure.marching_cubes(padded, 0.0, spacing=(spacing,) * 3)
    verts = verts + (np.array([b.start for b in box]) - 1) * spacing - 1.0
    return verts.astype(np.float32), faces.astype(np.int32)


def _box_around(mask: np.ndarray) -> tuple[slice, slice, slice]:
    """The smallest box holding every True point of a 3D mask, grown by one point per side
    (clipped to the grid)."""
    box = []
    for axis in range(3):
        ids = np.flatnonzero(mask.any(axis=tuple(a for a in range(3) if a != axis)))
        box.append(slice(max(int(ids[0]) - 1, 0), min(int(ids[-1]) + 2, mask.shape[axis])))
    return tuple(box)


def mesh_sdf(sdf_fn: SDFFunction, chunk_size: int, coarse_resolution: int = 9, levels: int = 3,
             band_factor: float = 0.5, max_points: int | None = None) -> tuple[Mesh | None, str]:
    """Coarse-to-fine mesh of the zero level set in the normalized box.

    Returns ((verts (V, 3) float32, faces (F, 3) int32), 'ok') in the normalized frame, or
    (None, reason) when there is no surface or the SDF is not finite.
    """
    grid, _ = sparse_grid(sdf_fn, chunk_size, coarse_resolution, levels, band_factor, max_points)
    return mesh_from_grid(grid)


def mesh_from_grid(grid: np.ndarray) -> tuple[Mesh | None, str]:
    """The mesh of a grid from sparse_grid, or None and the reason (see mesh_sdf)."""
    if not np.isfinite(grid).all():
        return None, 'the predicted SDF has non-finite values'
    if not (grid < 0).any():
        return None, 'empty level set: the predicted SDF is positive everywhere in the box'
    if not (grid > 0).any():
        return None, 'empty level set: the predicted SDF is negative everywhere in the box'
    mesh = marching_cubes(grid)
    if mesh is None or len(mesh[1]) == 0:
        return None, 'empty level set: marching cubes found no surface'
    return keep_large_components(*mesh), 'ok'


def _face_components(n_verts: int, faces: np.ndarray) -> np.ndarray:
    """(F,) connected-component label of each face (faces sharing a vertex are connected)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]]])  # two edges join a triangle
    graph = coo_matrix((np.ones(len(edges), np.int8), (edges[:, 0], edges[:, 1])),
                       shape=(n_verts, n_verts))
    _, labels = connected_components(graph, directed=False)
    return labels[faces[:, 0]]


def keep_faces(verts: np.ndarray, faces: np.ndarray, keep: np.ndarray) -> Mesh:
    """The mesh of the faces where `keep` (F,) is True, without the vertices left unused."""
    used = np.zeros(len(verts), bool)
    used[faces[keep].ravel()] = True
    remap = np.cumsum(used) - 1  # new index of each kept vertex, in the old order
    return verts[used], remap[faces[keep]].astype(np.int32)


def keep_large_components(verts: np.ndarray, faces: np.ndarray,
                          min_fraction: float = 0.1) -> Mesh:
    """Drop the small floating pieces: keep the connected components with at least
    min_fraction of the largest one's faces (coarse-to-fine leaves specks where a coarse level
    was interpolated)."""
    face_labels = _face_components(len(verts), faces)
    sizes = np.bincount(face_labels)
    return keep_faces(verts, faces, sizes[face_labels] >= min_fraction * sizes.max())


def keep_components_near(verts: np.ndarray, faces: np.ndarray, points: np.ndarray,
                         max_gap: float) -> Mesh:
    """Keep the connected components that come within max_gap of any of `points` (the nearest
    component when none does). verts and points in the same frame and unit."""
    from scipy.spatial import cKDTree
    face_labels = _face_components(len(verts), faces)
    if face_labels.max() == 0:
        return verts, faces
    gap, _ = cKDTree(points).query(verts)  # (V,) distance of each vertex to the points
    face_gap = gap[faces].min(1)
    component_gap = np.full(face_labels.max() + 1, np.inf)
    np.minimum.at(component_gap, face_labels, face_gap)
    near = component_gap <= max(max_gap, component_gap.min())
    return keep_faces(verts, faces, near[face_labels])
