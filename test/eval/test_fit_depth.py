"""The depth-error breakdown of the hand fit, on a fake render with a perfect detection."""
import numpy as np

from ihoi_core.hand_model import forward_kinematics_np
from ihoi_core.mediapipe_hands import HandDetection
from ihoi_core.evaluation.eval_data import load_eval_samples
from ihoi_core.evaluation.fit_depth import sample_errors, summarize
from sdf_fakes import write_fake_dataset


def _perfect_detection(sample, shrink=1.0):
    pose = sample.true_pose
    _, w_kp = forward_kinematics_np(pose.articulation.astype(np.float64), pose.scale)
    c_kp = w_kp @ pose.c_T_w[:3, :3].T + pose.c_T_w[:3, 3]
    uv = sample.intrinsics.project(c_kp)
    uv = uv.mean(0) + shrink * (uv - uv.mean(0))
    return HandDetection(uv, c_kp - c_kp.mean(0), 'right', 0.99)


def test_exact_keypoints_give_no_depth_error_and_shrunk_ones_push_the_hand_away(tmp_path):
    sample = load_eval_samples(write_fake_dataset(tmp_path / 'data', 1), 'test')[0]
    exact = sample_errors(sample, [_perfect_detection(sample)])
    assert abs(exact['true shape, PnP']) < 1e-3 and abs(exact['fit, known size']) < 0.02
    assert exact['keypoints_px'] < 1e-6 and abs(exact['extent']) < 1e-9
    shrunk = sample_errors(sample, [_perfect_detection(sample, 0.9)])
    assert np.isclose(shrunk['extent'], -0.1)
    assert shrunk['true shape, PnP'] > 0.08  # 10% smaller in the image: about 10% further
    assert sample_errors(sample, []) is None
    summary = summarize([exact, shrunk])
    assert np.isclose(summary['extent']['mean'], -0.05)
