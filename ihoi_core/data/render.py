"""A small CPU ray-casting renderer (Embree via embreex): smooth shading, shadows, masks, depth.

Meshes are given in the camera frame `c_` (OpenCV optical frame: x right, y down, z forward,
metres). One primary ray per sub-pixel (supersampling for anti-aliased edges), barycentric
interpolation of vertex normals (smooth shading) and of each mesh's own-frame vertex positions
(for procedural textures), wrapped-Lambert plus Blinn-Phong shading under a key light with ray-cast
shadows, a fill light and a sky/ground ambient term. Output stays linear; `compose` puts it over a
background and encodes sRGB.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ihoi_core.types import CameraIntrinsics

Texture = Callable[[np.ndarray], np.ndarray]  # (N, 3) own-frame points -> (N, 3) linear albedo


@dataclass
class SceneMesh:
    """One mesh to render."""

    c_vertices: np.ndarray  # (V, 3) camera frame, metres
    faces: np.ndarray  # (F, 3) int, outward winding
    label: int  # written to the label image (0 is background)
    texture: Texture  # albedo at own-frame points
    m_vertices: np.ndarray | None = None  # (V, 3) own-frame positions for the texture
    vertex_albedo: np.ndarray | None = None  # (V, 3) multiplies the texture (e.g. skin detail)
    specular: float = 0.1  # Blinn-Phong specular strength
    shininess: float = 20.0  # Blinn-Phong exponent
    wrap: float = 0.0  # wrapped diffuse (0 Lambert; ~0.3 looks like skin's subsurface scattering)
    c_normals: np.ndarray | None = None  # (V, 3) unit vertex normals; computed when None


@dataclass
class Lighting:
    """Lights, all directions in the camera frame pointing from the surface towards the light."""

    key_dir: np.ndarray  # (3,) unit
    key_rgb: np.ndarray  # (3,) linear intensity
    fill_dir: np.ndarray  # (3,) unit
    fill_rgb: np.ndarray  # (3,)
    sky_rgb: np.ndarray  # (3,) ambient from the up hemisphere
    ground_rgb: np.ndarray  # (3,) ambient from below
    c_up: np.ndarray = field(default_factory=lambda: np.array([0.0, -1.0, 0.0]))  # (3,) world up
    shadows: bool = True


@dataclass
class RenderOutput:
    """Linear radiance premultiplied by coverage, and the per-pixel geometry."""

    radiance: np.ndarray  # (H, W, 3) float32, linear, premultiplied by coverage
    coverage: np.ndarray  # (H, W) float32 in [0, 1], share of sub-pixels that hit a mesh
    labels: np.ndarray  # (H, W) int16, majority label (0 background)
    depth: np.ndarray  # (H, W) float32 metres along z of the nearest hit, 0 where background


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (V, 3)."""
    tri = vertices[faces]
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    idx = faces.reshape(-1)
    normals = np.stack([np.bincount(idx, np.repeat(face_n[:, k], 3), len(vertices))
                        for k in range(3)], 1)
    return normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)


def _scene(meshes: list[SceneMesh]):
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh
    scene = rtcore_scene.EmbreeScene()
    for mesh in meshes:
        TriangleMesh(scene, np.ascontiguousarray(mesh.c_vertices, np.float32),
                     np.ascontiguousarray(mesh.faces, np.int32))
    return scene


def _rays(intr: CameraIntrinsics, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Ray directions (N, 3) with z = 1 through pixel coordinates u, v (N,)."""
    return np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1)


def render(meshes: list[SceneMesh], intr: CameraIntrinsics, lighting: Lighting,
           supersample: int = 2) -> RenderOutput:
    """Ray-cast the meshes from the camera at the origin.

    One ray per pixel centre; pixels on a label boundary (silhouettes) get supersample^2
    sub-pixel rays instead, averaged: anti-aliased edges at a fraction of full supersampling.
    """
    h, w = intr.height, intr.width
    for mesh in meshes:
        if mesh.c_normals is None:
            mesh.c_normals = vertex_normals(mesh.c_vertices, mesh.faces)
    scene = _scene(meshes)
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    rad, lab, dep = _trace(scene, meshes, _rays(intr, uu.ravel(), vv.ravel()), lighting)
    radiance = rad.reshape(h, w, 3)
    labels = lab.reshape(h, w)
    depth = dep.reshape(h, w)
    coverage = (labels > 0).astype(np.float32)
    if supersample > 1:
        pad = np.pad(labels, 1, mode='edge')
        edge = ((pad[1:-1, 1:-1] != pad[:-2, 1:-1]) | (pad[1:-1, 1:-1] != pad[2:, 1:-1])
                | (pad[1:-1, 1:-1] != pad[1:-1, :-2]) | (pad[1:-1, 1:-1] != pad[1:-1, 2:]))
        ey, ex = np.nonzero(edge)
        if len(ey):
            s = supersample
            offsets = (np.arange(s) + 0.5) / s - 0.5
            ou, ov = [o.ravel() for o in np.meshgrid(offsets, offsets)]
            su = (ex[:, None] + ou[None]).ravel()
            sv = (ey[:, None] + ov[None]).ravel()
            srad, slab, _ = _trace(scene, meshes, _rays(intr, su, sv), lighting)
            radiance[ey, ex] = srad.reshape(len(ey), s * s, 3).mean(1)
            coverage[ey, ex] = (slab.reshape(len(ey), s * s) > 0).mean(1)
    return RenderOutput(radiance.astype(np.float32), coverage, labels.astype(np.int16),
                        depth.astype(np.float32))


def _trace(scene, meshes: list[SceneMesh], dirs: np.ndarray, lighting: Lighting
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shade rays from the origin: radiance (N, 3), label (N,), depth (N,) (0 where missed)."""
    hit = scene.run(np.zeros_like(dirs, np.float32), dirs.astype(np.float32), output=1)
    geom = hit['geomID']
    idx = np.flatnonzero(geom >= 0)
    radiance = np.zeros((len(dirs), 3))
    labels = np.zeros(len(dirs), np.int16)
    depth = np.zeros(len(dirs))
    if len(idx) == 0:
        return radiance, labels, depth
    t = hit['tfar'][idx].astype(np.float64)
    c_points = dirs[idx] * t[:, None]  # z component of dirs is 1: t is the depth
    depth[idx] = t
    view = -dirs[idx] / np.linalg.norm(dirs[idx], axis=1, keepdims=True)
    normals = np.zeros((len(idx), 3))
    albedo = np.zeros((len(idx), 3))
    groups = []
    for g, mesh in enumerate(meshes):
        sel = np.flatnonzero(geom[idx] == g)
        if len(sel) == 0:
            continue
        groups.append((sel, mesh))
        labels[idx[sel]] = mesh.label
        normals[sel], albedo[sel] = _surface_at(mesh, hit, idx[sel])
    flip = (normals * view).sum(1) < 0  # a surface seen from behind (open meshes)
    normals[flip] *= -1.0
    visible = (_unshadowed(scene, c_points, normals, lighting.key_dir)
               if lighting.shadows else np.ones(len(idx), bool))
    for sel, mesh in groups:
        radiance[idx[sel]] = _shade(albedo[sel], normals[sel], view[sel], mesh, lighting,
                                    visible[sel].astype(np.float64))
    return radiance, labels, depth


def _surface_at(mesh: SceneMesh, hit: dict, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Interpolated unit normals (N, 3) and albedo (N, 3) at the hits `rows` on this mesh."""
    prim = hit['primID'][rows]
    bu = hit['u'][rows][:, None].astype(np.float64)
    bv = hit['v'][rows][:, None].astype(np.float64)
    corners = mesh.faces[prim]
    bw = (1.0 - bu - bv, bu, bv)

    def interp(values):
        return sum(b * values[corners[:, k]] for k, b in enumerate(bw))
    n = interp(mesh.c_normals)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    m_src = mesh.m_vertices if mesh.m_vertices is not None else mesh.c_vertices
    albedo = mesh.texture(interp(m_src))
    if mesh.vertex_albedo is not None:
        albedo = albedo * interp(mesh.vertex_albedo)
    return n, albedo


def _shade(albedo: np.ndarray, n: np.ndarray, view: np.ndarray, mesh: SceneMesh,
           light: Lighting, key_visible: np.ndarray) -> np.ndarray:
    """Radiance (N, 3) for albedo (N, 3), normals and view directions (N, 3) towards the eye."""
    key = np.clip(((n @ light.key_dir) + mesh.wrap) / (1.0 + mesh.wrap), 0.0, None)
    fill = np.clip(n @ light.fill_dir, 0.0, None)
    half = light.key_dir[None, :] + view
    half /= np.maximum(np.linalg.norm(half, axis=1, keepdims=True), 1e-12)
    spec = np.clip((n * half).sum(1), 0.0, None) ** mesh.shininess * (n @ light.key_dir > 0)
    key, spec = key * key_visible, spec * key_visible
    up = 0.5 + 0.5 * (n @ light.c_up)
    ambient = up[:, None] * light.sky_rgb + (1.0 - up[:, None]) * light.ground_rgb
    diffuse = key[:, None] * light.key_rgb + fill[:, None] * light.fill_rgb + ambient
    return albedo * diffuse + mesh.specular * spec[:, None] * light.key_rgb


def _unshadowed(scene, c_points: np.ndarray, normals: np.ndarray,
                key_dir: np.ndarray) -> np.ndarray:
    """True where the key light is not blocked (shadow rays from slightly above the surface)."""
    facing = normals @ key_dir > 0.0
    origins = c_points + normals * 1e-4 + key_dir * 5e-4
    dirs = np.broadcast_to(key_dir, origins.shape)
    blocked = scene.run(origins.astype(np.float32), np.ascontiguousarray(dirs, np.float32))
    return facing & (np.asarray(blocked) < 0)


def compose(out: RenderOutput, background: np.ndarray, exposure: float = 1.0,
            gamma: float = 2.2) -> np.ndarray:
    """Over a linear float background (H, W, 3) in [0, 1]; returns sRGB-ish uint8 (H, W, 3)."""
    linear = out.radiance * exposure + background * (1.0 - out.coverage[..., None])
    encoded = np.clip(linear, 0.0, 1.0) ** (1.0 / gamma)
    return (encoded * 255.0 + 0.5).astype(np.uint8)


def solid(rgb) -> Texture:
    """A uniform albedo texture."""
    rgb = np.asarray(rgb, np.float64)
    return lambda points: np.broadcast_to(rgb, points.shape).copy()
