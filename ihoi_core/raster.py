"""Triangle rasterization in numpy for the overlay and the depth placement.

All faces at once: each face is cut into one run of pixels per pixel row (scanlines), and
each pixel keeps the face latest in a given order (the painter's algorithm, far to near).
"""
from __future__ import annotations

import numpy as np

from ihoi_core.types import CameraIntrinsics

MAX_PIXELS = 1 << 22  # pixels expanded at once; a raster with more runs them in chunks


def pixel_span(coords: list[np.ndarray], size: int) -> tuple[np.ndarray, np.ndarray]:
    """(F,) first and last pixel along one axis whose centre can lie in each face (its three
    corners' coordinates, pixel i covering [i, i + 1)), clipped to [0, size) (last < first
    where none can)."""
    low = np.minimum(np.minimum(coords[0], coords[1]), coords[2])
    high = np.maximum(np.maximum(coords[0], coords[1]), coords[2])
    return (np.maximum(np.ceil(low - 0.5), 0.0),
            np.minimum(np.floor(high - 0.5), size - 1.0))


def far_to_near(depth: np.ndarray) -> np.ndarray:
    """(F,) face indices by decreasing depth: the painter's order. The depths are quantized to
    16 bits for numpy's linear-time (radix) sort."""
    if not len(depth):
        return np.zeros(0, np.int64)
    span = max(float(depth.max() - depth.min()), 1e-9)
    nearness = ((depth.max() - depth) * (65535 / span)).astype(np.uint16)
    return np.argsort(nearness, kind='stable')


def rasterize(u: list[np.ndarray], v: list[np.ndarray], order: np.ndarray, height: int,
              width: int) -> tuple[np.ndarray, int, int]:
    """The index of the face drawn at each pixel of a height x width image, -1 where none: of
    the faces whose area holds the pixel's centre, the one latest in `order`. Returns it over
    the box around the drawn pixels: (h, w) int32 ids, and the box's top row and left column
    in the image.

    u, v: [(F,)] * 3 pixel coordinates of the faces' corners (pixel i covers [i, i + 1));
    order: face indices, far to near (faces left out are not drawn).
    """
    nothing = np.full((0, 0), -1, np.int32), 0, 0
    u = [c[order] - 0.5 for c in u]  # pixel centres at whole coordinates
    v = [c[order] - 0.5 for c in v]
    x0, x1 = pixel_span([c + 0.5 for c in u], width)
    y0, y1 = pixel_span([c + 0.5 for c in v], height)
    twice_area = (u[1] - u[0]) * (v[2] - v[0]) - (v[1] - v[0]) * (u[2] - u[0])
    rows = np.where((np.abs(twice_area) > 1e-12) & (x1 >= x0), np.maximum(y1 - y0 + 1, 0), 0)
    rows = rows.astype(np.int64)
    if not rows.any():
        return nothing
    # Inside the face the edge function of each edge (a, b), (v_a - v_b) x + (u_b - u_a) y +
    # u_a v_b - u_b v_a, has the sign of the area: on row y that bounds x from below or above
    # as its x coefficient is positive or negative. A horizontal edge gets a tiny coefficient:
    # its bound then lies beyond the face's box on the rows it allows, inside on the others.
    orientation = np.sign(twice_area)
    row_face = np.repeat(np.arange(len(rows)), rows)
    y = y0[row_face] + (np.arange(len(row_face)) - np.repeat(np.cumsum(rows) - rows, rows))
    left, right = x0[row_face], x1[row_face]
    for a, b in ((1, 2), (2, 0), (0, 1)):
        coeff_x = (v[a] - v[b]) * orientation
        coeff_x = np.where(np.abs(coeff_x) < 1e-12, 1e-12, coeff_x)
        slope = (u[a] - u[b]) * orientation / coeff_x
        offset = (u[b] * v[a] - u[a] * v[b]) * orientation / coeff_x
        bound = slope[row_face] * y + offset[row_face]
        is_lower = (coeff_x > 0)[row_face]
        left = np.where(is_lower, np.maximum(left, np.ceil(bound)), left)
        right = np.where(is_lower, right, np.minimum(right, np.floor(bound)))
    runs = np.maximum(right - left + 1, 0).astype(np.int64)
    drawn = np.flatnonzero(runs)
    if not len(drawn):
        return nothing
    runs, row_face, y, left = runs[drawn], row_face[drawn], y[drawn], left[drawn]
    # Work in the box around all runs: small buffers, small indices.
    ox, oy = int(left.min()), int(y.min())
    box = (int(y.max()) - oy + 1, int((left + runs).max()) - ox)  # rows, columns
    first = (y.astype(np.int64) - oy) * box[1] + (left.astype(np.int64) - ox)
    best = np.full(box[0] * box[1], -1, np.int64)
    ends = np.cumsum(runs)
    start = 0
    while start < len(runs):  # runs in chunks of at most MAX_PIXELS pixels (one if longer)
        stop = max(int(np.searchsorted(ends, ends[start] - runs[start] + MAX_PIXELS, 'right')),
                   start + 1)
        chunk = runs[start:stop]
        pixel_run = np.repeat(np.arange(start, stop), chunk)
        pixel = first[pixel_run] + (np.arange(len(pixel_run))
                                    - np.repeat(np.cumsum(chunk) - chunk, chunk))
        np.maximum.at(best, pixel, row_face[pixel_run])
        start = stop
    face_ids = np.where(best >= 0, order[np.maximum(best, 0)], -1).astype(np.int32)
    return face_ids.reshape(box), oy, ox


def mesh_depth(c_vertices: np.ndarray, faces: np.ndarray,
               intrinsics: CameraIntrinsics) -> np.ndarray:
    """(H, W) depth (metres) of the nearest surface of the mesh at every pixel centre (pixel
    centres at whole coordinates, as `CameraIntrinsics.project`), 0 where none; each pixel's
    face is the nearest by mean depth, its depth that of the face's plane along the ray."""
    h, w = intrinsics.height, intrinsics.width
    depth = np.zeros((h, w))
    c_tri = np.asarray(c_vertices, np.float64)[np.asarray(faces, np.int64)]  # (F, 3, 3)
    c_tri = c_tri[(c_tri[:, :, 2] > 1e-3).all(1)]
    z = c_tri[:, :, 2]
    u = intrinsics.fx * c_tri[:, :, 0] / z + intrinsics.cx + 0.5  # pixel i covers [i, i + 1)
    v = intrinsics.fy * c_tri[:, :, 1] / z + intrinsics.cy + 0.5
    face_ids, top, left = rasterize(list(u.T), list(v.T), far_to_near(z.mean(1)), h, w)
    rows, cols = np.nonzero(face_ids >= 0)
    if not len(rows):
        return depth
    face = face_ids[rows, cols]
    rows, cols = rows + top, cols + left
    normal = np.cross(c_tri[face, 1] - c_tri[face, 0], c_tri[face, 2] - c_tri[face, 0])
    c_ray = np.stack([(cols - intrinsics.cx) / intrinsics.fx,
                      (rows - intrinsics.cy) / intrinsics.fy, np.ones(len(rows))], 1)
    with np.errstate(divide='ignore', invalid='ignore'):  # faces seen edge-on
        along = (normal * c_tri[face, 0]).sum(1) / (normal * c_ray).sum(1)
    along = np.where(np.isnan(along), z[face].mean(1), along)
    depth[rows, cols] = np.clip(along, z[face].min(1), z[face].max(1))
    return depth
