"""Procedural object families with random, real-world sizes, meshed by marching cubes.

Each family draws its parameters from a numpy Generator and describes the solid as an analytic
SDF in the object frame `o_` (metres, centred on the bounding box, axisymmetric families along z).
`make_object` evaluates it on a grid, meshes the zero level set (closed and watertight by
construction), simplifies the mesh and keeps the grid as a fast approximate SDF for the grasp
closer. Sizes: 1.5 cm to 25 cm across, as objects held in one hand are.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy import ndimage
from skimage import measure

from ihoi_core.data import sdf_primitives as sd

SdfFn = Callable[[np.ndarray], np.ndarray]


@dataclass
class SdfGrid:
    """A sampled SDF on a regular (possibly anisotropic) grid, queried by trilinear lookup."""

    origin: np.ndarray  # (3,) metres, object frame: position of values[0, 0, 0]
    spacing: np.ndarray  # (3,) metres between samples per axis
    values: np.ndarray  # (nx, ny, nz) float32 signed distance, metres

    def __call__(self, o_points: np.ndarray) -> np.ndarray:
        """Approximate signed distance (N,) at o_points (N, 3); beyond the grid it grows with
        the distance to the grid box (an upper bound, fine for contact tests)."""
        idx = (o_points - self.origin) / self.spacing
        hi = np.array(self.values.shape) - 1.0
        clamped = np.clip(idx, 0.0, hi)
        inside = ndimage.map_coordinates(self.values, clamped.T, order=1, mode='nearest')
        outside = np.linalg.norm((idx - clamped) * self.spacing, axis=1)
        return inside + outside


@dataclass
class ObjectInstance:
    """One object: its surface mesh and a fast SDF, in the object frame, metres."""

    object_id: str  # unique within a dataset, e.g. 'bottle_00012'
    family: str  # e.g. 'bottle', or 'user' for imported meshes
    o_vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int64, outward winding
    grid: SdfGrid  # approximate SDF for the grasp closer
    watertight: bool  # closed surface; if False inside/outside comes from winding numbers
    params: dict  # the family parameters that made it (for the manifest)

    @property
    def extents(self) -> np.ndarray:
        """(3,) axis-aligned bounding box size, metres."""
        return self.o_vertices.max(0) - self.o_vertices.min(0)


@dataclass(frozen=True)
class ObjectConfig:
    """How procedural objects are meshed."""

    grid_cells: int = 64  # marching-cubes cells along each axis (anisotropic spacing)
    min_spacing_m: float = 0.0006  # finest grid spacing, metres
    margin_m: float = 0.015  # grid margin around the solid (covers finger approach distances)
    max_faces: int = 6000  # meshes are simplified to at most this many triangles


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


# Each family: rng -> (params, sdf function, half extents of the solid).
def _box(rng):
    kind = rng.choice(['block', 'thin', 'phone'])
    if kind == 'thin':  # books, boxes of tea, cards
        half = np.array([_u(rng, 0.03, 0.11), _u(rng, 0.025, 0.08), _u(rng, 0.004, 0.015)])
    elif kind == 'phone':
        half = np.array([_u(rng, 0.06, 0.08), _u(rng, 0.03, 0.04), _u(rng, 0.0035, 0.006)])
    else:
        half = np.array([_u(rng, 0.012, 0.07), _u(rng, 0.012, 0.06), _u(rng, 0.012, 0.05)])
    rounding = min(_u(rng, 0.001, 0.008), 0.8 * half.min())
    return {'kind': str(kind), 'half': half.tolist(), 'rounding': rounding}, \
        (lambda p: sd.box(p, half, rounding)), half


def _cylinder(rng):
    r, h = _u(rng, 0.015, 0.05), _u(rng, 0.02, 0.10)
    rounding = min(_u(rng, 0.001, 0.006), 0.5 * r)
    return {'radius': r, 'half_height': h, 'rounding': rounding}, \
        (lambda p: sd.cylinder(p, r, h, rounding)), np.array([r, r, h])


def _bottle(rng):
    r, h = _u(rng, 0.022, 0.045), _u(rng, 0.045, 0.09)
    rn, hn = _u(rng, 0.35, 0.6) * r, _u(rng, 0.012, 0.035)
    rc = rn * _u(rng, 1.0, 1.2)
    total = h + hn + 0.012
    shoulder = _u(rng, 0.4, 1.0) * r

    def f(p):
        body = sd.cylinder(sd.translate(p, [0, 0, -total + h]), r, h, min(0.008, 0.4 * r))
        z0, z1 = -total + 2 * h - 0.01, total - 0.006  # the neck runs from the body into the cap
        neck = sd.cylinder(sd.translate(p, [0, 0, (z0 + z1) / 2]), rn, (z1 - z0) / 2, 0.002)
        cap = sd.cylinder(sd.translate(p, [0, 0, total - 0.006]), rc, 0.006, 0.0015)
        return sd.union(sd.smooth_union(body, neck, shoulder), cap)
    return {'radius': r, 'half_height': h, 'neck_radius': rn, 'neck_half': hn}, f, \
        np.array([r, r, total])


def _mug(rng):
    r, h = _u(rng, 0.03, 0.048), _u(rng, 0.035, 0.06)
    wall, floor = _u(rng, 0.004, 0.007), _u(rng, 0.005, 0.009)
    hr, hm = _u(rng, 0.0055, 0.008), _u(rng, 0.45, 0.75) * h
    off = r + hm * _u(rng, 0.2, 0.5)

    def f(p):
        outer = sd.cylinder(p, r, h, 0.003)
        inner = sd.cylinder(sd.translate(p, [0, 0, floor + 0.02]), r - wall, h + 0.02, 0.003)
        body = sd.subtract(outer, inner)
        handle = sd.torus(sd.swap_axes(sd.translate(p, [off - hm, 0, 0]), (0, 2, 1)), hm, hr)
        handle = sd.subtract(handle, sd.cylinder(p, r - 0.5 * wall, h + 0.05))
        return sd.smooth_union(body, handle, 0.004)
    half_x = (off + hr + r) / 2
    # The solid spans x in [-r, off + hr]: centre it.
    shift = (off + hr - r) / 2

    def centred(p):
        return f(sd.translate(p, [-shift, 0, 0]))
    return {'radius': r, 'half_height': h, 'wall': wall, 'handle_radius': hm}, centred, \
        np.array([half_x, r, h])


def _ellipsoid(rng):
    base = _u(rng, 0.012, 0.06)
    radii = base * rng.uniform(0.7, 1.3, size=3) if rng.uniform() < 0.6 else np.full(3, base)
    radii = np.clip(radii, 0.0075, 0.1)
    return {'radii': radii.tolist()}, (lambda p: sd.ellipsoid(p, radii)), radii


def _cone(rng):
    h, rb = _u(rng, 0.03, 0.09), _u(rng, 0.02, 0.05)
    rt = rb * _u(rng, 0.0, 0.6)
    return {'half_height': h, 'r_bottom': rb, 'r_top': rt}, \
        (lambda p: sd.capped_cone(p, h, rb, rt)), np.array([rb, rb, h])


def _torus(rng):
    minor = _u(rng, 0.004, 0.02)
    major = max(_u(rng, 0.015, 0.07), minor * 1.6)
    return {'major': major, 'minor': minor}, (lambda p: sd.torus(p, major, minor)), \
        np.array([major + minor, major + minor, minor])


def _stick(rng):
    r, h = _u(rng, 0.004, 0.013), _u(rng, 0.05, 0.12)
    tip = rng.uniform() < 0.5

    def f(p):
        body = sd.capsule(p, r, h - r) if not tip else sd.cylinder(p, r, h - 2 * r, 0.001)
        if tip:
            cone = sd.capped_cone(sd.translate(p, [0, 0, h - r]), r, r, 0.15 * r)
            body = sd.union(body, cone)
        return body
    return {'radius': r, 'half_length': h, 'tip': bool(tip)}, f, np.array([r, r, h])


def _bowl(rng):
    radius, depth = _u(rng, 0.05, 0.1), _u(rng, 0.45, 0.8)
    wall = _u(rng, 0.004, 0.007)
    cut = -radius * (1.0 - depth)  # the rim plane, below the sphere centre (shallower than half)
    half_h = (radius + cut) / 2  # the bowl spans z in [-radius, cut]

    def f(p):
        q = sd.translate(p, [0, 0, half_h - cut])
        shell = np.abs(np.linalg.norm(q, axis=1) - radius + wall / 2) - wall / 2
        bowl = sd.intersect(shell, q[:, 2] - cut)
        foot = sd.cylinder(sd.translate(q, [0, 0, -radius + 0.004]), 0.35 * radius, 0.004, 0.001)
        return sd.smooth_union(bowl, foot, 0.004)
    rim = np.sqrt(radius ** 2 - cut ** 2)
    return {'radius': radius, 'depth': depth, 'wall': wall}, f, np.array([rim, rim, half_h])


def _tool(rng):
    r, hl = _u(rng, 0.009, 0.018), _u(rng, 0.045, 0.075)
    kind = str(rng.choice(['hammer', 'spatula', 'mallet', 'brush']))
    if kind == 'hammer':
        head_half = np.array([_u(rng, 0.03, 0.06), _u(rng, 0.01, 0.016), _u(rng, 0.012, 0.02)])
    elif kind == 'spatula':
        head_half = np.array([_u(rng, 0.025, 0.045), _u(rng, 0.002, 0.004), _u(rng, 0.03, 0.05)])
    elif kind == 'mallet':
        head_half = np.array([_u(rng, 0.03, 0.05), _u(rng, 0.02, 0.035), 0.0])
        head_half[2] = head_half[1]
    else:
        head_half = np.array([_u(rng, 0.02, 0.035), _u(rng, 0.012, 0.02), _u(rng, 0.015, 0.03)])
    total = hl + head_half[2] - 0.002  # half length: handle from -total, head on top, 4 mm overlap
    z_head = total - head_half[2]

    def f(p):
        handle = sd.capsule(sd.translate(p, [0, 0, -total + hl]), r, hl - r)
        hp = sd.translate(p, [0, 0, z_head])
        if kind == 'mallet':
            head = sd.cylinder(sd.swap_axes(hp, (2, 1, 0)), head_half[1], head_half[0], 0.003)
        else:
            head = sd.box(hp, head_half, min(0.002, 0.8 * head_half.min()))
        return sd.smooth_union(handle, head, 0.004)
    half = np.array([max(r, head_half[0]), max(r, head_half[1]), total])
    return {'kind': kind, 'handle_radius': r, 'handle_half': hl,
            'head_half': head_half.tolist()}, f, half


def _superquadric(rng):
    radii = rng.uniform(0.015, 0.055, size=3)
    e1, e2 = _u(rng, 0.3, 1.6), _u(rng, 0.3, 1.6)
    return {'radii': radii.tolist(), 'e1': e1, 'e2': e2}, \
        (lambda p: sd.superquadric(p, radii, e1, e2)), radii


FAMILIES: dict[str, Callable] = {
    'box': _box, 'cylinder': _cylinder, 'bottle': _bottle, 'mug': _mug,
    'ellipsoid': _ellipsoid, 'cone': _cone, 'torus': _torus, 'stick': _stick, 'bowl': _bowl,
    'tool': _tool, 'superquadric': _superquadric,
}


def sample_family_params(family: str, rng: np.random.Generator) -> tuple[dict, SdfFn, np.ndarray]:
    """Draw one instance of a family: (params, sdf function, half extents (3,))."""
    if family not in FAMILIES:
        raise ValueError(f'unknown object family {family!r}; known: {sorted(FAMILIES)}')
    return FAMILIES[family](rng)


def mesh_sdf(fn: SdfFn, half: np.ndarray, config: ObjectConfig = ObjectConfig()
             ) -> tuple[np.ndarray, np.ndarray, SdfGrid]:
    """Marching cubes of fn's zero level set inside the box of half extents `half` plus margin.

    Returns o_vertices (V, 3), faces (F, 3) int64 (outward) and the sampled grid.
    """
    lo = -np.asarray(half) - config.margin_m
    extent = 2.0 * (np.asarray(half) + config.margin_m)
    spacing = np.maximum(extent / config.grid_cells, config.min_spacing_m)
    counts = np.ceil(extent / spacing).astype(int) + 1
    axes = [lo[i] + spacing[i] * np.arange(counts[i]) for i in range(3)]
    pts = np.stack(np.meshgrid(*axes, indexing='ij'), -1).reshape(-1, 3)
    values = fn(pts).reshape(counts).astype(np.float32)
    verts, faces, _, _ = measure.marching_cubes(values, 0.0, spacing=tuple(spacing))
    verts = verts + lo
    # skimage's default gradient_direction='descent' winds faces outwards for negative-inside.
    verts, faces = simplify(verts, faces, config.max_faces)
    return verts, faces.astype(np.int64), SdfGrid(lo, spacing, values)


def simplify(vertices: np.ndarray, faces: np.ndarray, max_faces: int
             ) -> tuple[np.ndarray, np.ndarray]:
    """Quadric decimation to at most max_faces triangles (unchanged if already smaller)."""
    if len(faces) <= max_faces:
        return vertices, faces
    import fast_simplification
    v, f = fast_simplification.simplify(vertices.astype(np.float64), faces.astype(np.int64),
                                        target_reduction=1.0 - max_faces / len(faces))
    return np.asarray(v, np.float64), np.asarray(f, np.int64)


def make_object(family: str, rng: np.random.Generator, object_id: str,
                config: ObjectConfig = ObjectConfig()) -> ObjectInstance:
    """One random instance of a procedural family."""
    import trimesh
    params, fn, half = sample_family_params(family, rng)
    verts, faces, grid = mesh_sdf(fn, half, config)
    watertight = bool(trimesh.Trimesh(verts, faces, process=False).is_watertight)
    return ObjectInstance(object_id, family, verts, faces, grid, watertight, params)
