"""Object reconstruction metrics, all in the camera frame, as in the paper.

- Surface samples: 10,000 points drawn uniformly by area on the predicted mesh; the ground truth is
  the dataset's object surface points (w_surface mapped to the camera by the true c_T_w), at most
  10,000 of them drawn at random.
- F-score at tau (5 mm, 10 mm): precision = share of predicted points within tau of a true point,
  recall = share of true points within tau of a predicted point, F = 2 P R / (P + R) (0 if both 0).
- Chamfer distance (mm): the symmetric mean of unsquared nearest-neighbour distances,
  CD = (mean_p min_q |p - q| + mean_q min_p |p - q|) / 2, in millimetres (not squared, not summed).
- Intersection volume (cm^3): volume inside both the hand mesh and the object mesh, counted on a
  1 mm voxel grid over the overlap of their bounding boxes; a voxel centre is inside a closed mesh
  when a ray from it along -z crosses the surface an odd number of times (exact at the centres).
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

F_THRESHOLDS_M = (0.005, 0.010)


def sample_surface(vertices: np.ndarray, faces: np.ndarray, count: int,
                   rng: np.random.Generator) -> np.ndarray:
    """(count, 3) points uniform by area on a triangle mesh."""
    tri = vertices[faces].astype(np.float64)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if area.sum() <= 0:
        raise ValueError('mesh has no area')
    ids = rng.choice(len(faces), size=count, p=area / area.sum())
    r1, r2 = rng.random(count), rng.random(count)
    s = np.sqrt(r1)
    a, b, c = tri[ids, 0], tri[ids, 1], tri[ids, 2]
    return (1 - s)[:, None] * a + (s * (1 - r2))[:, None] * b + (s * r2)[:, None] * c


def nearest_distances(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """(N,) distance from each src point to its nearest dst point."""
    return cKDTree(dst).query(src, k=1)[0]


def fscore(d_pred_to_true: np.ndarray, d_true_to_pred: np.ndarray,
           threshold: float) -> tuple[float, float, float]:
    """(F, precision, recall) at threshold from the two nearest-distance arrays."""
    precision = float((d_pred_to_true < threshold).mean())
    recall = float((d_true_to_pred < threshold).mean())
    f = 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)
    return f, precision, recall


def chamfer_mm(d_pred_to_true: np.ndarray, d_true_to_pred: np.ndarray) -> float:
    """Symmetric mean of unsquared nearest distances (metres in), millimetres out."""
    return 1000.0 * 0.5 * (float(d_pred_to_true.mean()) + float(d_true_to_pred.mean()))


def point_metrics(c_pred: np.ndarray, c_true: np.ndarray) -> dict[str, float]:
    """{'f5', 'f10', 'chamfer_mm'} of two point sets (N, 3), (M, 3) in metres."""
    d_pt, d_tp = nearest_distances(c_pred, c_true), nearest_distances(c_true, c_pred)
    f5, f10 = (fscore(d_pt, d_tp, t)[0] for t in F_THRESHOLDS_M)
    return {'f5': f5, 'f10': f10, 'chamfer_mm': chamfer_mm(d_pt, d_tp)}


def solid_voxels(vertices: np.ndarray, faces: np.ndarray, origin: np.ndarray, pitch: float,
                 shape: tuple[int, int, int]) -> np.ndarray:
    """Inside test of a closed mesh at voxel centres origin + (i + 0.5) pitch, by ray parity.

    Returns a bool array of `shape`. Each triangle is rasterized over the voxel columns (x, y)
    its projection covers; each crossing toggles the inside state of the voxels above it.
    """
    nx, ny, nz = shape
    tri = vertices[faces].astype(np.float64) - origin
    # Columns sit a tiny irrational fraction off the voxel centres so that no ray passes exactly
    # through a mesh vertex or edge of a mesh built on a regular grid.
    jitter = pitch * 1e-4 * np.array([np.sqrt(2) - 1, np.sqrt(3) - 1])
    lo = np.ceil((tri[:, :, :2].min(1) - jitter) / pitch - 0.5).astype(np.int64)
    hi = np.floor((tri[:, :, :2].max(1) - jitter) / pitch - 0.5).astype(np.int64)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, np.array([nx - 1, ny - 1]))
    span = np.maximum(hi - lo + 1, 0)
    counts = span[:, 0] * span[:, 1]
    crossings = np.zeros((nx, ny, nz + 1), np.int32)
    if counts.sum() == 0:
        return np.zeros(shape, bool)
    tid = np.repeat(np.arange(len(tri)), counts)
    local = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    ix = lo[tid, 0] + local % np.maximum(span[tid, 0], 1)
    iy = lo[tid, 1] + local // np.maximum(span[tid, 0], 1)
    px = (ix + 0.5) * pitch + jitter[0]
    py = (iy + 0.5) * pitch + jitter[1]
    a, b, c = tri[tid, 0], tri[tid, 1], tri[tid, 2]
    # Barycentric coordinates of (px, py) in the triangle's xy projection.
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    ok = np.abs(det) > 1e-18
    det = np.where(ok, det, 1.0)
    w1 = ((px - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (py - a[:, 1])) / det
    w2 = ((b[:, 0] - a[:, 0]) * (py - a[:, 1]) - (px - a[:, 0]) * (b[:, 1] - a[:, 1])) / det
    hit = ok & (w1 >= 0) & (w2 >= 0) & (w1 + w2 <= 1)
    z = a[:, 2] + w1 * (b[:, 2] - a[:, 2]) + w2 * (c[:, 2] - a[:, 2])
    kz = np.clip(np.ceil(z / pitch - 0.5), 0, nz).astype(np.int64)  # first voxel centre above
    np.add.at(crossings, (ix[hit], iy[hit], kz[hit]), 1)
    return (np.cumsum(crossings, axis=2)[:, :, :nz] % 2) == 1


def intersection_volume_cm3(vertices_a: np.ndarray, faces_a: np.ndarray, vertices_b: np.ndarray,
                            faces_b: np.ndarray, pitch: float = 0.001) -> float:
    """Volume inside both closed meshes (metres in), cm^3 out."""
    lo = np.maximum(vertices_a.min(0), vertices_b.min(0))
    hi = np.minimum(vertices_a.max(0), vertices_b.max(0))
    if np.any(hi <= lo):
        return 0.0
    shape = tuple(int(v) for v in np.ceil((hi - lo) / pitch))
    inside_a = solid_voxels(vertices_a, faces_a, lo, pitch, shape)
    if not inside_a.any():
        return 0.0
    inside_b = solid_voxels(vertices_b, faces_b, lo, pitch, shape)
    return float((inside_a & inside_b).sum()) * pitch ** 3 * 1e6
