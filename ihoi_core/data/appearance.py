"""Random looks: skin tones with palm/nail detail, object materials with procedural textures,
and lights. Colours are linear RGB in [0, 1]."""
from __future__ import annotations

import numpy as np

from ihoi_core.data.backgrounds import random_color
from ihoi_core.data.hand_geometry import HandGeometry
from ihoi_core.data.render import Lighting, Texture
from ihoi_core.hand_model import TIP_JOINTS

# sRGB skin albedos from very light to very dark (a Fitzpatrick-like range), 0-255.
SKIN_TONES = np.array([[255, 224, 200], [241, 194, 167], [224, 172, 138], [205, 150, 115],
                       [180, 125, 90], [150, 100, 70], [115, 75, 52], [85, 55, 40]], np.float64)


def _linear(srgb255: np.ndarray) -> np.ndarray:
    return (np.clip(srgb255, 0, 255) / 255.0) ** 2.2


def skin_albedo(rng: np.random.Generator, geom: HandGeometry) -> tuple[np.ndarray, np.ndarray]:
    """A random skin tone: (base linear rgb (3,), per-vertex multiplier (V, 3)).

    Palms are lighter and pinker than the back of the hand (strongly so on dark skin), nails are
    pale, fingertips a little redder; plus low-frequency blotches.
    """
    t = rng.uniform(0, len(SKIN_TONES) - 1)
    i = int(t)
    srgb = SKIN_TONES[i] + (t - i) * (SKIN_TONES[min(i + 1, len(SKIN_TONES) - 1)] - SKIN_TONES[i])
    srgb = srgb * rng.uniform(0.95, 1.05, size=3)
    base = _linear(srgb)
    rest = geom.mesh.rest_vertices
    v = len(rest)
    mult = np.ones((v, 3))
    normals = _rest_normals(geom)
    palm_side = np.clip(-normals[:, 2], 0.0, 1.0)  # the palm faces -z at rest
    palm_rgb = _linear(np.array([235, 185, 165]) * rng.uniform(0.95, 1.05))
    lift = 0.2 + 0.4 * t / (len(SKIN_TONES) - 1)  # darker skin: more contrast to the palm
    palm_mix = (palm_side ** 2 * lift)[:, None]
    mult = mult * (1 - palm_mix) + (palm_rgb / np.maximum(base, 1e-3)) * palm_mix
    owner = geom.owner
    dorsal = normals[:, 2] > 0.4
    for j in TIP_JOINTS:
        on = owner == j
        tip = on & dorsal
        nail = _linear(np.array([240, 200, 190])) / np.maximum(base, 1e-3)
        mult[tip] = mult[tip] * 0.5 + 0.5 * nail
        mult[on & ~dorsal] *= np.array([1.05, 0.95, 0.95])
    k = rng.normal(size=(3, 3)) * 25.0
    phase = rng.uniform(0, 2 * np.pi, size=3)
    blotch = 1.0 + 0.06 * np.sin(rest @ k.T + phase).mean(1, keepdims=True)
    return base, np.clip(mult * blotch, 0.2, 4.0)


def _rest_normals(geom: HandGeometry) -> np.ndarray:
    from ihoi_core.data.render import vertex_normals
    return vertex_normals(geom.mesh.rest_vertices.astype(np.float64), geom.mesh.faces)


def object_texture(rng: np.random.Generator, size_m: float) -> tuple[Texture, dict]:
    """A random procedural material in the object frame: (texture, description)."""
    a = _linear(random_color(rng, (0.0, 0.95), (0.1, 1.0)) * 255)
    b = _linear(random_color(rng, (0.0, 0.95), (0.1, 1.0)) * 255)
    kind = str(rng.choice(['solid', 'solid', 'stripes', 'checker', 'noise', 'band', 'two_tone']))
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    if kind in ('band', 'two_tone'):
        axis = np.array([0.0, 0.0, 1.0]) if rng.uniform() < 0.7 else axis
    period = rng.uniform(0.1, 0.5) * max(size_m, 0.02)
    lo, hi = np.sort(rng.uniform(-0.5, 0.5, size=2)) * size_m
    k = rng.normal(size=(4, 3)) / max(size_m, 0.02) * 6
    phase = rng.uniform(0, 2 * np.pi, size=4)

    def texture(points: np.ndarray) -> np.ndarray:
        s = points @ axis
        if kind == 'solid':
            t = np.zeros(len(points))
        elif kind == 'stripes':
            t = (np.sin(2 * np.pi * s / period) > 0).astype(np.float64)
        elif kind == 'checker':
            t = (np.floor(points / period).sum(1) % 2).astype(np.float64)
        elif kind == 'noise':
            t = 0.5 + 0.5 * np.sin(points @ k.T + phase).mean(1)
        elif kind == 'band':
            t = ((s > lo) & (s < hi)).astype(np.float64)
        else:
            t = (s > lo).astype(np.float64)
        return a * (1 - t[:, None]) + b * t[:, None]
    return texture, {'pattern': kind}


def object_finish(rng: np.random.Generator) -> tuple[float, float]:
    """(specular strength, shininess): matte to glossy."""
    return float(rng.uniform(0.02, 0.6)), float(rng.uniform(8.0, 90.0))


def _unit(v):
    return v / np.linalg.norm(v)


def random_lighting(rng: np.random.Generator) -> Lighting:
    """Key light from the camera's side and above, warm or cool, plus fill and ambient."""
    key = _unit(np.array([rng.uniform(-1, 1), rng.uniform(-1.0, 0.3), -rng.uniform(0.3, 1.0)]))
    fill = _unit(np.array([-key[0] + rng.normal(0, 0.3), rng.uniform(-0.5, 0.5), -1.0]))
    temp = rng.uniform(-1, 1)  # warm (>0) or cool (<0) white
    tint = np.array([1.0 + 0.12 * temp, 1.0, 1.0 - 0.15 * temp])
    key_i = rng.uniform(0.6, 1.2)
    return Lighting(
        key_dir=key, key_rgb=key_i * tint, fill_dir=fill,
        fill_rgb=rng.uniform(0.05, 0.3) * np.ones(3),
        sky_rgb=rng.uniform(0.12, 0.35) * tint, ground_rgb=rng.uniform(0.03, 0.15) * np.ones(3),
        shadows=bool(rng.uniform() < 0.8))
