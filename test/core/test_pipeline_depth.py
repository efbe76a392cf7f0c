"""The pipeline with an aligned depth image, and without one (unchanged)."""
import numpy as np
from core_fakes import KnownHands

from ihoi_core.depth_fit import DepthFitConfig
from ihoi_core.hand_fit import fit_hand
from ihoi_core.hand_mesh import hand_mesh
from ihoi_core.hand_model import forward_kinematics_np
from ihoi_core.mediapipe_hands import HandDetection
from ihoi_core.pipeline import Pipeline, PipelineConfig
from ihoi_core.raster import mesh_depth
from ihoi_core.types import CameraIntrinsics

INTR = CameraIntrinsics.default_for(640, 480)
IMAGE = np.zeros((480, 640, 3), np.uint8)


def _hand(size_error=1.0):
    """A right hand 50 cm away whose metric keypoints are size_error too large, and its
    depth image: the true hand mesh's."""
    _, w_kp = forward_kinematics_np(np.zeros((15, 3)), 1.0)
    c_kp = w_kp @ np.array([[0, -1, 0], [-1, 0, 0], [0, 0, -1]]).T + [0.02, 0.0, 0.5]
    uv = INTR.project(c_kp)
    truth = fit_hand(uv, c_kp - c_kp.mean(0), 'right', INTR)
    mesh = hand_mesh(DepthFitConfig().mesh_voxel_m)
    c_vertices = (mesh.pose_np(truth.articulation, truth.scale) @ truth.c_T_w[:3, :3].T
                  + truth.c_T_w[:3, 3])
    depth = mesh_depth(c_vertices, mesh.faces, INTR).astype(np.float32)
    detection = HandDetection(uv, (c_kp - c_kp.mean(0)) * size_error, 'right', 0.95)
    return detection, truth, depth


def _same_hands(a, b):
    assert len(a.hands) == len(b.hands)
    for x, y in zip(a.hands, b.hands):
        for name in ('articulation', 'c_T_w', 'c_keypoints', 'c_mesh_vertices'):
            np.testing.assert_array_equal(getattr(x, name), getattr(y, name))
        assert x.scale == y.scale and not x.depth_used and not y.depth_used


def test_without_depth_results_are_unchanged():
    detection, _, _ = _hand(1.2)
    pipe = Pipeline(PipelineConfig(), None, KnownHands([detection]))
    plain = pipe(IMAGE, INTR)
    rgb = fit_hand(detection.keypoints_2d, detection.world_keypoints, 'right', INTR)
    np.testing.assert_array_equal(plain.hands[0].c_T_w, rgb.c_T_w)
    assert plain.depth_status == 'none'
    _same_hands(plain, pipe(IMAGE, INTR, depth=None))
    refused = pipe(IMAGE, INTR, depth=np.zeros((480, 640), np.uint16))
    assert refused.depth_status == 'depth all invalid' and 'RGB-only' in refused.problems[0]
    _same_hands(plain, refused)
    wrong_size = pipe(IMAGE, INTR, depth=np.full((480, 480), 0.5, np.float32))
    assert wrong_size.depth_status == 'depth size'
    _same_hands(plain, wrong_size)


def test_depth_places_the_hand():
    detection, truth, depth = _hand(1.2)
    exact = DepthFitConfig(icp_iterations=0, wrist_offset_w=(0.0, 0.0, 0.0))  # the scale alone
    pipe = Pipeline(PipelineConfig(depth_fit=exact), None, KnownHands([detection]))
    rgb = pipe(IMAGE, INTR).hands[0]
    assert abs(rgb.c_T_w[2, 3] - truth.c_T_w[2, 3]) > 0.05
    result = pipe(IMAGE, INTR, depth=depth)
    hand = result.hands[0]
    assert result.depth_status == 'ok' and hand.depth_used
    np.testing.assert_allclose(hand.c_T_w, truth.c_T_w, atol=1e-6)
    # half resolution, same aspect: rescaled, same placement within a millimetre
    half = pipe(IMAGE, INTR, depth=(depth[::2, ::2] * 1000).astype(np.uint16)).hands[0]
    assert half.depth_used and np.abs(half.c_T_w[:3, 3] - truth.c_T_w[:3, 3]).max() < 1e-3
