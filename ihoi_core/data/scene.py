"""Turn one grasp into a camera image: forearm stub, viewpoint, lights, looks, background.

The scene is built in the wrist frame `w_` of the grasp. A forearm stub (a tapered elliptical tube,
sometimes with a sleeve) leaves the wrist at a random wrist bend and always runs out of the image:
MediaPipe's palm detector relies on it (../shared/STACK.md). Viewpoints are third-person (a camera
anywhere that sees the arm enter from an image edge) or egocentric (a camera behind and above
the forearm, looking along it). The camera distance is set so that the hand's keypoint box spans
a random share of the image side within MediaPipe's sweet spot.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ihoi_core.data import appearance
from ihoi_core.data.backgrounds import random_background
from ihoi_core.data.grasp import Grasp
from ihoi_core.data.hand_geometry import HandGeometry
from ihoi_core.data.objects import ObjectInstance
from ihoi_core.data.render import SceneMesh, compose, render, solid
from ihoi_core.geometry import invert_transform, rot_x, rot_y, rot_z, transform_points
from ihoi_core.hand_model import forward_kinematics_np
from ihoi_core.types import CameraIntrinsics

LABEL_HAND, LABEL_OBJECT, LABEL_ARM, LABEL_CLUTTER = 1, 2, 3, 4


@dataclass(frozen=True)
class SceneConfig:
    """Image and viewpoint randomization."""

    width: int = 256  # image width, pixels
    height: int = 256  # image height, pixels
    hand_box_range: tuple[float, float] = (0.14, 0.26)  # keypoint box / image side
    max_occluded_keypoints: float = 0.4  # views where the object hides more keypoints are redrawn
    egocentric_fraction: float = 0.4  # share of egocentric viewpoints
    fov_third_deg: tuple[float, float] = (40.0, 70.0)  # horizontal field of view, third-person
    fov_ego_deg: tuple[float, float] = (60.0, 90.0)  # horizontal field of view, egocentric
    arm_length_m: float = 0.5  # forearm stub length (long enough to leave the image)
    sleeve_probability: float = 0.4  # forearm covered by a sleeve from some cm after the wrist
    supersample: int = 2  # sub-pixels per side (anti-aliasing)
    view_tries: int = 12  # viewpoints tried before the sample is dropped
    max_noise: float = 4.0  # largest sensor noise standard deviation, 8-bit levels


@dataclass
class RenderedView:
    """One rendered grasp."""

    image: np.ndarray  # (H, W, 3) uint8 RGB
    hand_mask: np.ndarray  # (H, W) bool, hand pixels (the forearm is not included)
    object_mask: np.ndarray  # (H, W) bool, visible object pixels
    depth: np.ndarray  # (H, W) float32 metres, 0 = background
    intrinsics: CameraIntrinsics
    c_T_w: np.ndarray  # (4, 4) camera from wrist
    keypoints_2d: np.ndarray  # (21, 2) pixels, projected true keypoints
    viewpoint: str  # 'third_person' or 'egocentric'


def tube(w_start: np.ndarray, w_axis: np.ndarray, w_side: np.ndarray, stations: np.ndarray,
         radii: np.ndarray, segments: int = 28) -> tuple[np.ndarray, np.ndarray]:
    """Elliptical tube along w_axis: stations (R,) metres along it, radii (R, 2) half widths
    along w_side and along axis x side. Capped at both ends. Returns vertices, faces."""
    axis = w_axis / np.linalg.norm(w_axis)
    side = w_side - axis * (axis @ w_side)
    side /= np.linalg.norm(side)
    other = np.cross(axis, side)
    ang = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    rings = [w_start + s * axis + np.outer(np.cos(ang) * r[0], side) + np.outer(np.sin(ang) * r[1],
                                                                                 other)
             for s, r in zip(stations, radii)]
    verts = np.concatenate(rings + [w_start[None] + stations[0] * axis,
                                    w_start[None] + stations[-1] * axis])
    faces = []
    n = segments
    for i in range(len(stations) - 1):
        for k in range(n):
            a, b = i * n + k, i * n + (k + 1) % n
            c, d = a + n, b + n
            faces += [(a, c, b), (b, c, d)]
    start_c, end_c = len(verts) - 2, len(verts) - 1
    last = (len(stations) - 1) * n
    for k in range(n):
        faces.append((start_c, k, (k + 1) % n))
        faces.append((end_c, last + (k + 1) % n, last + k))
    return verts, np.array(faces, np.int64)


def _orient(faces_verts: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Flip faces if the tube came out inside-out (negative signed volume)."""
    v, f = faces_verts
    tri = v[f]
    vol = np.einsum('ij,ij->i', tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum()
    return (v, f) if vol > 0 else (v, f[:, ::-1].copy())


@dataclass
class ArmStub:
    """The forearm (and sleeve) meshes in the wrist frame."""

    w_vertices: list  # per mesh (V, 3)
    faces: list  # per mesh (F, 3)
    textures: list  # per mesh: None for skin, else a Texture
    w_axis: np.ndarray  # (3,) unit, from the wrist towards the elbow
    w_start: np.ndarray  # (3,)


def make_arm(rng: np.random.Generator, scale: float, config: SceneConfig) -> ArmStub:
    """A forearm leaving the wrist with a random wrist bend."""
    w_axis = rot_y(rng.uniform(-0.35, 0.4)) @ rot_z(rng.uniform(-0.25, 0.25)) @ np.array(
        [-1.0, 0, 0])
    # Starts inside the palm as wide as its base, narrows to the wrist (covering hand_mesh's
    # wrist stub), then widens towards the elbow. (half width along y, half thickness), metres.
    w_start = np.array([0.012, -0.004, 0.0]) * scale
    stations = np.array([0.0, 0.012, 0.045, 0.08, 0.13, 0.2, 0.3, config.arm_length_m])
    widths = np.array([[0.036, 0.018], [0.034, 0.0225], [0.028, 0.0225], [0.028, 0.022],
                       [0.031, 0.025], [0.034, 0.028], [0.037, 0.031], [0.038, 0.033]]) * scale
    w_side = np.array([0.0, 1.0, 0.0])
    v, f = _orient(tube(w_start, w_axis, w_side, stations * scale, widths))
    meshes, faces, textures = [v], [f], [None]
    if rng.uniform() < config.sleeve_probability:
        s0 = rng.uniform(0.05, 0.2)
        st = np.concatenate([[s0], stations[stations > s0]]) * scale
        wd = np.array([np.interp(s, stations * scale, widths[:, i]) for s in st
                       for i in range(2)]).reshape(-1, 2) * 1.2 + 0.004
        sv, sf = _orient(tube(w_start, w_axis, w_side, st, wd))
        texture, _ = appearance.object_texture(rng, 0.05)
        meshes.append(sv)
        faces.append(sf)
        textures.append(texture)
    return ArmStub(meshes, faces, textures, w_axis, w_start)


def arm_collides(arm: ArmStub, obj: ObjectInstance, w_T_o: np.ndarray, scale: float) -> bool:
    """True if the forearm (beyond the wrist overlap) passes through the object."""
    o_T_w = invert_transform(w_T_o)
    for v in arm.w_vertices:
        along = (v - arm.w_start) @ arm.w_axis
        far = v[along > 0.05 * scale]
        if len(far) and obj.grid(transform_points(o_T_w, far)).min() < 0.002:
            return True
    return False


def look_at(w_eye: np.ndarray, w_target: np.ndarray, w_down: np.ndarray) -> np.ndarray:
    """c_T_w of an OpenCV camera at w_eye looking at w_target with image-down near w_down."""
    z = w_target - w_eye
    z /= np.linalg.norm(z)
    y = w_down - z * (z @ w_down)
    if np.linalg.norm(y) < 1e-6:
        y = np.cross(z, [1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.cross(z, [0.0, 1.0, 0.0])
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    c_T_w = np.eye(4)
    c_T_w[:3, :3] = np.stack([x, y, z])
    c_T_w[:3, 3] = -c_T_w[:3, :3] @ w_eye
    return c_T_w


def project(intr: CameraIntrinsics, c_points: np.ndarray) -> np.ndarray:
    """(N, 3) camera-frame points -> (N, 2) pixels (CameraIntrinsics.project)."""
    return intr.project(c_points)


def _rotate_about(v: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    return (v * np.cos(angle) + np.cross(axis, v) * np.sin(angle)
            + axis * (axis @ v) * (1 - np.cos(angle)))


def sample_view(rng: np.random.Generator, w_keypoints: np.ndarray, w_object_points: np.ndarray,
                arm: ArmStub, config: SceneConfig, occluded=None
                ) -> tuple[CameraIntrinsics, np.ndarray, str] | None:
    """A camera (intrinsics, c_T_w, viewpoint name) that sees the whole hand at the target size
    and the forearm leaving the image; None after config.view_tries failures.

    occluded: optional callable (w_eye (3,), w_points (N, 3)) -> (N,) bool, True where the
    object blocks the line of sight; views hiding too many keypoints are redrawn.
    """
    w, h = config.width, config.height
    w_target = 0.7 * w_keypoints.mean(0) + 0.3 * w_object_points.mean(0)
    for _ in range(config.view_tries):
        ego = rng.uniform() < config.egocentric_fraction
        if ego:
            # Behind and beside the forearm, mostly on the thumb side, between palm-side and
            # back-of-hand views: where one sees one's own hand holding something.
            side = np.array([0.0, 1.0, 0.0]) - arm.w_axis * arm.w_axis[1]
            side /= np.linalg.norm(side)
            back = np.cross(arm.w_axis, side)
            back *= np.sign(back[2]) if back[2] != 0 else 1.0  # towards the dorsal side
            phi = np.deg2rad(rng.uniform(-70, 110))
            perp = np.cos(phi) * side + np.sin(phi) * back
            beta = np.deg2rad(rng.uniform(40, 80))
            view = np.cos(beta) * arm.w_axis + np.sin(beta) * perp
            down = _rotate_about(arm.w_axis, view, rng.normal(0, 0.35))
            fov = np.deg2rad(rng.uniform(*config.fov_ego_deg))
        else:
            while True:
                view = rng.normal(size=3)
                view /= np.linalg.norm(view)
                if 50 <= np.rad2deg(np.arccos(np.clip(view @ arm.w_axis, -1, 1))) <= 140:
                    break
            down = _rotate_about(arm.w_axis, view, rng.normal(0, 0.9))
            fov = np.deg2rad(rng.uniform(*config.fov_third_deg))
        focal = (w / 2) / np.tan(fov / 2)
        intr = CameraIntrinsics(focal, focal, w / 2 + rng.normal(0, 2), h / 2 + rng.normal(0, 2),
                                w, h)
        frac = rng.uniform(*config.hand_box_range)
        dist = 0.4
        for _ in range(2):  # perspective: refine the distance once from the measured size
            c_T_w = look_at(w_target + dist * view, w_target, down)
            uv = project(intr, transform_points(c_T_w, w_keypoints))
            size = (uv.max(0) - uv.min(0)).max()
            dist *= size / (frac * max(w, h))
        # Off-centre: turn the camera a little so the hand is not always in the middle.
        c_T_w = look_at(w_target + dist * view, w_target, down)
        pan = rot_y(rng.uniform(-0.2, 0.2) * fov / 2) @ rot_x(rng.uniform(-0.2, 0.2) * fov / 2)
        c_T_w[:3, :] = pan @ c_T_w[:3, :]
        c_kp = transform_points(c_T_w, w_keypoints)
        uv = project(intr, c_kp)
        margin = 4
        if (c_kp[:, 2].min() < 0.05 or uv.min() < margin or uv[:, 0].max() > w - margin
                or uv[:, 1].max() > h - margin):
            continue
        c_arm_end = transform_points(c_T_w, (arm.w_start + arm.w_axis * 0.3)[None])[0]
        end_uv = project(intr, c_arm_end[None])[0]
        leaves = (c_arm_end[2] <= 0.05 or end_uv[0] < 0 or end_uv[0] > w or end_uv[1] < 0
                  or end_uv[1] > h)
        eye = invert_transform(c_T_w)[:3, 3]
        along = (eye - arm.w_start) @ arm.w_axis
        off_axis = np.linalg.norm(eye - arm.w_start - along * arm.w_axis)
        if not leaves or off_axis < 0.08:
            continue
        if occluded is not None and \
                occluded(eye, w_keypoints).mean() > config.max_occluded_keypoints:
            continue
        return intr, c_T_w, 'egocentric' if ego else 'third_person'
    return None


def _post(rng: np.random.Generator, image: np.ndarray, max_noise: float) -> np.ndarray:
    """Camera effects: slight blur, sensor noise, colour balance, sometimes JPEG artefacts."""
    img = image.astype(np.float32)
    if rng.uniform() < 0.5:
        img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.3, 0.8))
    img *= rng.uniform(0.92, 1.08, size=3)
    img += rng.normal(0, rng.uniform(0, max_noise), size=img.shape)
    out = np.clip(img, 0, 255).astype(np.uint8)
    if rng.uniform() < 0.4:
        ok, buf = cv2.imencode('.jpg', out[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY,
                                                        int(rng.integers(60, 95))])
        out = cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1].copy()
    return out


def render_grasp(rng: np.random.Generator, geom: HandGeometry, grasp: Grasp, obj: ObjectInstance,
                 config: SceneConfig = SceneConfig(), with_object: bool = True,
                 clutter: ObjectInstance | None = None, occluded=None) -> RenderedView | None:
    """Render one grasp with random looks; None if no viewpoint or forearm fits.

    occluded: see sample_view (ObjectGeometry.occluder gives one). It is used even without the
    object, so that renders with and without it share the same camera.
    """
    w_hand = geom.pose(grasp.articulation, grasp.scale)
    _, w_keypoints = forward_kinematics_np(grasp.articulation, grasp.scale)
    for _ in range(6):
        arm = make_arm(rng, grasp.scale, config)
        if not arm_collides(arm, obj, grasp.w_T_o, grasp.scale):
            break
    else:
        return None
    w_obj = transform_points(grasp.w_T_o, obj.o_vertices)
    view = sample_view(rng, w_keypoints, w_obj, arm, config,
                       occluded)
    if view is None:
        return None
    intr, c_T_w, viewpoint = view
    # The object's looks come from their own stream: renders with and without the object then
    # share camera, skin, lights and background.
    object_rng = np.random.default_rng(rng.integers(2 ** 63))
    base, vertex_mult = appearance.skin_albedo(rng, geom)
    skin = solid(base)
    meshes = [SceneMesh(transform_points(c_T_w, w_hand), geom.render_faces, LABEL_HAND, skin,
                        vertex_albedo=vertex_mult, specular=0.08, shininess=18.0, wrap=0.35)]
    for v, f, tex in zip(arm.w_vertices, arm.faces, arm.textures):
        meshes.append(SceneMesh(transform_points(c_T_w, v), f, LABEL_ARM, tex or skin,
                                m_vertices=v, specular=0.05 if tex else 0.08, wrap=0.35))
    if with_object:
        texture, _ = appearance.object_texture(object_rng, float(obj.extents.max()))
        spec, shin = appearance.object_finish(object_rng)
        meshes.append(SceneMesh(transform_points(c_T_w, w_obj), obj.faces, LABEL_OBJECT, texture,
                                m_vertices=obj.o_vertices, specular=spec, shininess=shin))
    if clutter is not None:  # a distractor object some way behind the hand
        c_centre = transform_points(c_T_w, w_keypoints.mean(0)[None])[0]
        offset = np.array([object_rng.uniform(-0.15, 0.15), object_rng.uniform(-0.15, 0.15),
                           object_rng.uniform(0.15, 0.5)])
        c_clutter = clutter.o_vertices + c_centre + offset
        texture, _ = appearance.object_texture(object_rng, float(clutter.extents.max()))
        meshes.append(SceneMesh(c_clutter, clutter.faces, LABEL_CLUTTER, texture,
                                m_vertices=clutter.o_vertices, specular=0.2))
    lighting = appearance.random_lighting(rng)
    out = render(meshes, intr, lighting, config.supersample)
    background = random_background(rng, intr.height, intr.width)
    image = _post(rng, compose(out, background, exposure=rng.uniform(0.85, 1.25)),
                  config.max_noise)
    uv = project(intr, transform_points(c_T_w, w_keypoints))
    return RenderedView(image, out.labels == LABEL_HAND, out.labels == LABEL_OBJECT,
                        np.where(out.labels != LABEL_CLUTTER, out.depth, 0.0).astype(np.float32),
                        intr, c_T_w, uv.astype(np.float32), viewpoint)
