"""The mesh overlay: pixels where the mesh projects and none elsewhere, the nearest in front."""
import numpy as np
import pytest
from skimage import measure

from ihoi_core import overlay
from ihoi_core.overlay import render_mesh
from ihoi_core.raster import pixel_span
from ihoi_core.types import CameraIntrinsics

INTR = CameraIntrinsics(200.0, 200.0, 40.0, 30.0, 80, 60)
GREY = 100


def _canvas():
    return np.full((INTR.height, INTR.width, 3), GREY, np.uint8)


def _pixel_centres_in(uv_triangles: np.ndarray) -> np.ndarray:
    """(H, W) bool: pixel centres inside any of the (T, 3, 2) triangles (brute force)."""
    ys, xs = np.mgrid[0:INTR.height, 0:INTR.width] + 0.5
    inside = np.zeros(xs.shape, bool)
    for (ax, ay), (bx, by), (cx, cy) in uv_triangles:
        d = [(bx - ax) * (ys - ay) - (by - ay) * (xs - ax),
             (cx - bx) * (ys - by) - (cy - by) * (xs - bx),
             (ax - cx) * (ys - cy) - (ay - cy) * (xs - cx)]
        inside |= ((d[0] >= 0) & (d[1] >= 0) & (d[2] >= 0)) | \
            ((d[0] <= 0) & (d[1] <= 0) & (d[2] <= 0))
    return inside


def _project(c_points: np.ndarray) -> np.ndarray:
    return np.stack([INTR.fx * c_points[..., 0] / c_points[..., 2] + INTR.cx,
                     INTR.fy * c_points[..., 1] / c_points[..., 2] + INTR.cy], -1)


def _square(z: float, half: float, centre=(0.0, 0.0)):
    """Two faces of a square facing the camera (counter-clockwise as seen from it)."""
    x, y = centre
    verts = np.array([[x - half, y - half, z], [x + half, y - half, z], [x + half, y + half, z],
                      [x - half, y + half, z]], np.float32)
    return verts, np.array([[0, 2, 1], [0, 3, 2]], np.int32)


def test_draws_exactly_the_pixels_whose_centres_the_faces_cover():
    verts, faces = _square(1.0, 0.07, (0.013, -0.021))
    canvas = _canvas()
    render_mesh(canvas, INTR, verts, faces, np.array([255.0, 0.0, 0.0]), alpha=1.0)
    drawn = (canvas != GREY).any(-1)
    expected = _pixel_centres_in(_project(verts[faces].astype(np.float64)))
    assert expected.sum() > 400
    assert (drawn == expected).mean() > 0.998  # only centres exactly on an edge may differ
    assert not drawn[~_pixel_centres_in(_project(verts[faces] * [1.05, 1.05, 1.0]))].any()


def test_back_faces_and_faces_behind_the_camera_draw_nothing():
    verts, faces = _square(1.0, 0.07)
    canvas = _canvas()
    render_mesh(canvas, INTR, verts, faces[:, ::-1], np.array([255.0, 0.0, 0.0]), alpha=1.0)
    behind, behind_faces = _square(-1.0, 0.07)
    render_mesh(canvas, INTR, behind, behind_faces, np.array([255.0, 0.0, 0.0]), alpha=1.0)
    assert (canvas == GREY).all()


@pytest.mark.parametrize('near_first', [True, False])
def test_the_nearer_face_is_drawn_where_two_overlap(near_first):
    near, near_faces = _square(0.8, 0.03, (-0.01, 0.0))
    far, far_faces = _square(1.2, 0.06, (0.02, 0.0))
    parts = [(near, near_faces), (far, far_faces)]
    if not near_first:
        parts = parts[::-1]
    verts = np.concatenate([parts[0][0], parts[1][0]])
    faces = np.concatenate([parts[0][1], parts[1][1] + 4])
    canvas = _canvas()
    render_mesh(canvas, INTR, verts, faces, np.array([200.0, 200.0, 200.0]), alpha=1.0)
    # Facing the camera, both squares get the same shade: tell them apart by their pixels.
    near_only = _pixel_centres_in(_project(near[near_faces].astype(np.float64)))
    far_only = _pixel_centres_in(_project(far[far_faces].astype(np.float64))) & ~near_only
    assert near_only.sum() > 100 and far_only.sum() > 100
    assert (canvas[near_only] != GREY).all() and (canvas[far_only] != GREY).all()
    # Painted far to near: the near square's colour is what the overlap shows, which is the
    # same as its colour outside the far one.
    overlap = near_only & _pixel_centres_in(_project(far[far_faces].astype(np.float64)))
    assert overlap.sum() > 50
    assert (canvas[overlap] == canvas[near_only & ~overlap][0]).all()


def _sphere_mesh(radius: float, centre_z: float):
    axis = np.linspace(-1.0, 1.0, 33)
    grid = np.sqrt((axis[:, None, None] ** 2 + axis[None, :, None] ** 2
                    + axis[None, None, :] ** 2)) - 0.8
    verts, faces, _, _ = measure.marching_cubes(grid, 0.0, spacing=(2 / 32,) * 3)
    verts = (verts - 1.0) * radius
    verts[:, 2] += centre_z
    return verts.astype(np.float32), faces.astype(np.int32)  # outward, as meshing.py's


def test_a_closed_mesh_draws_its_silhouette_and_shades_it():
    verts, faces = _sphere_mesh(0.1, 1.0)
    canvas = _canvas()
    render_mesh(canvas, INTR, verts, faces, np.array([255.0, 255.0, 255.0]), alpha=1.0)
    drawn = (canvas != GREY).any(-1)
    ys, xs = np.mgrid[0:INTR.height, 0:INTR.width] + 0.5
    r_px = INTR.fx * 0.08 / np.sqrt(1.0 - 0.08 ** 2)  # the sphere's outline, pixels
    distance = np.hypot(xs - INTR.cx, ys - INTR.cy)
    assert drawn[distance < r_px - 1.5].all()
    assert not drawn[distance > r_px + 1.5].any()
    lit = canvas[drawn, 0].astype(int)
    assert lit.max() - lit.min() > 80  # shaded, not flat


def test_coarser_raster_for_huge_meshes_covers_the_same_pixels(monkeypatch):
    verts, faces = _sphere_mesh(0.1, 1.0)
    full = _canvas()
    render_mesh(full, INTR, verts, faces, np.array([255.0, 255.0, 255.0]), alpha=1.0)
    u, v, _, _ = overlay._front_faces(INTR, verts, faces)
    first, last = pixel_span(v, INTR.height)
    rows = np.maximum(last - first + 1, 0).sum()
    monkeypatch.setattr(overlay, 'MAX_ROWS', int(rows * 0.6))  # half the resolution
    coarse = _canvas()
    render_mesh(coarse, INTR, verts, faces, np.array([255.0, 255.0, 255.0]), alpha=1.0)
    a, b = (full != GREY).any(-1), (coarse != GREY).any(-1)
    assert (a & b).sum() / (a | b).sum() > 0.9
    assert not (a == b).all()  # it did take the coarse path


def test_alpha_blends_with_the_image():
    verts, faces = _square(1.0, 0.07)
    canvas = _canvas()
    render_mesh(canvas, INTR, verts, faces, np.array([255.0, 255.0, 255.0]), alpha=0.5)
    drawn = canvas[(canvas != GREY).any(-1)].astype(float)
    shade = 0.35 + 0.65 * 0.87 / np.linalg.norm([0.3, -0.4, -0.87])  # the face looks at the light
    np.testing.assert_allclose(drawn, 0.5 * 255 * shade + 0.5 * GREY, atol=1.0)
