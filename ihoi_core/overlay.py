"""Draw a pipeline result over its image: shaded hand and object meshes, keypoints, skeleton.

The meshes are rasterized with all faces at once in numpy (scanline runs, the painter's order
kept per pixel): each pixel whose centre lies in a front face takes the flat shade of the
nearest such face. Per-face drawing calls cost more than the whole raster (docs/realtime.md).
"""
from __future__ import annotations

import cv2
import numpy as np

from ihoi_core.hand_model import KEYPOINT_CHAINS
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


def _span(coords: list[np.ndarray], size: int) -> tuple[np.ndarray, np.ndarray]:
    """(F,) first and last pixel along one axis whose centre can lie in each face (its three
    corners' coordinates), clipped to [0, size) (last < first where none can)."""
    low = np.minimum(np.minimum(coords[0], coords[1]), coords[2])
    high = np.maximum(np.maximum(coords[0], coords[1]), coords[2])
    return (np.maximum(np.ceil(low - 0.5), 0.0),
            np.minimum(np.floor(high - 0.5), size - 1.0))


def rasterize(u: list[np.ndarray], v: list[np.ndarray], order: np.ndarray, height: int,
              width: int) -> tuple[np.ndarray, int, int]:
    """The index of the face drawn at each pixel of a height x width image, -1 where none: of
    the faces whose area holds the pixel's centre, the one latest in `order` (the painter's
    algorithm). Returns it over the box around the drawn pixels: (h, w) int32 ids, and the
    box's top row and left column in the image.

    u, v: [(F,)] * 3 pixel coordinates of the faces' corners (pixel i covers [i, i + 1));
    order: (F,) face indices, far to near.
    Each face is cut into one run of pixels per pixel row its corners span (scanlines).
    """
    nothing = np.full((0, 0), -1, np.int32), 0, 0
    u = [c[order] - 0.5 for c in u]  # pixel centres at whole coordinates
    v = [c[order] - 0.5 for c in v]
    x0, x1 = _span([c + 0.5 for c in u], width)
    y0, y1 = _span([c + 0.5 for c in v], height)
    twice_area = (u[1] - u[0]) * (v[2] - v[0]) - (v[1] - v[0]) * (u[2] - u[0])
    rows = np.where((np.abs(twice_area) > 1e-12) & (x1 >= x0), np.maximum(y1 - y0 + 1, 0), 0)
    rows = rows.astype(np.int64)
    if not rows.any():
        return nothing
    # Inside the face the edge function of each edge (a, b), (v_a - v_b) x + (u_b - u_a) y +
    # u_a v_b - u_b v_a, has the sign of the area: on row y that bounds x from below or above
    # as its x coefficient is positive or negative. A horizontal edge gets a tiny coefficient:
    # its bound then lies beyond the face's box on the rows it allows, inside on the others.
    orientation = np.sign(twice_area)
    row_face = np.repeat(np.arange(len(order)), rows)
    y = y0[row_face] + (np.arange(len(row_face)) - np.repeat(np.cumsum(rows) - rows, rows))
    left, right = x0[row_face], x1[row_face]
    for a, b in ((1, 2), (2, 0), (0, 1)):
        coeff_x = (v[a] - v[b]) * orientation
        coeff_x = np.where(np.abs(coeff_x) < 1e-12, 1e-12, coeff_x)
        slope = (u[a] - u[b]) * orientation / coeff_x
        offset = (u[b] * v[a] - u[a] * v[b]) * orientation / coeff_x
        bound = slope[row_face] * y + offset[row_face]
        is_lower = (coeff_x > 0)[row_face]
        left = np.where(is_lower, np.maximum(left, np.ceil(bound)), left)
        right = np.where(is_lower, right, np.minimum(right, np.floor(bound)))
    runs = np.maximum(right - left + 1, 0).astype(np.int64)
    drawn = runs > 0
    if not drawn.any():
        return nothing
    # Work in the box around all runs: small buffers, small indices.
    ox, oy = int(left[drawn].min()), int(y[drawn].min())
    box = (int(y[drawn].max()) - oy + 1, int(right[drawn].max()) - ox + 1)  # rows, columns
    first = (y.astype(np.int64) - oy) * box[1] + (left.astype(np.int64) - ox)
    pixel_run = np.repeat(np.arange(len(runs)), runs)
    pixel = first[pixel_run] + (np.arange(len(pixel_run)) - np.repeat(np.cumsum(runs) - runs,
                                                                      runs))
    best = np.full(box[0] * box[1], -1, np.int64)
    np.maximum.at(best, pixel, row_face[pixel_run])
    face_ids = np.where(best >= 0, order[np.maximum(best, 0)], -1).astype(np.int32)
    return face_ids.reshape(box), oy, ox


def render_mesh(canvas: np.ndarray, intr: CameraIntrinsics, c_vertices: np.ndarray,
                faces: np.ndarray, color: np.ndarray, alpha: float = 0.6) -> None:
    """Flat-shaded rendering of a camera-frame mesh onto canvas (H, W, 3) uint8, blended with
    alpha, in place."""
    u, v, depth, shade = _front_faces(intr, c_vertices, faces)
    if not len(depth):
        return
    height, width = canvas.shape[:2]
    # Far to near; depth quantized to 16 bits for numpy's linear-time (radix) sort.
    span = max(float(depth.max() - depth.min()), 1e-9)
    nearness = ((depth.max() - depth) * (65535 / span)).astype(np.uint16)
    order = np.argsort(nearness, kind='stable')
    y0, y1 = _span(v, height)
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
