"""Grasp synthesis: pose the project's hand around an object, close the fingers, keep good grasps.

Five grasp types, each a *synergy* (an open pre-shape, a closed target and the fingers that
close) plus a placement rule that depends on the object's geometry:
  power_wrap       an axis of the object with a narrow cross-section lies across the palm; all
                   fingers and the thumb wrap around it (bottles, handles, cans, sticks);
  precision_pinch  thumb pad and index pad on an antipodal pair of the object's surface;
  tripod           thumb against index and middle pads (small objects, pens);
  lateral          the thumb pad presses a thin part against the side of the curled index (keys,
                   cards, phones);
  flat_palm        the palm lies on a flat part of a large object, fingers draped over it.
The type is drawn with weights from the object's size and shape (a pinch for a pen, a wrap for a
bottle), the wrist approach direction from the object's geometry and random rolls and tilts.

Closing (as GraspIt's auto-grasp): every closing joint moves from the pre-shape to its target in
steps; a step that makes a segment penetrate is undone and halved; when a segment touches the
object the joints proximal to it stop and the distal ones keep closing, so fingers wrap.
The fast grid SDF drives the closer; the final check uses the exact mesh SDF on every hand vertex:
penetration depth, parts in contact and reach decide acceptance (GraspConfig).
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from ihoi_core.data.hand_geometry import PARTS, HandGeometry
from ihoi_core.data.objects import ObjectInstance
from ihoi_core.data.sdf_labels import MeshSDF, sample_surface
from ihoi_core.frames import wrist_to_normalized
from ihoi_core.geometry import invert_transform, rot_x, rot_z, transform_points
from ihoi_core.hand_model import FINGERS, articulation_limits

GRASP_TYPES = ('power_wrap', 'precision_pinch', 'tripod', 'lateral', 'flat_palm')
PALM_Z = -0.016  # palm skin surface, wrist frame z at scale 1 (hand_mesh: box + rounding)


@dataclass(frozen=True)
class GraspConfig:
    """Acceptance criteria and search settings of the grasp synthesizer."""

    max_penetration_m: float = 0.004  # deepest hand vertex inside the object (exact SDF)
    contact_m: float = 0.003  # a part touches the object when a vertex is within this distance
    stop_gap_m: float = 0.0012  # the closer stops a segment at this gap (grid SDF)
    min_in_box: float = 0.4  # share of the object surface inside the normalized hand box
    max_palm_distance_m: float = 0.10  # object's closest point to the palm centre (reach)
    scale_range: tuple[float, float] = (0.85, 1.1)  # hand scale drawn per grasp
    attempts: int = 6  # placements tried per requested grasp before giving up
    joint_noise: float = 0.12  # radians of random variation added to synergy targets
    closing_steps: int = 10  # initial steps from pre-shape to target


# Contacts each type needs: (required parts, minimum number of parts in contact).
REQUIRED_CONTACTS = {
    'power_wrap': (('thumb',), 3),
    'precision_pinch': (('thumb', 'index'), 2),
    'tripod': (('thumb', 'index', 'middle'), 3),
    'lateral': (('thumb', 'index'), 2),
    'flat_palm': (('palm',), 3),
}


@dataclass
class Grasp:
    """One accepted (or evaluated) grasp, right hand."""

    grasp_type: str
    articulation: np.ndarray  # (15, 3) radians
    scale: float
    w_T_o: np.ndarray  # (4, 4) object frame -> wrist frame
    penetration_m: float  # deepest hand vertex inside the object (exact), >= 0
    part_distance_m: dict[str, float]  # PARTS -> closest signed distance of that part
    in_box: float  # share of object surface inside the normalized box
    contacts: list[str]  # parts within GraspConfig.contact_m of the object
    reason: str = 'ok'  # why rejected, or 'ok'


@dataclass
class GraspStats:
    """Acceptance statistics, summed over attempts."""

    attempts: Counter = field(default_factory=Counter)  # per grasp type
    accepted: Counter = field(default_factory=Counter)  # per grasp type
    rejected: Counter = field(default_factory=Counter)  # per reason
    penetration_mm: list = field(default_factory=list)  # accepted grasps
    contacts: list = field(default_factory=list)  # parts in contact per accepted grasp

    def merge(self, other: 'GraspStats') -> None:
        self.attempts.update(other.attempts)
        self.accepted.update(other.accepted)
        self.rejected.update(other.rejected)
        self.penetration_mm.extend(other.penetration_mm)
        self.contacts.extend(other.contacts)

    def to_dict(self) -> dict:
        total = sum(self.attempts.values())
        pen = np.array(self.penetration_mm) if self.penetration_mm else np.zeros(1)
        return {
            'attempts': dict(self.attempts), 'accepted': dict(self.accepted),
            'acceptance_rate': sum(self.accepted.values()) / max(total, 1),
            'rejected_by_reason': dict(self.rejected),
            'penetration_mm_median': float(np.median(pen)),
            'penetration_mm_p95': float(np.percentile(pen, 95)),
            'parts_in_contact_mean': float(np.mean(self.contacts)) if self.contacts else 0.0,
        }


def _synergy(open_: dict, closed: dict) -> tuple[np.ndarray, np.ndarray]:
    """Articulations (15, 3) from {joint index: (x, y, z)}; unset joints are zero."""
    a, b = np.zeros((15, 3)), np.zeros((15, 3))
    for j, v in open_.items():
        a[j] = v
    for j, v in closed.items():
        b[j] = v
    return a, b


def _finger(base: int, mcp, pip, dip, spread=0.0) -> dict:
    return {base: (0.0, mcp, spread), base + 1: (0.0, pip, 0.0), base + 2: (0.0, dip, 0.0)}


_IDX, _MID, _PNK, _RNG, _THB = 0, 3, 6, 9, 12  # first articulation row of each finger
_CURLED = (1.3, 1.6, 1.0)  # fingers tucked away in precision grasps


def synergies(rng: np.random.Generator) -> dict:
    """Per type: (open articulation, closed target), each (15, 3). Random variants."""
    relaxed = rng.uniform() < 0.4  # precision grasps with the other fingers relaxed, not curled
    tuck = (0.35, 0.45, 0.25) if relaxed else _CURLED
    syn = {}
    o, c = {}, {}
    for base, spread in ((_IDX, 0.05), (_MID, 0.0), (_RNG, -0.05), (_PNK, -0.12)):
        o.update(_finger(base, 0.05, 0.1, 0.05, spread))
        c.update(_finger(base, 1.55, 1.85, 1.3, spread * 0.5))
    o.update({_THB: (0.0, -0.4, -0.1), _THB + 1: (0.0, 0.0, 0.0), _THB + 2: (0.0, 0.0, 0.0)})
    c.update({_THB: (0.0, 0.9, -0.3), _THB + 1: (0.0, 0.7, 0.0), _THB + 2: (0.0, 1.2, 0.0)})
    syn['power_wrap'] = _synergy(o, c)
    o, c = {}, {}
    o.update(_finger(_IDX, 0.15, 0.15, 0.05, 0.0))
    c.update(_finger(_IDX, 1.2, 1.3, 0.8, 0.0))
    for base in (_MID, _RNG, _PNK):
        o.update(_finger(base, *(np.array(tuck) * 0.6)))
        c.update(_finger(base, *tuck))
    o.update({_THB: (0.0, -0.3, 0.3)})
    c.update({_THB: (0.0, 0.6, -0.3), _THB + 1: (0.0, 0.5, 0.0), _THB + 2: (0.0, 0.6, 0.0)})
    syn['precision_pinch'] = _synergy(o, c)
    o, c = {}, {}
    o.update(_finger(_IDX, 0.15, 0.15, 0.05, 0.0))
    o.update(_finger(_MID, 0.15, 0.15, 0.05, 0.0))
    c.update(_finger(_IDX, 1.2, 1.3, 0.8, -0.1))
    c.update(_finger(_MID, 1.2, 1.3, 0.8, 0.1))
    for base in (_RNG, _PNK):
        o.update(_finger(base, *(np.array(tuck) * 0.6)))
        c.update(_finger(base, *tuck))
    o.update({_THB: (0.0, -0.3, 0.3)})
    c.update({_THB: (-0.3, 0.6, 0.0), _THB + 1: (0.0, 0.5, 0.0), _THB + 2: (0.0, 0.6, 0.0)})
    syn['tripod'] = _synergy(o, c)
    o, c = {}, {}
    o.update(_finger(_IDX, 0.9, 1.4, 0.9))
    c.update(_finger(_IDX, 1.0, 1.5, 1.0))
    for base in (_MID, _RNG, _PNK):
        o.update(_finger(base, 1.0, 1.3, 0.8))
        c.update(_finger(base, *_CURLED))
    o.update({_THB: (0.0, -0.3, 0.5)})
    c.update({_THB: (0.0, 0.0, -0.6), _THB + 1: (0.0, 0.6, 0.0), _THB + 2: (0.0, 0.6, 0.0)})
    syn['lateral'] = _synergy(o, c)
    o, c = {}, {}
    for base, spread in ((_IDX, 0.08), (_MID, 0.0), (_RNG, -0.08), (_PNK, -0.18)):
        o.update(_finger(base, -0.1, 0.0, 0.0, spread))
        c.update(_finger(base, 0.9, 0.9, 0.6, spread))
    o.update({_THB: (0.0, -0.4, -0.25)})
    c.update({_THB: (0.0, 0.5, 0.1), _THB + 1: (0.0, 0.4, 0.0), _THB + 2: (0.0, 0.5, 0.0)})
    syn['flat_palm'] = _synergy(o, c)
    return syn


class ObjectGeometry:
    """Queries on one object used by placement: exact SDF, rays, principal axes, surface."""

    def __init__(self, obj: ObjectInstance, rng: np.random.Generator):
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh
        self.obj = obj
        self.sdf = MeshSDF(obj.o_vertices, obj.faces, obj.watertight)
        self._scene = rtcore_scene.EmbreeScene()
        TriangleMesh(self._scene, obj.o_vertices.astype(np.float32), obj.faces.astype(np.int32))
        self.surface, self.normals = sample_surface(rng, obj.o_vertices, obj.faces, 2048)
        self.centroid = self.surface.mean(0)
        centred = self.surface - self.centroid
        _, _, vt = np.linalg.svd(centred, full_matrices=False)
        self.axes = vt  # (3, 3) rows: principal directions, largest spread first
        proj = centred @ vt.T
        self.extents = proj.max(0) - proj.min(0)  # along each principal axis

    def occluder(self, w_T_o: np.ndarray):
        """A callable (w_eye (3,), w_points (N, 3)) -> (N,) bool: the object blocks the line of
        sight from the eye to each point (hit more than 5 mm before reaching it)."""
        o_T_w = invert_transform(w_T_o)

        def occluded(w_eye: np.ndarray, w_points: np.ndarray) -> np.ndarray:
            o_eye = transform_points(o_T_w, w_eye[None])[0]
            o_pts = transform_points(o_T_w, w_points)
            ray = o_pts - o_eye
            dist = np.linalg.norm(ray, axis=1)
            t, _ = self.ray_hits(np.broadcast_to(o_eye, ray.shape), ray / dist[:, None])
            return t < dist - 0.005
        return occluded

    def ray_hits(self, origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance to the first hit (inf if none) and its unit geometric normal (N, 3)."""
        out = self._scene.run(origins.astype(np.float32), dirs.astype(np.float32), output=1)
        t = np.where(out['geomID'] >= 0, out['tfar'], np.inf).astype(np.float64)
        ng = out['Ng'].astype(np.float64)
        ng /= np.maximum(np.linalg.norm(ng, axis=1, keepdims=True), 1e-12)
        return t, ng


def type_weights(geo: ObjectGeometry, scale: float) -> dict[str, float]:
    """How likely each grasp type is for this object (sorted extents e1 <= e2 <= e3)."""
    e1, e2, e3 = np.sort(geo.extents) / scale
    w = {
        'power_wrap': (1.0 + 1.5 * (e3 / max(e2, 1e-6) > 1.6)) * (e2 <= 0.10) * (e3 >= 0.035),
        'precision_pinch': (1.0 + 1.5 * (e3 <= 0.07)) * (e1 <= 0.06),
        'tripod': (0.7 + 0.8 * (e3 <= 0.07)) * (e1 <= 0.06) * (e2 <= 0.09),
        'lateral': 1.2 * (e1 <= 0.025) * (e2 <= 0.12),
        'flat_palm': 1.5 * (e2 >= 0.085),
    }
    return {k: float(v) for k, v in w.items()}


def _frame(primary: np.ndarray, secondary: np.ndarray) -> np.ndarray:
    """Orthonormal 3x3 with columns primary, secondary (orthogonalized), their cross product."""
    a = primary / np.linalg.norm(primary)
    b = secondary - a * (a @ secondary)
    b /= np.linalg.norm(b)
    return np.stack([a, b, np.cross(a, b)], 1)


def _align(o_point, o_dir, o_dir2, w_point, w_dir, w_dir2) -> np.ndarray:
    """w_T_o taking o_point -> w_point, o_dir -> w_dir and o_dir2 towards w_dir2."""
    rot = _frame(w_dir, w_dir2) @ _frame(o_dir, o_dir2).T
    out = np.eye(4)
    out[:3, :3] = rot
    out[:3, 3] = w_point - rot @ o_point
    return out


def _perpendicular(v: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A random unit vector perpendicular to v."""
    r = rng.normal(size=3)
    r -= v * (r @ v) / (v @ v)
    return r / np.linalg.norm(r)


def _hand_gap(geo: ObjectGeometry, w_T_o: np.ndarray, w_vertices: np.ndarray) -> np.ndarray:
    """Grid SDF of the object at hand vertices (..., V, 3) -> (..., V)."""
    o_T_w = invert_transform(w_T_o)
    shape = w_vertices.shape[:-1]
    return geo.obj.grid(transform_points(o_T_w, w_vertices.reshape(-1, 3))).reshape(shape)


def _approach(geo: ObjectGeometry, w_T_o: np.ndarray, w_vertices: np.ndarray,
              w_dir: np.ndarray, gap: float) -> np.ndarray | None:
    """Slide the object along w_dir (into the hand) from 10 cm away until its first contact
    with w_vertices (N, 3) is `gap` away. None if blocked from the start or it never touches."""
    base = transform_points(invert_transform(w_T_o), w_vertices)
    o_dir = w_T_o[:3, :3].T @ w_dir  # moving the object by +s w_dir moves the hand by -s o_dir

    def min_gap(s):
        return geo.obj.grid(base - s * o_dir).min()
    shifts = np.arange(-0.10, 0.0501, 0.005)
    values = np.array([min_gap(s) for s in shifts])
    blocked = np.flatnonzero(values <= gap)
    if len(blocked) == 0 or blocked[0] == 0:
        return None
    lo, hi = shifts[blocked[0] - 1], shifts[blocked[0]]
    for _ in range(10):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if min_gap(mid) > gap else (lo, mid)
    out = w_T_o.copy()
    out[:3, 3] += lo * w_dir
    return out


def close_hand(geom: HandGeometry, geo: ObjectGeometry, w_T_o: np.ndarray, open_: np.ndarray,
               closed: np.ndarray, scale: float, config: GraspConfig) -> np.ndarray:
    """Close the fingers from `open_` towards `closed` (15, 3) until they touch the object."""
    t = np.zeros(15)
    step = np.full(15, 1.0 / config.closing_steps)
    moving = np.ones(15, bool)
    lower, upper = articulation_limits()
    o_T_w = invert_transform(w_T_o)
    seg_ids = [[geom.coarse_segments[(finger, k)] for k in range(3)] for finger in FINGERS]
    for _ in range(80):
        if not moving.any():
            break
        t_try = np.minimum(t + step * moving, 1.0)
        art = np.clip(open_ + t_try[:, None] * (closed - open_), lower, upper)
        w_vertices = geom.pose(art, scale, geom.coarse_ids)
        d = geo.obj.grid(transform_points(o_T_w, w_vertices))
        for f in range(5):
            rows = slice(3 * f, 3 * f + 3)
            fm = moving[rows]
            if not fm.any():
                continue
            seg_min = np.array([d[ids].min() if len(ids) else np.inf for ids in seg_ids[f]])
            hit = np.flatnonzero(seg_min < 0.0)
            touch = np.flatnonzero(seg_min < config.stop_gap_m)
            if len(hit):  # penetrating: undo the joints up to the deepest hit segment, halve
                k = hit.max()
                js = np.arange(3 * f, 3 * f + k + 1)
                js = js[moving[js]]
                step[js] *= 0.5
                frozen = js[step[js] < 1.0 / 256]
                moving[frozen] = False
                keep = np.arange(3 * f + k + 1, 3 * f + 3)
                t[keep] = t_try[keep]
                continue
            t[rows] = t_try[rows]
            if len(touch):  # touching: the joints proximal to the touching segment stop
                moving[3 * f:3 * f + touch.max() + 1] = False
        moving &= t < 1.0
    return np.clip(open_ + t[:, None] * (closed - open_), lower, upper)


def evaluate(geom: HandGeometry, geo: ObjectGeometry, grasp_type: str, articulation: np.ndarray,
             scale: float, w_T_o: np.ndarray, config: GraspConfig) -> Grasp:
    """Exact-SDF check of one grasp against the acceptance criteria."""
    w_vertices = geom.pose(articulation, scale)
    o_vertices = transform_points(invert_transform(w_T_o), w_vertices)
    d = geo.obj.grid(o_vertices)  # an upper bound outside the grid, close near the surface
    near = d < 0.01
    d[near] = geo.sdf(o_vertices[near])  # exact where it matters
    part = {p: float(d[geom.part_vertices[p]].min()) for p in PARTS}
    penetration = float(max(0.0, -d.min()))
    w_surface = transform_points(w_T_o, geo.surface)
    in_box = float(np.mean(np.all(np.abs(wrist_to_normalized(w_surface)) <= 1.0, axis=1)))
    touching = [p for p, v in part.items() if v <= config.contact_m]
    grasp = Grasp(grasp_type, articulation, scale, w_T_o, penetration, part, in_box, touching)
    required, count = REQUIRED_CONTACTS[grasp_type]
    palm_centre = np.array([0.05, 0.0, PALM_Z]) * scale
    palm_dist = float(np.linalg.norm(w_surface - palm_centre, axis=1).min())
    if penetration > config.max_penetration_m:
        grasp.reason = 'penetration'
    elif not all(p in touching for p in required):
        grasp.reason = 'missing required contact'
    elif len(touching) < count:
        grasp.reason = 'too few contacts'
    elif in_box < config.min_in_box or palm_dist > config.max_palm_distance_m:
        grasp.reason = 'out of reach'
    return grasp


def _place_power(geo: ObjectGeometry, rng: np.random.Generator, scale: float) -> np.ndarray | None:
    """Object axis with a narrow cross-section across the palm, surface touching the palm."""
    weights = geo.extents / geo.extents.sum()
    axis_id = rng.choice(3, p=weights ** 2 / (weights ** 2).sum())
    axis = geo.axes[axis_id]
    half = geo.extents[axis_id] / 2
    along = geo.centroid + axis * rng.uniform(-0.7, 0.7) * half
    d_o = _perpendicular(axis, rng)
    # Cross-section along d_o through the axis: rays from outside towards the axis, both sides.
    far = 0.5
    t, _ = geo.ray_hits(np.stack([along + far * d_o, along - far * d_o]),
                        np.stack([-d_o, d_o]))
    if not np.all(np.isfinite(t)):
        return None
    width = 2 * far - t.sum()
    if width > 0.10 * scale or width < 0.006:
        return None
    o_contact = along + (far - t[0]) * d_o
    tilt = rot_z(rng.uniform(-0.4, 0.4)) @ rot_x(rng.uniform(-0.2, 0.2))
    w_axis = tilt @ np.array([0.0, rng.choice([-1.0, 1.0]), 0.0])
    w_contact = np.array([rng.uniform(0.045, 0.07), rng.uniform(-0.01, 0.01), PALM_Z]) * scale
    return _align(o_contact, d_o, axis, w_contact, np.array([0.0, 0.0, 1.0]), w_axis)


def _place_flat(geo: ObjectGeometry, rng: np.random.Generator, scale: float) -> np.ndarray | None:
    """Palm centre on a flat-ish surface point, palm normal against the surface normal."""
    k = rng.integers(0, len(geo.surface), size=32)
    best, best_err = None, np.inf
    for i in k:
        p, n = geo.surface[i], geo.normals[i]
        tang = _perpendicular(n, rng)
        bit = np.cross(n, tang)
        probes = p + 0.03 * scale * np.stack([tang, -tang, bit, -bit])
        err = np.abs(geo.obj.grid(probes)).max()
        if err < best_err:
            best, best_err = (p, n, tang), err
    if best is None or best_err > 0.01:
        return None
    p, n, tang = best
    w_point = np.array([0.05 + rng.uniform(-0.01, 0.01), rng.uniform(-0.01, 0.01), PALM_Z]) * scale
    roll = rng.uniform(0, 2 * np.pi)
    return _align(p, n, tang, w_point, np.array([0.0, 0.0, 1.0]),
                  np.array([np.cos(roll), np.sin(roll), 0.0]))


_OPPOSING_ANCHOR = {'precision_pinch': ('index_pad',), 'tripod': ('index_pad', 'middle_pad'),
                    'lateral': ('index_side',)}
_WIDTH_RANGE = {'precision_pinch': (0.004, 0.07), 'tripod': (0.008, 0.07),
                'lateral': (0.002, 0.03)}


def _place_opposition(geom: HandGeometry, geo: ObjectGeometry, rng: np.random.Generator,
                      grasp_type: str, open_: np.ndarray, closed: np.ndarray,
                      scale: float) -> np.ndarray | None:
    """An antipodal pair of the object between the thumb pad and the opposing anchor."""
    lo, hi = _WIDTH_RANGE[grasp_type]
    idx = rng.integers(0, len(geo.surface), size=64)
    s, n = geo.surface[idx], geo.normals[idx]
    t, n_exit = geo.ray_hits(s - 1e-4 * n, -n)
    # Antipodal: the exit normal is (anti)parallel to the entry normal (abs: any winding).
    ok = np.isfinite(t) & (t >= lo * scale) & (t <= hi * scale) & \
        (np.abs((n * n_exit).sum(1)) > 0.7)
    if not ok.any():
        return None
    # Prefer sites far from the centroid (edges, rims, ends): fingers reach them.
    far = np.linalg.norm(s - geo.centroid, axis=1) * ok
    pick = rng.choice(len(idx), p=far ** 2 / (far ** 2).sum())
    o_thumb, width = s[pick], t[pick]
    o_other = o_thumb - width * n[pick]
    # Along the closing trajectory, where the anchors are `width` apart.
    ts = np.linspace(0.0, 1.0, 21)
    arts = open_[None] + ts[:, None, None] * (closed - open_)[None]
    names = ('thumb_pad',) + _OPPOSING_ANCHOR[grasp_type]
    ids = [geom.anchors[a] for a in names]
    w_v = geom.pose(arts, scale, np.concatenate(ids))  # only the anchor vertices
    starts = np.cumsum([0] + [len(i) for i in ids])
    means = [w_v[:, starts[k]:starts[k + 1]].mean(1) for k in range(len(names))]
    thumb, other = means[0], np.mean(means[1:], 0)
    sep = np.linalg.norm(thumb - other, axis=1)
    target = width + 0.002
    closing = sep[:int(sep.argmin()) + 1]  # the anchors approach each other up to here
    if closing[0] < target or closing[-1] > target + 0.01:
        return None  # the pre-shape cannot open that wide, or the anchors never get close
    k = int(np.flatnonzero(closing >= target)[-1])
    w_mid = (thumb[k] + other[k]) / 2
    w_dir = (thumb[k] - other[k]) / sep[k]
    o_mid = (o_thumb + o_other) / 2
    o_dir = n[pick]  # from the opposing side towards the thumb side
    # Roll about the pinch axis: keep the object off the open hand, the body away from the palm.
    w_open = geom.pose(open_, scale, geom.coarse_ids)
    best, best_score = None, -np.inf
    for roll in rng.uniform(0, 2 * np.pi, size=10):
        w_sec = _perpendicular(w_dir, np.random.default_rng(0))
        w_sec = np.cos(roll) * w_sec + np.sin(roll) * np.cross(w_dir, w_sec)
        cand = _align(o_mid, o_dir, _perpendicular(o_dir, rng), w_mid, w_dir, w_sec)
        gap = _hand_gap(geo, cand, w_open).min()
        centre = transform_points(cand, geo.centroid[None])[0]
        score = min(gap, 0.005) * 100 + 0.2 * np.linalg.norm(centre - w_mid) + rng.uniform(0, 0.05)
        if gap > 0.001 and score > best_score:
            best, best_score = cand, score
    return best


def _draw_type(weights: dict[str, float], rng: np.random.Generator) -> str | None:
    names = [k for k in GRASP_TYPES if weights.get(k, 0.0) > 0.0]
    if not names:
        return None
    p = np.array([weights[k] for k in names])
    return names[rng.choice(len(names), p=p / p.sum())]


def synthesize(geom: HandGeometry, geo: ObjectGeometry, rng: np.random.Generator,
               config: GraspConfig = GraspConfig(), stats: GraspStats | None = None,
               grasp_type: str | None = None) -> Grasp | None:
    """Try up to config.attempts placements; the first accepted grasp, or None.

    The type is drawn from type_weights (or fixed by grasp_type); a type that fails has its
    weight halved for the next attempt, so hard objects fall back to the types that fit them.
    """
    stats = stats if stats is not None else GraspStats()
    scale = float(rng.uniform(*config.scale_range))
    weights = type_weights(geo, scale) if grasp_type is None else {grasp_type: 1.0}
    for _ in range(config.attempts):
        kind = _draw_type(weights, rng)
        if kind is None:
            stats.rejected['no grasp type fits the object size'] += 1
            return None
        grasp = _attempt(geom, geo, rng, kind, scale, config, stats)
        if grasp is not None:
            return grasp
        weights[kind] *= 0.5
    return None


def _attempt(geom: HandGeometry, geo: ObjectGeometry, rng: np.random.Generator, grasp_type: str,
             scale: float, config: GraspConfig, stats: GraspStats) -> Grasp | None:
    """One placement + closing + check of the given type."""
    stats.attempts[grasp_type] += 1
    open_, closed = synergies(rng)[grasp_type]
    noise = rng.normal(scale=config.joint_noise, size=(15, 3)) * np.array([0.3, 1.0, 0.5])
    open_, closed = open_ + noise * 0.5, closed + noise
    if grasp_type == 'power_wrap':
        w_T_o = _place_power(geo, rng, scale)
    elif grasp_type == 'flat_palm':
        w_T_o = _place_flat(geo, rng, scale)
    else:
        w_T_o = _place_opposition(geom, geo, rng, grasp_type, open_, closed, scale)
    if w_T_o is None:
        stats.rejected['no placement'] += 1
        return None
    if grasp_type in ('power_wrap', 'flat_palm'):
        w_open = geom.pose(open_, scale, geom.coarse_ids)
        # Power: the first contact anywhere stops the object; flat: the palm must land.
        lead = w_open[geom.coarse_parts['palm']] if grasp_type == 'flat_palm' else w_open
        w_T_o = _approach(geo, w_T_o, lead, np.array([0.0, 0.0, 1.0]), 0.0015)
        if w_T_o is None:
            stats.rejected['no free approach'] += 1
            return None
        if _hand_gap(geo, w_T_o, w_open).min() < -0.002:
            stats.rejected['open hand collides'] += 1
            return None
    art = close_hand(geom, geo, w_T_o, open_, closed, scale, config)
    grasp = evaluate(geom, geo, grasp_type, art, scale, w_T_o, config)
    if grasp.reason != 'ok':
        stats.rejected[grasp.reason] += 1
        return None
    stats.accepted[grasp_type] += 1
    stats.penetration_mm.append(grasp.penetration_m * 1000)
    stats.contacts.append(len(grasp.contacts))
    return grasp
