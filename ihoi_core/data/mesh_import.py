"""Import the user's own object meshes (.obj, .ply, .stl, .glb/.gltf, .off) for data generation.

Unit rule (`units='auto'`, the default): let L be the longest side of the mesh's bounding box in
file units. The first of metres, centimetres, millimetres (factor 1, 0.01, 0.001) that puts L in
[1.5 cm, 30 cm] is taken; if none does, the mesh is rescaled so that L = 12 cm (and the manifest
says so). `units='m'|'cm'|'mm'` forces a factor, `'keep'` keeps the numbers as metres; both reject
meshes whose size then falls outside [1 cm, 40 cm]. Every mesh is centred on its bounding box.

Real scans are often not watertight. Seam vertices are merged, degenerate faces dropped, and
inside/outside comes from generalized winding numbers (sdf_labels.MeshSDF). A mesh is rejected,
with the reason printed and written to the manifest, when it cannot be loaded, has no triangles,
encloses (almost) no volume (a sheet or a point cloud), or is so open that the winding number is
ambiguous (between 0.2 and 0.8) at more than 10% of random points in its bounding box.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ihoi_core.data.objects import ObjectInstance, SdfGrid, simplify
from ihoi_core.data.sdf_labels import MeshSDF

MESH_SUFFIXES = ('.obj', '.ply', '.stl', '.glb', '.gltf', '.off')
UNIT_FACTORS = {'m': 1.0, 'cm': 0.01, 'mm': 0.001, 'keep': 1.0}


@dataclass(frozen=True)
class ImportConfig:
    """How user meshes are normalized and checked."""

    units: str = 'auto'  # 'auto' (rule in the module docstring), 'm', 'cm', 'mm' or 'keep'
    auto_range_m: tuple[float, float] = (0.015, 0.30)  # accepted longest side for 'auto'
    fallback_size_m: float = 0.12  # longest side after rescaling when no unit fits
    forced_range_m: tuple[float, float] = (0.01, 0.40)  # accepted longest side otherwise
    max_faces: int = 10000  # larger meshes are simplified
    max_ambiguous: float = 0.10  # largest share of box points with an undecided winding number
    min_inside: float = 0.005  # smallest share of box points inside (rejects sheets)
    grid_cells: int = 40  # cells of the closer's SDF grid along the longest side
    max_spacing_m: float = 0.0025  # ... but no coarser than this, so thin walls stay inside
    margin_m: float = 0.015  # grid margin around the mesh


@dataclass
class ImportReport:
    """What happened to one file."""

    path: str
    accepted: bool
    reason: str  # why rejected, or how it was scaled
    scale: float  # file units -> metres factor applied


def find_meshes(folder: Path) -> list[Path]:
    """Mesh files under folder (recursive), sorted for determinism."""
    return sorted(p for p in Path(folder).rglob('*') if p.suffix.lower() in MESH_SUFFIXES)


def _load(path: Path) -> tuple[np.ndarray, np.ndarray]:
    import trimesh
    loaded = trimesh.load(str(path), force='mesh', process=False)
    if not isinstance(loaded, trimesh.Trimesh):
        raise ValueError(f'no triangle mesh in the file ({type(loaded).__name__})')
    loaded.merge_vertices(merge_tex=True, merge_norm=True)
    loaded.update_faces(loaded.nondegenerate_faces())
    loaded.remove_unreferenced_vertices()
    return np.asarray(loaded.vertices, np.float64), np.asarray(loaded.faces, np.int64)


def _unit_factor(longest: float, config: ImportConfig) -> tuple[float, str]:
    if config.units != 'auto':
        if config.units not in UNIT_FACTORS:
            raise ValueError(f'units must be auto, m, cm, mm or keep, got {config.units!r}')
        return UNIT_FACTORS[config.units], f'units {config.units}'
    lo, hi = config.auto_range_m
    for name in ('m', 'cm', 'mm'):
        if lo <= longest * UNIT_FACTORS[name] <= hi:
            return UNIT_FACTORS[name], f'auto: read as {name}'
    return config.fallback_size_m / longest, \
        f'auto: no unit fits a {longest:g}-unit mesh, rescaled to {config.fallback_size_m} m'


def check_solid(sdf: MeshSDF, rng: np.random.Generator, config: ImportConfig) -> str | None:
    """None if winding numbers give a clear inside, else the reason for rejection."""
    lo, hi = sdf.vertices.min(0), sdf.vertices.max(0)
    pad = 0.05 * (hi - lo)
    points = rng.uniform(lo - pad, hi + pad, size=(4000, 3))
    w = sdf.winding_number(points)
    ambiguous = float(np.mean((w > 0.2) & (w < 0.8)))
    inside = float(np.mean(w > 0.5))
    if ambiguous > config.max_ambiguous:
        return f'too open: winding number undecided at {ambiguous:.0%} of box points'
    if inside < config.min_inside:
        return f'encloses no volume ({inside:.1%} of box points inside)'
    return None


def exact_grid(sdf: MeshSDF, config: ImportConfig) -> SdfGrid:
    """The exact SDF sampled on a grid around the mesh, for the grasp closer."""
    lo = sdf.vertices.min(0) - config.margin_m
    extent = sdf.vertices.max(0) + config.margin_m - lo
    spacing = np.full(3, min(extent.max() / config.grid_cells, config.max_spacing_m))
    counts = np.ceil(extent / spacing).astype(int) + 1
    axes = [lo[i] + spacing[i] * np.arange(counts[i]) for i in range(3)]
    pts = np.stack(np.meshgrid(*axes, indexing='ij'), -1).reshape(-1, 3)
    return SdfGrid(lo, spacing, sdf(pts).reshape(counts).astype(np.float32))


def import_mesh(path: Path, object_id: str, config: ImportConfig = ImportConfig()
                ) -> tuple[ObjectInstance | None, ImportReport]:
    """Load, normalize and check one mesh file."""
    try:
        vertices, faces = _load(path)
    except Exception as exc:  # noqa: BLE001 (any loader failure rejects the file)
        return None, ImportReport(str(path), False, f'cannot load: {exc}', 0.0)
    if len(faces) < 4:
        return None, ImportReport(str(path), False, f'only {len(faces)} triangles', 0.0)
    longest = float((vertices.max(0) - vertices.min(0)).max())
    if not np.isfinite(longest) or longest <= 0.0:
        return None, ImportReport(str(path), False, 'degenerate bounding box', 0.0)
    factor, how = _unit_factor(longest, config)
    size = longest * factor
    lo, hi = config.forced_range_m
    if config.units != 'auto' and not lo <= size <= hi:
        return None, ImportReport(str(path), False,
                                  f'{size * 100:.1f} cm across with {how}: outside '
                                  f'[{lo * 100:g}, {hi * 100:g}] cm', factor)
    vertices = vertices * factor
    vertices = vertices - (vertices.max(0) + vertices.min(0)) / 2.0
    vertices, faces = simplify(vertices, faces, config.max_faces)
    sdf = MeshSDF(vertices, faces)
    seed = int.from_bytes(Path(path).name.encode()[:8].ljust(8, b'\0'), 'little')
    problem = check_solid(sdf, np.random.default_rng(seed), config)
    if problem is not None:
        return None, ImportReport(str(path), False, problem, factor)
    import trimesh
    watertight = bool(trimesh.Trimesh(vertices, faces, process=False).is_watertight)
    obj = ObjectInstance(object_id, 'user', vertices, faces, exact_grid(sdf, config), watertight,
                         {'file': Path(path).name, 'scale': factor, 'rule': how})
    return obj, ImportReport(str(path), True, how, factor)


def import_folder(folder: Path, config: ImportConfig = ImportConfig()
                  ) -> tuple[list[ObjectInstance], list[ImportReport]]:
    """Every mesh under folder; object ids are 'user_' + the file stem (made unique)."""
    objects, reports, seen = [], [], set()
    for path in find_meshes(folder):
        stem = 'user_' + ''.join(c if c.isalnum() or c in '-_' else '_' for c in path.stem)
        object_id, k = stem, 1
        while object_id in seen:
            k += 1
            object_id = f'{stem}_{k}'
        seen.add(object_id)
        obj, report = import_mesh(path, object_id, config)
        reports.append(report)
        if obj is not None:
            objects.append(obj)
    return objects, reports
