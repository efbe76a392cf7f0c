"""The shared rasterizer: exact plane depths, and the same ids however the pixels are chunked."""
import numpy as np

from ihoi_core import raster
from ihoi_core.raster import mesh_depth
from ihoi_core.types import CameraIntrinsics

INTR = CameraIntrinsics(300.0, 300.0, 80.0, 60.0, 160, 120)


def _tilted_square():
    """A square whose depth runs from 0.6 m (left) to 0.9 m (right): the plane z = 0.75 + 1.5 x."""
    x = np.array([-0.1, 0.1, 0.1, -0.1])
    y = np.array([-0.08, -0.08, 0.08, 0.08])
    verts = np.stack([x, y, 0.75 + 1.5 * x], 1)
    return verts, np.array([[0, 2, 1], [0, 3, 2]])


def test_depth_is_the_plane_along_each_pixel_ray():
    verts, faces = _tilted_square()
    depth = mesh_depth(verts, faces, INTR)
    rows, cols = np.nonzero(depth)
    assert len(rows) > 2000
    # ray (u - cx) / fx * z = x on the plane z = 0.75 + 1.5 x: z = 0.75 / (1 - 1.5 (u - cx) / fx)
    expected = 0.75 / (1.0 - 1.5 * (cols - INTR.cx) / INTR.fx)
    np.testing.assert_allclose(depth[rows, cols], expected, rtol=1e-9)


def test_chunked_pixels_draw_the_same_faces(monkeypatch):
    rng = np.random.default_rng(0)
    verts = np.concatenate([rng.uniform(-0.1, 0.1, (300, 2)), rng.uniform(0.5, 1.0, (300, 1))], 1)
    faces = rng.integers(0, 300, (200, 3))
    whole = mesh_depth(verts, faces, INTR)
    monkeypatch.setattr(raster, 'MAX_PIXELS', 97)
    chunked = mesh_depth(verts, faces, INTR)
    assert (whole > 0).sum() > 1000
    np.testing.assert_array_equal(whole, chunked)
