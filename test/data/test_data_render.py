"""Renderer and scene: geometry of masks and depth, camera conventions, backgrounds."""
import numpy as np
import trimesh

from ihoi_core.data.backgrounds import random_background
from ihoi_core.data.render import Lighting, SceneMesh, compose, render, solid
from ihoi_core.data.scene import look_at, project
from ihoi_core.types import CameraIntrinsics


def _light():
    return Lighting(np.array([0.0, 0.0, -1.0]), np.ones(3), np.array([0.0, 0.0, -1.0]),
                    np.zeros(3), np.zeros(3), np.zeros(3))


def test_sphere_mask_depth_and_shading():
    intr = CameraIntrinsics(200.0, 200.0, 63.5, 63.5, 128, 128)
    m = trimesh.creation.icosphere(subdivisions=4, radius=0.05)
    c_vertices = np.asarray(m.vertices) + np.array([0.0, 0.0, 0.5])
    out = render([SceneMesh(c_vertices, np.asarray(m.faces), 2, solid([0.5, 0.5, 0.5]))],
                 intr, _light(), supersample=2)
    # Silhouette radius: f * r / sqrt(d^2 - r^2) pixels.
    radius_px = 200.0 * 0.05 / np.sqrt(0.5 ** 2 - 0.05 ** 2)
    assert abs((out.labels == 2).sum() - np.pi * radius_px ** 2) < 0.03 * np.pi * radius_px ** 2
    assert abs(out.coverage.sum() - np.pi * radius_px ** 2) < 0.02 * np.pi * radius_px ** 2
    assert abs(out.depth[63, 63] - 0.45) < 5e-4  # the front of the ball, along the optical axis
    assert out.depth[0, 0] == 0 and out.labels[0, 0] == 0
    # Lit head-on: brightest at the centre, darker towards the rim (Lambert).
    assert out.radiance[63, 63, 0] > out.radiance[63, 63 + int(radius_px * 0.8), 0]
    image = compose(out, np.zeros((128, 128, 3)))
    assert image.dtype == np.uint8 and image[63, 63].max() > 150 and image[0, 0].max() == 0


def test_look_at_puts_the_target_at_the_principal_point():
    intr = CameraIntrinsics(300.0, 300.0, 128.0, 128.0, 256, 256)
    eye, target = np.array([0.3, -0.2, 0.4]), np.array([0.05, 0.01, -0.02])
    c_T_w = look_at(eye, target, np.array([0.0, 0.0, -1.0]))
    c_target = c_T_w[:3, :3] @ target + c_T_w[:3, 3]
    assert np.allclose(project(intr, c_target[None])[0], (128, 128))
    assert np.isclose(np.linalg.det(c_T_w[:3, :3]), 1.0)
    below = c_T_w[:3, :3] @ (target + np.array([0, 0, -0.05])) + c_T_w[:3, 3]
    assert project(intr, below[None])[0, 1] > 128  # 'down' is down in the image


def test_backgrounds_vary_and_stay_in_range():
    rng = np.random.default_rng(0)
    images = [random_background(rng, 64, 80) for _ in range(8)]
    for img in images:
        assert img.shape == (64, 80, 3) and img.min() >= 0 and img.max() <= 1
    assert np.std([img.mean() for img in images]) > 0.01
    again = random_background(np.random.default_rng(0), 64, 80)
    assert np.array_equal(again, images[0])
