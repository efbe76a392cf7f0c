"""SDF labels: sign and magnitude against analytic shapes, holes, imports, SDF sampling."""
import numpy as np
import pytest
import trimesh

from ihoi_core.data import sdf_primitives as sd
from ihoi_core.data.mesh_import import ImportConfig, import_mesh
from ihoi_core.data.objects import FAMILIES, make_object
from ihoi_core.data.sdf_labels import MeshSDF, SdfSampleConfig, sample_sdf
from ihoi_core.frames import normalized_to_wrist

# A subdivision-4 icosphere deviates from the true sphere by < 0.05 mm at r = 5 cm; a flat-faced
# box is exact. Stated tolerances on |SDF(mesh) - SDF(analytic)|:
SPHERE_TOL_M = 2e-4
BOX_TOL_M = 1e-6


def _sphere(radius=0.05):
    m = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    return np.asarray(m.vertices), np.asarray(m.faces)


@pytest.mark.parametrize('watertight', [True, False])
def test_sphere_sign_and_magnitude(watertight):
    rng = np.random.default_rng(0)
    v, f = _sphere()
    points = rng.uniform(-0.1, 0.1, size=(3000, 3))
    exact = np.linalg.norm(points, axis=1) - 0.05
    got = MeshSDF(v, f, watertight)(points)
    assert np.abs(got - exact).max() < SPHERE_TOL_M
    clear = np.abs(exact) > SPHERE_TOL_M
    assert np.all(np.sign(got[clear]) == np.sign(exact[clear]))


def test_box_sign_and_magnitude():
    rng = np.random.default_rng(1)
    half = np.array([0.03, 0.02, 0.01])
    m = trimesh.creation.box(extents=2 * half)
    points = rng.uniform(-0.05, 0.05, size=(3000, 3))
    exact = sd.box(points, half)
    for watertight in (True, False):
        got = MeshSDF(m.vertices, m.faces, watertight)(points)
        assert np.abs(got - exact).max() < BOX_TOL_M
        assert np.all(np.sign(got) == np.sign(exact))


def test_sign_survives_a_hole_and_split_seams():
    """A sphere with its top cap cut away (a 2.5 cm wide hole) and every vertex duplicated."""
    rng = np.random.default_rng(2)
    v, f = _sphere()
    centres = v[f].mean(1)
    f = f[centres[:, 2] < 0.045]  # open the top
    soup_v = v[f].reshape(-1, 3)  # no shared vertices at all: every seam is split
    soup_f = np.arange(len(soup_v)).reshape(-1, 3)
    sdf = MeshSDF(soup_v, soup_f, watertight=False)
    points = rng.uniform(-0.1, 0.1, size=(4000, 3))
    r = np.linalg.norm(points, axis=1)
    away = (points[:, 2] < 0.03) & (np.abs(r - 0.05) > 0.002)  # not next to the hole
    exact = r - 0.05
    got = sdf(points)
    assert np.all(np.sign(got[away]) == np.sign(exact[away]))
    kept = points[:, 2] / r * 0.05 < 0.04  # the nearest sphere point was not cut away
    assert np.abs(got[kept] - exact[kept]).max() < SPHERE_TOL_M


def test_import_normalizes_units_and_rejects_sheets(tmp_path):
    v, f = _sphere(radius=40.0)  # an 8 cm ball written in millimetres
    soup = trimesh.Trimesh(v[f].reshape(-1, 3), np.arange(3 * len(f)).reshape(-1, 3),
                           process=False)
    soup.export(tmp_path / 'ball_mm.stl')
    obj, report = import_mesh(tmp_path / 'ball_mm.stl', 'user_ball')
    assert report.accepted, report.reason
    assert report.scale == pytest.approx(0.001)
    assert np.allclose(obj.extents, 0.08, atol=1e-3)
    assert obj.watertight  # seams merged again
    plane = trimesh.creation.box(extents=(0.1, 0.1, 0.02))
    plane.update_faces(plane.face_normals[:, 2] > 0.5)  # only the top face: an open sheet
    plane.export(tmp_path / 'sheet.obj')
    obj, report = import_mesh(tmp_path / 'sheet.obj', 'user_sheet')
    assert obj is None and not report.accepted
    (tmp_path / 'broken.ply').write_text('not a mesh')
    obj, report = import_mesh(tmp_path / 'broken.ply', 'user_broken', ImportConfig())
    assert obj is None and report.reason.startswith('cannot load')


@pytest.mark.parametrize('family', sorted(FAMILIES))
def test_procedural_objects_are_closed_and_sized(family):
    rng = np.random.default_rng(3)
    obj = make_object(family, rng, f'{family}_0')
    assert obj.watertight
    assert trimesh.Trimesh(obj.o_vertices, obj.faces, process=False).volume > 0  # outward
    assert 0.015 <= obj.extents.max() <= 0.25
    # The closer's grid SDF agrees with the exact mesh SDF near the surface.
    points = obj.o_vertices[rng.integers(0, len(obj.o_vertices), 500)] + \
        rng.normal(0, 0.004, size=(500, 3))
    exact = MeshSDF(obj.o_vertices, obj.faces, True)(points)
    assert np.median(np.abs(obj.grid(points) - exact)) < 1e-3


def test_sample_sdf_matches_analytic_sphere_in_wrist_frame():
    rng = np.random.default_rng(4)
    v, f = _sphere(0.04)
    w_T_o = np.eye(4)
    w_T_o[:3, 3] = (0.07, 0.0, -0.05)  # in front of the palm
    cfg = SdfSampleConfig(num_points=2000, num_surface=500)
    out = sample_sdf(rng, MeshSDF(v, f, True), w_T_o, cfg)
    assert out.n_points.shape == (2000, 3) and out.sdf.shape == (2000,)
    w_points = normalized_to_wrist(out.n_points.astype(np.float64))
    exact = np.linalg.norm(w_points - w_T_o[:3, 3], axis=1) - 0.04
    assert np.abs(out.sdf - exact).max() < SPHERE_TOL_M
    near = np.abs(exact) < 0.03
    assert 0.9 < near.mean() < 0.99  # 95% near the surface, 5% uniform in the box
    assert np.abs(out.n_points[-100:]).max() <= 1.0  # the uniform ones fill the box
    assert np.abs(np.linalg.norm(out.w_surface - w_T_o[:3, 3], axis=1) - 0.04).max() < 1e-3
