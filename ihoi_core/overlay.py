"""Draw a pipeline result over its image: shaded hand and object meshes, keypoints, skeleton."""
from __future__ import annotations

import cv2
import numpy as np

from ihoi_core.hand_model import KEYPOINT_CHAINS
from ihoi_core.types import CameraIntrinsics, PipelineResult

HAND_COLOR = np.array([235, 180, 140], np.float32)  # RGB
OBJECT_COLOR = np.array([90, 160, 255], np.float32)
_LIGHT_C = np.array([0.3, -0.4, -0.87])  # towards the light, camera frame (from the camera)


def render_mesh(canvas: np.ndarray, intr: CameraIntrinsics, c_vertices: np.ndarray,
                faces: np.ndarray, color: np.ndarray, alpha: float = 0.6) -> None:
    """Painter's-algorithm rendering of a camera-frame mesh onto canvas (H, W, 3) uint8, in place."""
    tri = c_vertices[faces].astype(np.float64)  # (F, 3, 3)
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    centres = tri.mean(1)
    facing = ((normals * centres).sum(1) < 0) & (tri[..., 2].min(1) > 1e-3)  # front faces only
    if not facing.any():
        return
    tri, normals = tri[facing], normals[facing]
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    shade = 0.35 + 0.65 * np.clip(normals @ (_LIGHT_C / np.linalg.norm(_LIGHT_C)), 0.0, 1.0)
    uv = np.stack([intr.fx * tri[..., 0] / tri[..., 2] + intr.cx,
                   intr.fy * tri[..., 1] / tri[..., 2] + intr.cy], -1)
    order = np.argsort(-tri[..., 2].mean(1))  # far to near
    layer = canvas.copy()
    pts = np.round(uv * 4).astype(np.int32)  # 2 bits of sub-pixel precision
    colors = (shade[:, None] * color[None]).clip(0, 255).astype(np.uint8)
    for i in order:
        cv2.fillConvexPoly(layer, pts[i], colors[i].tolist(), lineType=cv2.LINE_AA, shift=2)
    cv2.addWeighted(layer, alpha, canvas, 1.0 - alpha, 0.0, dst=canvas)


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
