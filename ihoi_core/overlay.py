"""Draw a pipeline result over its image: shaded hand and object meshes, keypoints, skeleton.

The meshes are rasterized with all faces at once (raster.py): each pixel whose centre lies in a
front face takes the flat shade of the nearest such face. Per-face drawing calls cost more than
the whole raster (docs/realtime.md).
"""
from __future__ import annotations

import cv2
import numpy as np

from ihoi_core.hand_model import KEYPOINT_CHAINS
from ihoi_core.raster import far_to_near, pixel_span, rasterize
from ihoi_core.types import CameraIntrinsics, PipelineResult

HAND_COLOR = np.array([235, 180, 140], np.float32)  # RGB
OBJECT_COLOR = np.array([90, 160, 255], np.float32)
_LIGHT_C = np.array([0.3, -0.4, -0.87])  # towards the light, camera frame (from the camera)
# Scanline runs one raster may make; a mesh whose faces span more rows (faces next to the
# camera plane) is rasterized at half the resolution, and so on.
MAX_ROWS = 1_000_000


def _front_faces(intr: CameraIntrinsics, c_vertices: np.ndarray, faces: np.ndarray
                 ) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray, np.ndarray]:
    """The faces that face the camera, in front of it: their corners' pixel columns u and rows
    v ([(F,)] * 3, one array per corner), (F,) mean depth (metres) and (F,) shade in
    [0.35, 1]."""
    x, y, z = np.asarray(c_vertices, np.float64).T
    corners = np.asarray(faces, np.int64).T  # (3, F)
    xs, ys, zs = ([axis[c] for c in corners] for axis in (x, y, z))
    e1 = (xs[1] - xs[0], ys[1] - ys[0], zs[1] - zs[0])
    e2 = (xs[2] - xs[0], ys[2] - ys[0], zs[2] - zs[0])
    normal = (e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2],
              e1[0] * e2[1] - e1[1] * e2[0])  # outward (counter-clockwise faces)
    # Facing the camera: the normal points back at it (normal . corner < 0, any corner).
    facing = np.flatnonzero((normal[0] * xs[0] + normal[1] * ys[0] + normal[2] * zs[0] < 0)
                            & (np.minimum(np.minimum(zs[0], zs[1]), zs[2]) > 1e-3))
    normal = [n[facing] for n in normal]
    light = _LIGHT_C / np.linalg.norm(_LIGHT_C)
    length = np.sqrt(normal[0] ** 2 + normal[1] ** 2 + normal[2] ** 2)
    cosine = (normal[0] * light[0] + normal[1] * light[1] + normal[2] * light[2]) / \
        np.maximum(length, 1e-12)
    shade = 0.35 + 0.65 * np.clip(cosine, 0.0, 1.0)
    with np.errstate(divide='ignore', invalid='ignore'):  # vertices behind the camera
        u_all, v_all = intr.fx * x / z + intr.cx, intr.fy * y / z + intr.cy
    corners = corners[:, facing]
    depth = (zs[0][facing] + zs[1][facing] + zs[2][facing]) / 3.0
    return [u_all[c] for c in corners], [v_all[c] for c in corners], depth, shade


def render_mesh(canvas: np.ndarray, intr: CameraIntrinsics, c_vertices: np.ndarray,
                faces: np.ndarray, color: np.ndarray, alpha: float = 0.6) -> None:
    """Flat-shaded rendering of a camera-frame mesh onto canvas (H, W, 3) uint8, blended with
    alpha, in place."""
    u, v, depth, shade = _front_faces(intr, c_vertices, faces)
    if not len(depth):
        return
    height, width = canvas.shape[:2]
    order = far_to_near(depth)
    y0, y1 = pixel_span(v, height)
    rows = float(np.maximum(y1 - y0 + 1, 0).sum())
    scale = 1.0  # a coarser raster where the faces span too many pixel rows
    while rows * scale > MAX_ROWS and scale > 1 / 64:
        scale /= 2
    if scale == 1.0:
        face_ids, top, left = rasterize(u, v, order, height, width)
    else:  # nearest neighbour back to the canvas's pixels
        small = (int(np.ceil(height * scale)), int(np.ceil(width * scale)))
        coarse, top, left = rasterize([c * scale for c in u], [c * scale for c in v], order,
                                      *small)
        full = np.full(small, -1, np.int32)
        full[top:top + coarse.shape[0], left:left + coarse.shape[1]] = coarse
        face_ids = full[np.minimum((np.arange(height) * scale).astype(np.int64), small[0] - 1)]
        face_ids = face_ids[:, np.minimum((np.arange(width) * scale).astype(np.int64),
                                          small[1] - 1)]
        top = left = 0
    covered = face_ids >= 0
    region = canvas[top:top + face_ids.shape[0], left:left + face_ids.shape[1]]
    colors = (alpha * shade[:, None] * np.asarray(color, np.float32)[None]).astype(np.float32)
    region[covered] = np.clip(colors[face_ids[covered]] + (1.0 - alpha) * region[covered],
                              0, 255).astype(np.uint8)


def draw_overlay(image_rgb: np.ndarray, result: PipelineResult) -> np.ndarray:
    """A copy of the image (H, W, 3) uint8 RGB with every fitted hand and object drawn on it."""
    canvas = np.ascontiguousarray(image_rgb.copy())
    intr = result.intrinsics
    meshes = [obj.mesh for obj in result.objects]
    for mesh in meshes:
        if mesh is not None:
            render_mesh(canvas, intr, mesh.c_vertices, mesh.faces, OBJECT_COLOR, 0.7)
    for hand in result.hands:
        render_mesh(canvas, intr, hand.c_mesh_vertices, hand.mesh_faces, HAND_COLOR, 0.55)
        thickness = max(1, int(round(hand.box_size_px / 120)))
        kp = np.round(hand.keypoints_2d).astype(np.int32)
        for chain in KEYPOINT_CHAINS:
            cv2.polylines(canvas, [kp[list(chain)]], False, (40, 220, 40), thickness, cv2.LINE_AA)
        for p in kp:
            cv2.circle(canvas, tuple(int(v) for v in p), thickness + 1, (255, 40, 40), -1,
                       cv2.LINE_AA)
        label = f'{hand.handedness} {hand.score:.2f} reproj {hand.reprojection_error_px:.1f}px'
        org = (int(kp[:, 0].min()), max(12, int(kp[:, 1].min()) - 6))
        cv2.putText(canvas, label, org, cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1,
                    cv2.LINE_AA)
    return canvas
