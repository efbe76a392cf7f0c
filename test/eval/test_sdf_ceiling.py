"""The camera-frame ceiling: the true shape placed by the conditioning hand pose."""
import json

import numpy as np

from ihoi_core.evaluation.ceiling import ceiling_records, evaluate_ceiling, moved_surface
from ihoi_core.sdf.hand_view import Pose
from ihoi_core.evaluation.eval_data import load_eval_samples
from ihoi_core.evaluation.evaluate import _noise_model, condition_pose
from sdf_fakes import write_fake_dataset


def test_the_true_pose_scores_one_and_the_noisy_pose_moves_the_surface(tmp_path):
    data = write_fake_dataset(tmp_path / 'data', 3)
    samples = load_eval_samples(data, 'test')
    noise = _noise_model(samples)
    records = ceiling_records(samples, ['true', 'noise1'], noise, seed=0)
    assert len(records) == 3 * 2 * 2
    for r in records:
        if r['condition'] == 'true':
            assert r['f5'] == 1.0 and r['depth_error_mm'] == 0.0
    # The same noise draw as `ihoi eval`: the depth error is the one of condition_pose.
    for r in (r for r in records if r['condition'] == 'noise1'):
        pose = condition_pose(samples[r['sample']], r['sample'], 'noise1', noise, 0)
        true_z = samples[r['sample']].true_pose.c_T_w[2, 3]
        assert np.isclose(r['depth_error_mm'], 1000 * (pose.c_T_w[2, 3] - true_z))
    summary = evaluate_ceiling(data, tmp_path / 'out', 'test', ['true', 'noise1'], 3)
    assert summary['true']['wrist']['f5']['mean'] == 1.0
    assert json.loads((tmp_path / 'out' / 'ceiling.json').read_text())['samples'] == 3
    assert 'depth error only' in (tmp_path / 'out' / 'ceiling.md').read_text()


def test_a_wrist_shifted_and_turned_moves_the_surface_rigidly_with_it(tmp_path):
    sample = load_eval_samples(write_fake_dataset(tmp_path / 'data', 1), 'test')[0]
    turn = np.eye(4)
    turn[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]  # 90 deg about z
    turn[:3, 3] = [0.01, 0.0, 0.05]
    c_T_w = turn @ sample.true_pose.c_T_w  # the wrist moved in the camera frame
    pose = Pose(sample.true_pose.articulation, sample.true_pose.scale, c_T_w)
    points = sample.c_surface[:50]
    moved = moved_surface(sample, pose, 'wrist', points)
    np.testing.assert_allclose(moved, points @ turn[:3, :3].T + turn[:3, 3], atol=1e-9)
    depth_only = moved_surface(sample, pose, 'depth', points)
    dz = c_T_w[2, 3] - sample.true_pose.c_T_w[2, 3]
    np.testing.assert_allclose(depth_only, points + [0.0, 0.0, dz], atol=1e-12)
