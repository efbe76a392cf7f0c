"""Random photo-like backgrounds: gradients, noise, procedural textures, clutter, room layouts.

All return linear float32 RGB (H, W, 3) in [0, 1]. Photo-like matters for MediaPipe's palm
detector (../shared/STACK.md): flat grey backgrounds are easier than real ones, so the mix leans
to textured, cluttered scenes with some blur, as a camera focused on the hand would see them.
"""
from __future__ import annotations

import cv2
import numpy as np

KINDS = ('gradient', 'noise', 'texture', 'clutter', 'room')
KIND_WEIGHTS = (0.1, 0.15, 0.2, 0.3, 0.25)


def _srgb_to_linear(rgb: np.ndarray) -> np.ndarray:
    return np.clip(rgb, 0.0, 1.0) ** 2.2


def random_color(rng: np.random.Generator, sat: tuple = (0.0, 0.7),
                 val: tuple = (0.15, 0.95)) -> np.ndarray:
    """A random sRGB colour (3,) in [0, 1] from HSV ranges."""
    hsv = np.array([[[rng.uniform(0, 180), rng.uniform(*sat) * 255, rng.uniform(*val) * 255]]],
                   np.float32)
    return cv2.cvtColor(hsv.astype(np.uint8), cv2.COLOR_HSV2RGB)[0, 0] / 255.0


def value_noise(rng: np.random.Generator, h: int, w: int, octaves: int = 4,
                base_cells: int = 4, persistence: float = 0.55) -> np.ndarray:
    """Fractal value noise (H, W) in [0, 1] from bicubically upsampled random grids."""
    out = np.zeros((h, w), np.float32)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        cells = base_cells * 2 ** o
        grid = rng.uniform(0, 1, size=(cells + 1, cells + 1)).astype(np.float32)
        out += amp * cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
        total += amp
        amp *= persistence
    out /= total
    return (out - out.min()) / max(float(out.max() - out.min()), 1e-6)


def _gradient(rng, h, w):
    a, b = random_color(rng), random_color(rng)
    angle = rng.uniform(0, 2 * np.pi)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    t = (np.cos(angle) * xx / w + np.sin(angle) * yy / h)
    if rng.uniform() < 0.4:  # radial
        t = np.hypot(xx / w - rng.uniform(0.2, 0.8), yy / h - rng.uniform(0.2, 0.8))
    t = (t - t.min()) / max(float(t.max() - t.min()), 1e-6)
    return a * (1 - t[..., None]) + b * t[..., None]


def _noise(rng, h, w):
    n = value_noise(rng, h, w, octaves=int(rng.integers(3, 6)), base_cells=int(rng.integers(2, 8)))
    a, b = random_color(rng), random_color(rng)
    img = a * (1 - n[..., None]) + b * n[..., None]
    if rng.uniform() < 0.5:  # a second, colour-varying layer
        m = value_noise(rng, h, w, octaves=3, base_cells=int(rng.integers(2, 5)))
        img = img * (0.6 + 0.4 * m[..., None]) + random_color(rng) * 0.4 * (1 - m[..., None])
    return img


def _texture(rng, h, w):
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    angle = rng.uniform(0, np.pi)
    u = np.cos(angle) * xx + np.sin(angle) * yy
    v = -np.sin(angle) * xx + np.cos(angle) * yy
    period = rng.uniform(8, 60)
    kind = rng.choice(['stripes', 'checker', 'wood', 'tiles', 'marble'])
    if kind == 'stripes':
        t = 0.5 + 0.5 * np.sin(2 * np.pi * u / period)
    elif kind == 'checker':
        t = ((np.floor(u / period) + np.floor(v / period)) % 2).astype(np.float32)
    elif kind == 'wood':
        n = value_noise(rng, h, w, 3, 3)
        t = 0.5 + 0.5 * np.sin(2 * np.pi * (u / period + 4 * n))
    elif kind == 'tiles':
        gu, gv = np.abs((u % period) - period / 2), np.abs((v % (period * 0.6)) - period * 0.3)
        t = ((gu < period * 0.45) & (gv < period * 0.27)).astype(np.float32)
    else:
        n = value_noise(rng, h, w, 5, 2)
        t = 0.5 + 0.5 * np.sin(u / period * 2 + 10 * n)
    a, b = random_color(rng), random_color(rng)
    img = a * (1 - t[..., None]) + b * t[..., None]
    return img * (0.75 + 0.25 * value_noise(rng, h, w, 3, 3)[..., None])


def _draw_clutter(rng, img, count):
    h, w = img.shape[:2]
    for _ in range(count):
        color = tuple(float(c) for c in random_color(rng, (0.0, 0.9), (0.05, 1.0)))
        kind = rng.integers(0, 4)
        cx, cy = int(rng.uniform(-0.1, 1.1) * w), int(rng.uniform(-0.1, 1.1) * h)
        size = int(rng.uniform(0.05, 0.45) * max(h, w))
        if kind == 0:
            cv2.rectangle(img, (cx, cy), (cx + size, cy + int(size * rng.uniform(0.3, 1.5))),
                          color, -1)
        elif kind == 1:
            cv2.ellipse(img, (cx, cy), (size // 2, int(size * rng.uniform(0.2, 0.6))),
                        float(rng.uniform(0, 180)), 0, 360, color, -1)
        elif kind == 2:
            pts = (np.array([cx, cy]) + rng.normal(size=(int(rng.integers(3, 7)), 2)) * size / 2)
            cv2.fillPoly(img, [pts.astype(np.int32)], color)
        else:
            cv2.line(img, (cx, cy), (cx + int(rng.normal() * size), cy + int(rng.normal() * size)),
                     color, int(rng.integers(1, 8)))
        if rng.uniform() < 0.3:  # soft shading of what was drawn so far
            img *= (0.8 + 0.2 * value_noise(rng, h, w, 2, 2))[..., None]
    return img


def _clutter(rng, h, w):
    img = (_noise(rng, h, w) if rng.uniform() < 0.5 else _gradient(rng, h, w)).astype(np.float32)
    return _draw_clutter(rng, np.ascontiguousarray(img), int(rng.integers(6, 30)))


def _room(rng, h, w):
    """A wall and a table top meeting at a random horizon, with objects on both."""
    wall = _noise(rng, h, w) if rng.uniform() < 0.5 else _gradient(rng, h, w)
    table = _texture(rng, h, w) if rng.uniform() < 0.6 else _noise(rng, h, w)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    slope = rng.uniform(-0.3, 0.3)
    horizon = rng.uniform(0.2, 0.8) * h + slope * (xx - w / 2)
    mask = (yy > horizon).astype(np.float32)
    mask = cv2.GaussianBlur(mask, (0, 0), 1.0)[..., None]
    shade = 0.55 + 0.45 * np.clip((yy - horizon) / h + 0.5, 0, 1)[..., None]
    img = np.ascontiguousarray((wall * (1 - mask) + table * shade * mask).astype(np.float32))
    return _draw_clutter(rng, img, int(rng.integers(3, 15)))


def random_background(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """One random background, linear RGB float32 (H, W, 3)."""
    kind = KINDS[rng.choice(len(KINDS), p=KIND_WEIGHTS)]
    img = {'gradient': _gradient, 'noise': _noise, 'texture': _texture, 'clutter': _clutter,
           'room': _room}[kind](rng, h, w).astype(np.float32)
    blur = rng.uniform(0.0, 2.5)  # out of focus behind the hand
    if blur > 0.3:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    img *= rng.uniform(0.6, 1.1)
    return _srgb_to_linear(img)
