"""Refinement against the true object: the hull's SDF, the four hands and the report."""
import json

import numpy as np
import torch
import trimesh

from ihoi_core.refine import RefineConfig
from ihoi_core.evaluation.eval_data import load_eval_samples
from ihoi_core.evaluation.evaluate import _noise_model
from ihoi_core.evaluation.refine_truth import (HANDS, evaluate_refinement_truth, hull_sdf,
                                               truth_record)
from sdf_fakes import write_fake_dataset


def test_the_hull_sdf_is_exact_inside_and_off_the_faces_and_a_lower_bound_at_corners():
    cube = trimesh.creation.box(extents=(0.2, 0.2, 0.2))
    sdf = hull_sdf(cube)
    points = torch.tensor([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.0, 0.0, 0.3],
                           [0.2, 0.2, 0.2]])
    d = sdf(points).numpy()
    np.testing.assert_allclose(d[:3], [-0.1, -0.05, 0.2], atol=1e-6)
    corner = np.sqrt(3) * 0.1  # the true distance of (0.2, 0.2, 0.2) to the cube
    assert 0.09 < d[3] <= corner  # the plane distance: smaller, never larger


def test_with_the_true_pose_the_four_hands_agree_and_refinement_keeps_the_hand(tmp_path):
    samples = load_eval_samples(write_fake_dataset(tmp_path / 'data', 1), 'test')
    noise = _noise_model(samples)
    record, picture = truth_record(0, samples[0], 'true', noise, RefineConfig(iterations=2),
                                   seed=0, keypoint_sigma_px=0.0, simulate=False)
    assert picture is None
    assert set(HANDS) <= set(record)
    # No noise: the object is placed by the true wrist, so every hand but the refined one is
    # the true grasp, with the same scores.
    for name in ('noisy', 'true_articulation'):
        assert record[name]['epe_mm'] < 1e-6
        assert np.isclose(record[name]['intersection_cm3'],
                          record['true_grasp']['intersection_cm3'])
    assert record['refined']['epe_mm'] < 15.0  # 2 steps of 0.06 rad at most per parameter


def test_the_report_pairs_each_hand_with_the_noisy_one(tmp_path):
    # 200 surface points: a small hull, a fast simulation
    data = write_fake_dataset(tmp_path / 'data', 2, num_points=200)
    summary = evaluate_refinement_truth(data, tmp_path / 'out', 'test', 2, 1.0,
                                        config=RefineConfig(iterations=2))
    assert summary['evaluated'] == 2
    table, change = summary['table'], summary['change_from_noisy']
    for name in ('refined', 'true_articulation', 'true_grasp'):
        assert np.isclose(change[name]['sim_mm'][0],
                          table[name]['sim_mm'][0] - table['noisy']['sim_mm'][0])
    assert np.isfinite(summary['sim_median_mm']['noisy'])  # pybullet ran
    assert table['true_grasp']['epe_mm'][0] == 0.0
    report = json.loads((tmp_path / 'out' / 'refine_truth.json').read_text())
    assert len(report['rows']) == 2 and report['config']['iterations'] == 2
    text = (tmp_path / 'out' / 'refine_truth.md').read_text()
    assert 'true articulation, noisy wrist and size' in text
    assert (tmp_path / 'out' / 'refine_truth.png').stat().st_size > 0


def test_the_command_runs_with_refine_settings(tmp_path, capsys):
    from ihoi_core.cli import main
    data = write_fake_dataset(tmp_path / 'data', 1, num_points=200)
    assert main(['eval-refine-truth', str(data), '-o', str(tmp_path / 'out'), '--max-samples',
                 '1', '--iterations', '1', '--w-penetration', '10']) == 0
    report = json.loads((tmp_path / 'out' / 'refine_truth.json').read_text())
    assert report['config']['iterations'] == 1 and report['config']['w_penetration'] == 10.0
    assert 'Refinement against the true object' in capsys.readouterr().out
