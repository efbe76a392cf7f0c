"""Test-time depth fusion: the observed surface ends up on the mesh, the unseen side stays."""
import numpy as np
from scipy.spatial import cKDTree

from ihoi_core.frames import NORM_CENTER_W, NORM_HALF_SIZE_M
from ihoi_core.sdf.depth_fusion import (DepthFusionConfig, _around, _box_pixels,
                                        background_readings, fuse_depth_into_grid,
                                        object_readings)
from ihoi_core.sdf.meshing import grid_axis, marching_cubes
from ihoi_core.types import CameraIntrinsics

INTR = CameraIntrinsics(600.0, 600.0, 320.0, 240.0, 640, 480)
C_T_W = np.eye(4)
C_T_W[2, 3] = 0.5
C_CENTRE = NORM_CENTER_W + C_T_W[:3, 3]  # a ball at the middle of the hand's box
RADIUS = 0.04


def _sphere_grid(c_centre):
    axis = grid_axis(65).astype(np.float64)
    n = np.stack(np.meshgrid(axis, axis, axis, indexing='ij'), -1)
    c = n * NORM_HALF_SIZE_M + NORM_CENTER_W + C_T_W[:3, 3]
    return ((np.linalg.norm(c - c_centre, axis=-1) - RADIUS) / NORM_HALF_SIZE_M).astype(np.float32)


def _sphere_depth():
    """Depth image of the true ball (ray casting), 0 where the rays miss it."""
    v, u = np.mgrid[0:INTR.height, 0:INTR.width]
    rays = np.stack([(u - INTR.cx) / INTR.fx, (v - INTR.cy) / INTR.fy, np.ones(u.shape)], -1)
    a = (rays ** 2).sum(-1)
    b = -2.0 * rays @ C_CENTRE
    c = C_CENTRE @ C_CENTRE - RADIUS ** 2
    disc = b * b - 4 * a * c
    t = np.where(disc > 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), 0.0)
    return t.astype(np.float32)  # z of the ray (rays have z = 1)


def _distances(grid, c_points):
    verts, _ = marching_cubes(grid)
    c_verts = verts * NORM_HALF_SIZE_M + NORM_CENTER_W + C_T_W[:3, 3]
    return cKDTree(c_verts).query(c_points)[0]


def test_fusion_puts_the_observed_surface_on_the_mesh():
    depth = _sphere_depth()
    v, u = np.nonzero(depth)
    z = depth[v, u]
    observed = np.stack([(u - INTR.cx) * z / INTR.fx, (v - INTR.cy) * z / INTR.fy, z], 1)
    predicted = _sphere_grid(C_CENTRE + [0.0, 0.0, 0.02])  # the network's ball 2 cm too far
    far_hand = np.array([[1.0, 1.0, 1.0]])  # no hand near: every reading is the object's
    fused = fuse_depth_into_grid(predicted, C_T_W, False, depth, INTR, far_hand)
    before, after = _distances(predicted, observed), _distances(fused, observed)
    assert np.median(before) > 0.01
    assert np.median(after) < 0.002 and np.mean(after < 0.005) > 0.95
    # the far side of the predicted ball stays the network's
    back = C_CENTRE + [0.0, 0.0, 0.02 + RADIUS]
    assert _distances(fused, back[None])[0] < 0.003


def test_readings_explained_by_the_hand_leave_the_prediction_alone():
    depth = _sphere_depth()
    predicted = _sphere_grid(C_CENTRE + [0.0, 0.0, 0.02])
    v, u = np.nonzero(depth)
    z = depth[v, u]
    hand = np.stack([(u - INTR.cx) * z / INTR.fx, (v - INTR.cy) * z / INTR.fy, z], 1)
    fused = fuse_depth_into_grid(predicted, C_T_W, False, depth, INTR, hand)
    # only the free space in front of the 'hand' is carved: the ball behind it is unchanged
    np.testing.assert_array_equal(fused[predicted < 0] < 0, True)


def test_colour_tells_the_object_from_the_fingers_next_to_it():
    """A flat scene 50 cm away: skin-coloured 'fingers' (the hand mesh lies on them up to
    u = 400) and a blue object from u = 410 on; readings 5-25 mm from the mesh go by colour."""
    intr = CameraIntrinsics(600.0, 600.0, 320.0, 240.0, 640, 480)
    depth = np.zeros((480, 640), np.float32)
    depth[160:320, 330:500] = 0.5
    image = np.zeros((480, 640, 3), np.uint8)
    image[:, :410] = (200, 150, 120)
    image[:, 410:] = (40, 60, 200)
    v, u = np.mgrid[160:320, 330:401]
    hand = np.stack([(u - intr.cx) * 0.5 / intr.fx, (v - intr.cy) * 0.5 / intr.fy,
                     np.full(u.shape, 0.5)], -1).reshape(-1, 3)
    config = DepthFusionConfig()
    coloured = object_readings(depth, intr, C_T_W, False, hand, image, config)
    plain = object_readings(depth, intr, C_T_W, False, hand, None, config)
    mm_from_hand = lambda column: (column - 400) * 0.5 / intr.fx * 1000  # noqa: E731
    assert 5.0 < mm_from_hand(407) < mm_from_hand(411) < 10.0 < mm_from_hand(415) < 25.0
    assert not coloured[240, 407] and coloured[240, 411] and coloured[240, 415]  # by colour
    assert not plain[240, 407] and not plain[240, 411] and plain[240, 415]  # by distance
    assert coloured[240, 450] and plain[240, 450] and not coloured[240, 380]


def _hand_cloud(z):
    """Stand-in hand vertices: a 6 x 4 cm patch at depth z beside the ball."""
    x, y = np.meshgrid(np.linspace(-0.04, 0.02, 13), np.linspace(-0.02, 0.02, 9))
    return np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], 1)


def test_a_wall_behind_the_hand_is_carved_not_fused_as_the_object():
    ball = _sphere_depth()
    wall_z = C_T_W[2, 3] + 0.06  # inside the box, 6 cm behind the wrist and 2 cm behind the ball
    depth = np.where(ball > 0, ball, np.float32(wall_z))
    hand = _hand_cloud(C_T_W[2, 3])
    background = background_readings(depth, INTR, C_T_W, False, hand)
    assert background is not None
    assert not background[ball > 0].any()
    rows, cols = _box_pixels(C_T_W, False, INTR)
    assert background[rows, cols][ball[rows, cols] == 0].mean() > 0.99
    outer_rows, outer_cols = _around(rows, cols, depth.shape)  # the box and a frame around it
    assert background[outer_rows, outer_cols][ball[outer_rows, outer_cols] == 0].mean() > 0.99
    assert outer_cols.start > 0 and not background[:, :outer_cols.start].any()
    config = DepthFusionConfig()
    is_object = object_readings(depth, INTR, C_T_W, False, hand, None, config, background)
    assert is_object[ball > 0].mean() > 0.95 and not is_object[background].any()
    predicted = _sphere_grid(C_CENTRE)
    fused = fuse_depth_into_grid(predicted, C_T_W, False, depth, INTR, hand,
                                 background=background)
    verts, _ = marching_cubes(fused)
    c_verts = verts * NORM_HALF_SIZE_M + NORM_CENTER_W + C_T_W[:3, 3]
    assert np.abs(c_verts[:, 2] - wall_z).min() > 0.01  # no surface on the wall
    assert np.median(np.abs(np.linalg.norm(c_verts - C_CENTRE, axis=1) - RADIUS)) < 0.002


def test_a_held_flat_face_that_ends_near_the_box_stays_the_object():
    """A book's face 2 cm behind the fingers: a plane too, but it does not go on around the
    box as a wall or a table top does."""
    depth = np.zeros((INTR.height, INTR.width), np.float32)
    depth[200:300, 300:420] = C_T_W[2, 3] - 0.02
    hand = _hand_cloud(C_T_W[2, 3] - 0.05)
    assert background_readings(depth, INTR, C_T_W, False, hand) is None
    off = DepthFusionConfig(background_planes=False)
    assert background_readings(np.full_like(depth, 0.56), INTR, C_T_W, False, hand, off) is None


def test_a_table_and_the_wall_behind_it_are_found_together():
    """Neither plane alone reads on half the pixels around the box (a band without readings
    lies between them); the two together do."""
    ball = _sphere_depth()
    v = np.arange(INTR.height, dtype=np.float32)[:, None] + np.zeros((1, INTR.width), np.float32)
    wall_z = np.float32(C_T_W[2, 3] + 0.06)
    table = wall_z / (1.0 + 0.5 * (v - 300) / INTR.fy)  # tilted towards the camera below
    room = np.where(v < 150, wall_z, np.where(v >= 300, table, 0.0))
    depth = np.where(ball > 0, ball, room).astype(np.float32)
    hand = _hand_cloud(C_T_W[2, 3])
    background = background_readings(depth, INTR, C_T_W, False, hand)
    rows, cols = _box_pixels(C_T_W, False, INTR)
    room_in_box = np.zeros(depth.shape, bool)
    room_in_box[rows, cols] = (ball[rows, cols] == 0) & (room[rows, cols] > 0)
    assert background is not None and not background[ball > 0].any()
    assert background[room_in_box].mean() > 0.99
    one = DepthFusionConfig(max_planes=1)
    assert background_readings(depth, INTR, C_T_W, False, hand, one) is None
