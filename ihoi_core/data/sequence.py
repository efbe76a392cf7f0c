"""Short rendered video sequences with frame-level truth, for the video layer (tracks,
smoothing, fusion: ihoi_core/video.py; evaluated by ihoi_core/evaluation/video.py).

Four kinds, each a smooth motion at a fixed camera:
- 'grasp': a right hand approaches an object, closes on it (a synthesized grasp) and moves it;
- 'turn': the same, but the hand turns the object about the forearm while moving it, so the
  camera sees its other side (as when a person shows or inspects what they hold);
- 'crossing': a right and a left hand pass each other, one behind the other;
- 'return': a right hand leaves the image at one edge and comes back.

The looks (skin, object texture, lights, background) are drawn once per sequence; each frame
adds fresh sensor noise. Saved as one .npz per sequence (`save_sequence`): images, the ray
caster's exact depth (the evaluation applies the RGB-D sensor model), intrinsics, per hand and
frame the true articulation, scale, c_T_w, keypoints and visibility, the object's
surface and its wrist-frame pose, and MediaPipe's fits (the hands-only pipeline) per frame.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ihoi_core.data import appearance
from ihoi_core.data.backgrounds import random_background
from ihoi_core.data.grasp import GraspConfig, ObjectGeometry, synthesize
from ihoi_core.data.hand_geometry import HandGeometry, hand_geometry
from ihoi_core.data.objects import make_object
from ihoi_core.data.render import SceneMesh, compose, render, solid
from ihoi_core.data.sdf_labels import sample_surface
from ihoi_core.data.scene import (LABEL_ARM, LABEL_HAND, LABEL_OBJECT, SceneConfig, make_arm,
                                  sample_view)
from ihoi_core.geometry import axis_angle_to_matrix_np, make_transform, transform_points
from ihoi_core.hand_model import forward_kinematics_np, mirror_wrist_points, sample_articulation
from ihoi_core.types import CameraIntrinsics

KINDS = ('grasp', 'crossing', 'return', 'turn')
OBJECT_KINDS = ('grasp', 'turn')
TURN_RAD = 1.4  # how far a 'turn' sequence turns the object about the forearm
MAX_FITS = 4  # MediaPipe fits stored per frame
# Palm towards the camera, fingers up: the wrist frame's x (fingers) is the image's -y, its z
# (out of the back of the hand, away from the palm) the camera's +z.
C_R_W_PALM = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class SequenceConfig:
    """One sequence."""

    kind: str = 'grasp'
    frames: int = 60  # 2 s at 30 fps
    fps: float = 30.0
    size: int = 256  # square image side, pixels
    noise: float = 2.0  # sensor noise standard deviation, 8-bit levels
    family: str = 'cylinder'  # object family of a 'grasp' or 'turn' sequence
    scene: SceneConfig = field(default_factory=SceneConfig)

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f'kind must be one of {KINDS}, got {self.kind!r}')


@dataclass
class HandTrack:
    """The truth of one hand over the frames."""

    handedness: str
    articulation: np.ndarray  # (N, 15, 3) radians, right-hand model
    scale: float
    c_T_w: np.ndarray  # (N, 4, 4); a left hand's maps its mirrored wrist frame
    keypoints_2d: np.ndarray = None  # (N, 21, 2) pixels, filled by render_sequence
    visible: np.ndarray = None  # (N,) bool: every keypoint inside the image


@dataclass
class Sequence:
    """A rendered sequence and its truth."""

    kind: str
    fps: float
    images: np.ndarray  # (N, H, W, 3) uint8
    depth: np.ndarray | None  # (N, H, W) float32 metres, 0 = background; None in old files
    intrinsics: CameraIntrinsics
    hands: list[HandTrack]
    o_surface: np.ndarray  # (S, 3) object surface points, object frame (OBJECT_KINDS; else empty)
    w_T_o: np.ndarray  # (N, 4, 4) object pose in the first hand's wrist frame
    grasped: np.ndarray  # (N,) bool: the grasp is steady (closed, object moving with the hand)
    fits: dict = field(default_factory=dict)  # MediaPipe's fits per frame (see fit_mediapipe)


def _smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _moved(c_T_w0: np.ndarray, c_offset: np.ndarray, angle: float,
           c_axis: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """c_T_w0 turned by `angle` about the camera-frame unit `c_axis` through its wrist, then
    shifted."""
    c_T_w = c_T_w0.copy()
    rot = axis_angle_to_matrix_np(angle * np.asarray(c_axis, np.float64))
    c_T_w[:3, :3] = rot @ c_T_w0[:3, :3]
    c_T_w[:3, 3] = c_T_w0[:3, 3] + c_offset
    return c_T_w


def grasp_motion(rng: np.random.Generator, geom: HandGeometry, config: SequenceConfig):
    """(hands, intrinsics, object, w_T_o (N, 4, 4), grasped (N,), arm) of a 'grasp' or 'turn'
    sequence: approach (0-35%), close (35-55%), move (and turn) the object (55-100%)."""
    n = config.frames
    obj = make_object(config.family, rng, f'{config.family}_seq')
    geo = ObjectGeometry(obj, rng)
    for _ in range(8):
        grasp = synthesize(geom, geo, rng, GraspConfig())
        if grasp is None:
            continue
        arm = make_arm(rng, grasp.scale, config.scene)
        _, w_keypoints = forward_kinematics_np(grasp.articulation, grasp.scale)
        scene = replace(config.scene, width=config.size, height=config.size,
                        egocentric_fraction=0.0)
        view = sample_view(rng, w_keypoints, transform_points(grasp.w_T_o, obj.o_vertices),
                           arm, scene, geo.occluder(grasp.w_T_o))
        if view is not None:
            break
    else:
        raise RuntimeError('no grasp with a usable view for this seed: try another')
    intrinsics, c_T_w0, _ = view
    t = np.arange(n) / max(n - 1, 1)
    close = _smoothstep((t - 0.35) / 0.2)
    approach = 1.0 - _smoothstep(t / 0.35)
    move = _smoothstep((t - 0.55) / 0.45)
    open_articulation = 0.25 * grasp.articulation
    articulation = (open_articulation[None] * (1 - close[:, None, None])
                    + grasp.articulation[None] * close[:, None, None])
    c_arm = c_T_w0[:3, :3] @ arm.w_axis
    if config.kind == 'turn':  # about the forearm, plus a little in the image plane
        c_axis = c_arm + np.array([0.0, 0.0, 0.3])
        c_axis, angle = c_axis / np.linalg.norm(c_axis), TURN_RAD
    else:
        c_axis, angle = np.array([0.0, 0.0, 1.0]), 0.5
    c_T_w = np.stack([_moved(c_T_w0, 0.08 * a * c_arm + np.array([0.0, -0.08, 0.03]) * m,
                             angle * m, c_axis)
                      for a, m in zip(approach, move)])
    c_T_o0 = c_T_w0 @ grasp.w_T_o  # where the object waits to be picked up
    w_T_o = np.stack([np.linalg.inv(c_T_w[k]) @ (c_T_w[k] @ grasp.w_T_o if move[k] > 0
                                                 else c_T_o0) for k in range(n)])
    grasped = close >= 1.0
    hand = HandTrack('right', articulation, float(grasp.scale), c_T_w)
    return [hand], intrinsics, obj, w_T_o, grasped, [arm]


def _palm_pose(c_position: np.ndarray, angle: float = 0.0) -> np.ndarray:
    return make_transform(axis_angle_to_matrix_np(np.array([0.0, 0.0, angle])) @ C_R_W_PALM,
                          c_position)


def open_hands_motion(rng: np.random.Generator, config: SequenceConfig):
    """(hands, intrinsics, arms) of a 'crossing' or 'return' sequence (no object)."""
    n, size = config.frames, config.size
    focal = 1.2 * size
    intrinsics = CameraIntrinsics(focal, focal, size / 2, size / 2, size, size)
    t = np.arange(n) / max(n - 1, 1)
    relaxed = sample_articulation(rng, 2, spread=0.3) * 0.5
    wave = 0.15 * np.sin(2 * np.pi * t)[:, None, None]  # fingers flex a little over time
    scene = replace(config.scene, width=size, height=size)
    if config.kind == 'crossing':
        s = _smoothstep(t)
        right = [_palm_pose(np.array([-0.14 + 0.28 * x, 0.06, 0.75]), 0.3 * x) for x in s]
        left = [_palm_pose(np.array([0.14 - 0.28 * x, 0.04, 0.9]), -0.3 * x) for x in s]
        hands = [HandTrack('right', relaxed[0] + wave, 1.0, np.stack(right)),
                 HandTrack('left', relaxed[1] - wave, 1.0, np.stack(left))]
    else:  # 'return': out past the right edge around the middle of the sequence, then back
        x = 0.42 * np.sin(np.pi * t) ** 2
        poses = [_palm_pose(np.array([-0.05 + xi, 0.06, 0.75]), 0.2 * np.sin(np.pi * ti))
                 for xi, ti in zip(x, t)]
        hands = [HandTrack('right', relaxed[0] + wave, 1.0, np.stack(poses))]
    arms = [make_arm(rng, 1.0, scene) for _ in hands]
    return hands, intrinsics, arms


def render_sequence(config: SequenceConfig, seed: int) -> Sequence:
    """Render one sequence (deterministic in `seed`)."""
    rng = np.random.default_rng([seed, KINDS.index(config.kind)])
    geom = hand_geometry()
    obj, o_surface = None, np.zeros((0, 3))
    if config.kind in OBJECT_KINDS:
        hands, intrinsics, obj, w_T_o, grasped, arms = grasp_motion(rng, geom, config)
        o_surface, _ = sample_surface(rng, obj.o_vertices, obj.faces, 4000)
    else:
        hands, intrinsics, arms = open_hands_motion(rng, config)
        w_T_o = np.tile(np.eye(4), (config.frames, 1, 1))
        grasped = np.zeros(config.frames, bool)
    looks_rng = np.random.default_rng(rng.integers(2 ** 63))
    skins = [appearance.skin_albedo(looks_rng, geom) for _ in hands]
    object_look = None
    if obj is not None:
        texture, _ = appearance.object_texture(looks_rng, float(obj.extents.max()))
        object_look = (texture, *appearance.object_finish(looks_rng))
    lighting = appearance.random_lighting(looks_rng)
    background = random_background(looks_rng, config.size, config.size)
    images, depth = [], []
    for k in range(config.frames):
        meshes = []
        for hand, arm, (base, vertex_mult) in zip(hands, arms, skins):
            meshes += _hand_meshes(geom, hand, k, arm, solid(base), vertex_mult)
        if obj is not None:
            c_T_o = hands[0].c_T_w[k] @ w_T_o[k]
            meshes.append(SceneMesh(transform_points(c_T_o, obj.o_vertices), obj.faces,
                                    LABEL_OBJECT, object_look[0], m_vertices=obj.o_vertices,
                                    specular=object_look[1], shininess=object_look[2]))
        out = render(meshes, intrinsics, lighting, config.scene.supersample)
        image = compose(out, background).astype(np.float32)
        image += rng.normal(0.0, config.noise, image.shape)
        images.append(np.clip(image, 0, 255).astype(np.uint8))
        depth.append(out.depth)
    for hand in hands:
        keypoints = np.stack([intrinsics.project(transform_points(
            hand.c_T_w[k], _w_keypoints(hand, k))) for k in range(config.frames)])
        hand.keypoints_2d = keypoints.astype(np.float32)
        hand.visible = ((keypoints >= 0) & (keypoints < config.size)).all(axis=(1, 2))
    return Sequence(config.kind, config.fps, np.stack(images), np.stack(depth), intrinsics,
                    hands, o_surface, w_T_o, grasped)


def _w_keypoints(hand: HandTrack, k: int) -> np.ndarray:
    _, w_keypoints = forward_kinematics_np(hand.articulation[k], hand.scale)
    return mirror_wrist_points(w_keypoints) if hand.handedness == 'left' else w_keypoints


def _hand_meshes(geom: HandGeometry, hand: HandTrack, k: int, arm, skin, vertex_mult
                 ) -> list[SceneMesh]:
    """The hand and its forearm at frame k (mirrored for a left hand)."""
    w_hand = geom.pose(hand.articulation[k], hand.scale)
    faces, arm_faces = geom.render_faces, arm.faces
    left = hand.handedness == 'left'
    if left:
        w_hand = mirror_wrist_points(w_hand)
        faces = faces[:, ::-1]
        arm_faces = [f[:, ::-1] for f in arm.faces]
    c_T_w = hand.c_T_w[k]
    meshes = [SceneMesh(transform_points(c_T_w, w_hand), faces, LABEL_HAND, skin,
                        vertex_albedo=vertex_mult, specular=0.08, shininess=18.0, wrap=0.35)]
    for v, f, tex in zip(arm.w_vertices, arm_faces, arm.textures):
        w_v = mirror_wrist_points(v) if left else v
        meshes.append(SceneMesh(transform_points(c_T_w, w_v), f, LABEL_ARM, tex or skin,
                                m_vertices=v, specular=0.05 if tex else 0.08, wrap=0.35))
    return meshes


def fit_mediapipe(sequence: Sequence, pipeline) -> None:
    """Fill sequence.fits with the per-frame fits of `pipeline` (hands only is enough):
    count (N,), handedness (N, MAX_FITS) 'right'/'left'/'', articulation, scale, c_T_w,
    keypoints_2d, padded."""
    n = len(sequence.images)
    fits = {'count': np.zeros(n, np.int32), 'handedness': np.full((n, MAX_FITS), '', '<U5'),
            'articulation': np.zeros((n, MAX_FITS, 15, 3), np.float32),
            'scale': np.zeros((n, MAX_FITS), np.float32),
            'c_T_w': np.tile(np.eye(4, dtype=np.float32), (n, MAX_FITS, 1, 1)),
            'keypoints_2d': np.zeros((n, MAX_FITS, 21, 2), np.float32)}
    for k, image in enumerate(sequence.images):
        hands = pipeline(image, sequence.intrinsics).hands[:MAX_FITS]
        fits['count'][k] = len(hands)
        for j, hand in enumerate(hands):
            fits['handedness'][k, j] = hand.handedness
            fits['articulation'][k, j] = hand.articulation
            fits['scale'][k, j] = hand.scale
            fits['c_T_w'][k, j] = hand.c_T_w
            fits['keypoints_2d'][k, j] = hand.keypoints_2d
    sequence.fits = fits


def save_sequence(path: Path, sequence: Sequence) -> None:
    """One .npz with everything (see the module docstring)."""
    K = sequence.intrinsics
    arrays = {'kind': np.array(sequence.kind), 'fps': np.float32(sequence.fps),
              'images': sequence.images, 'K': K.K,
              'size': np.array([K.width, K.height]), 'o_surface': sequence.o_surface,
              'w_T_o': sequence.w_T_o, 'grasped': sequence.grasped,
              'hand_handedness': np.array([h.handedness for h in sequence.hands]),
              'hand_scale': np.array([h.scale for h in sequence.hands]),
              'hand_articulation': np.stack([h.articulation for h in sequence.hands]),
              'hand_c_T_w': np.stack([h.c_T_w for h in sequence.hands]),
              'hand_keypoints_2d': np.stack([h.keypoints_2d for h in sequence.hands]),
              'hand_visible': np.stack([h.visible for h in sequence.hands])}
    if sequence.depth is not None:
        arrays['depth'] = sequence.depth
    arrays.update({f'mp_{key}': value for key, value in sequence.fits.items()})
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)


def load_sequence(path: Path) -> Sequence:
    """A Sequence saved by save_sequence."""
    data = np.load(path)
    K, (width, height) = data['K'], data['size']
    intrinsics = CameraIntrinsics(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]),
                                  float(K[1, 2]), int(width), int(height))
    hands = [HandTrack(str(side), data['hand_articulation'][j], float(data['hand_scale'][j]),
                       data['hand_c_T_w'][j], data['hand_keypoints_2d'][j],
                       data['hand_visible'][j])
             for j, side in enumerate(data['hand_handedness'])]
    fits = {key[3:]: data[key] for key in data.files if key.startswith('mp_')}
    depth = data['depth'] if 'depth' in data.files else None
    return Sequence(str(data['kind']), float(data['fps']), data['images'], depth, intrinsics,
                    hands, data['o_surface'], data['w_T_o'], data['grasped'], fits)
