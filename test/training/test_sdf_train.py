"""The training loop on a tiny fake dataset: checkpoints, resuming, learning; the dataset's
hand-frame bookkeeping; the evaluation harness end to end."""
import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from ihoi_core.sdf.checkpoint import read_checkpoint
from ihoi_core.sdf.config import (AugmentConfig, DecoderConfig, EncoderConfig, ModelConfig,
                                  TrainConfig)
from ihoi_core.training.dataset import depth_ratio, load_compact, make_batch, to_hand_frame
from ihoi_core.training.train import train
from sdf_fakes import write_fake_dataset

SMALL = ModelConfig(EncoderConfig(crop_size=64, stem_channels=8, stage_channels=(8, 16, 16, 16),
                                  pixel_dim=4, global_dim=8), DecoderConfig(hidden=32))
TINY = TrainConfig(iterations=2, batch_size=2, points_per_sample=64, points_kept_per_sample=512,
                   checkpoint_every=1, log_every=1, val_every=1, val_samples=2, threads=1)


@pytest.fixture(scope='module')
def fake_data(tmp_path_factory):
    return write_fake_dataset(tmp_path_factory.mktemp('fake') / 'data', 4)


def test_two_iterations_write_a_checkpoint_and_resume(fake_data, tmp_path):
    out = tmp_path / 'run'
    latest = train(fake_data, out, SMALL, TINY, log=lambda *a: None)
    state = read_checkpoint(latest)
    assert state['step'] == 2 and (out / 'checkpoints' / 'step_0000002.pt').exists()
    assert (out / 'loss_curves.png').stat().st_size > 0
    assert len(state['history']['train']) == 2 and len(state['history']['val']) == 2
    messages = []
    train(fake_data, out, SMALL, replace(TINY, iterations=4), log=messages.append)
    assert any('resumed' in m and 'step 2' in m for m in messages)
    resumed = read_checkpoint(out / 'checkpoints' / 'latest.pt')
    assert resumed['step'] == 4
    kept = sorted(p.name for p in (out / 'checkpoints').glob('step_*.pt'))
    assert kept == ['step_0000002.pt', 'step_0000003.pt', 'step_0000004.pt']
    # Resuming continues exactly: 2 + 2 iterations equal 4 in one go.
    straight = read_checkpoint(train(fake_data, tmp_path / 'straight', SMALL,
                                     replace(TINY, iterations=4), log=lambda *a: None))
    for key, value in straight['state_dict'].items():
        torch.testing.assert_close(resumed['state_dict'][key], value)


def test_resume_refuses_another_model_config(fake_data, tmp_path):
    train(fake_data, tmp_path, SMALL, TINY, log=lambda *a: None)
    with pytest.raises(Exception, match='another model config'):
        train(fake_data, tmp_path, replace(SMALL, conditioning='none'), TINY, log=lambda *a: None)


def test_the_loop_learns_an_overfit(fake_data, tmp_path):
    torch.manual_seed(0)
    cfg = replace(TINY, iterations=100, batch_size=2, points_per_sample=256, val_every=100,
                  checkpoint_every=100, learning_rate=2e-3,
                  augment=AugmentConfig(mp_pose_probability=0.0, articulation_sigma_rad=0.0,
                                        rotation_sigma_rad=0.0, translation_sigma_m=(0, 0, 0),
                                        scale_sigma=0.0, crop_scale_jitter=0.0,
                                        crop_shift_jitter=0.0, color_jitter=0.0))
    state = read_checkpoint(train(fake_data, tmp_path, SMALL, cfg, log=lambda *a: None))
    l1 = [r['l1'] for r in state['history']['train']]
    assert np.mean(l1[-10:]) < 0.6 * np.mean(l1[:5])


def test_batches_move_labels_into_the_conditioning_hand_frame(fake_data):
    rng = np.random.default_rng(0)
    samples = load_compact(fake_data, 'train', 512, rng)
    s = samples[0]
    # A pose shifted by 1 cm along camera x: the same world point is 1 cm further left in it.
    shifted = s.c_T_w.copy()
    shifted[:3, 3] += [0.01, 0.0, 0.0]
    n_true = s.n_points[:5].astype(np.float64)
    n_shifted = to_hand_frame(n_true, s.c_T_w, shifted)
    c_true = (n_true * 0.12 + [0.07, 0, -0.04]) @ s.c_T_w[:3, :3].T + s.c_T_w[:3, 3]
    c_shifted = (n_shifted * 0.12 + [0.07, 0, -0.04]) @ shifted[:3, :3].T + shifted[:3, 3]
    np.testing.assert_allclose(c_shifted, c_true, atol=1e-6)  # c_T_w is stored in float32
    # Scaled about the camera as well: the same point, k times as far along its ray.
    n_scaled = to_hand_frame(n_true, s.c_T_w, shifted, camera_scale=1.2)
    c_scaled = (n_scaled * 0.12 + [0.07, 0, -0.04]) @ shifted[:3, :3].T + shifted[:3, 3]
    np.testing.assert_allclose(c_scaled, 1.2 * c_true, atol=1e-6)
    batch = make_batch(samples, np.array([0, 1]), rng, 64, 1.5, 100, None)
    assert batch.image.shape == (2, 3, 64, 64) and batch.n_points.shape == (2, 100, 3)
    assert batch.sdf.shape == (2, 100) and batch.hand.c_T_w.shape == (2, 4, 4)
    noisy = make_batch(samples, np.array([0, 1]), rng, 64, 1.5, 100, AugmentConfig())
    assert torch.isfinite(noisy.n_points).all() and torch.isfinite(noisy.image).all()


def test_mediapipe_posed_labels_follow_the_fits_depth_when_asked(fake_data):
    samples = load_compact(fake_data, 'train', 512, np.random.default_rng(0))
    s = samples[0]
    fit = s.c_T_w.copy()
    fit[:3, 3] *= 0.8  # a fit 20% nearer the camera, as the 2D keypoints allow
    samples[0] = replace(s, mp_detected=True, mp_c_T_w=fit)
    only_mp = AugmentConfig(mp_pose_probability=1.0, crop_scale_jitter=0.0,
                            crop_shift_jitter=0.0, color_jitter=0.0)
    plain, scaled = (make_batch(samples, np.array([0]), np.random.default_rng(1), 64, 1.5, 50,
                                replace(only_mp, scale_mp_targets=flag)) for flag in (False, True))
    assert depth_ratio(s.c_T_w, fit) == pytest.approx(0.8)
    np.testing.assert_allclose(scaled.sdf.numpy(), 0.8 * plain.sdf.numpy(), rtol=1e-5)
    c_plain, c_scaled = ((b.n_points[0].double().numpy() * 0.12 + [0.07, 0, -0.04])
                         @ fit[:3, :3].T + fit[:3, 3] for b in (plain, scaled))
    np.testing.assert_allclose(c_scaled, 0.8 * c_plain, atol=1e-5)  # same rays, 0.8 as far


def test_evaluation_writes_the_report(fake_data, tmp_path):
    from ihoi_core.evaluation.evaluate import evaluate
    from ihoi_core.sdf.network import HandObjectSDF
    from ihoi_core.sdf.object_model import SDFObjectModel
    torch.manual_seed(0)
    models = {'ours': SDFObjectModel(model=HandObjectSDF(SMALL))}
    report = evaluate(fake_data, tmp_path, models, ['test'], ['true', 'noise1', 'mediapipe'], 2,
                      seed=0, contact_sheet_samples=1, log=lambda *a: None)
    res = report['splits']['test']['results']
    assert set(res) == {'true', 'noise1', 'mediapipe'}
    assert res['true']['primitive']['f10']['mean'] > 0  # the ellipsoid sits near the sphere
    assert 0.0 <= res['true']['ours']['no_mesh_rate'] <= 1.0
    for name in ('report.json', 'report.md', 'robustness.png', 'contact_sheet_test.png',
                 'contact_sheet_test_true_pose.png', 'contact_sheet_test_mediapipe.png'):
        assert (tmp_path / name).stat().st_size > 0
    evaluate(fake_data, tmp_path / 'true', models, ['test'], ['true'], 1, seed=0,
             contact_sheet_samples=1, log=lambda *a: None)
    assert (tmp_path / 'true' / 'contact_sheet_test_true_pose.png').exists()
    assert not (tmp_path / 'true' / 'contact_sheet_test.png').exists()  # no copy of the above


def test_contact_sheet_samples_are_spread_over_the_split():
    from ihoi_core.evaluation.evaluate import sheet_samples
    assert sheet_samples(520, 6) == {0, 104, 208, 311, 415, 519}
    assert sheet_samples(3, 6) == {0, 1, 2} and sheet_samples(0, 6) == set()
    assert sheet_samples(10, 0) == set()


def test_evaluation_in_worker_processes_gives_the_same_records(fake_data):
    from ihoi_core.evaluation.eval_data import load_eval_samples
    from ihoi_core.evaluation.evaluate import _noise_model, evaluate_split
    from ihoi_core.sdf.network import HandObjectSDF
    from ihoi_core.sdf.object_model import SDFObjectModel
    torch.manual_seed(0)
    models = {'ours': SDFObjectModel(model=HandObjectSDF(SMALL))}
    samples = load_eval_samples(fake_data, 'test', 2, np.random.default_rng(0))
    noise = _noise_model(samples)
    alone, _ = evaluate_split(samples, models, ['true', 'noise1'], noise, 0)
    pooled, _ = evaluate_split(samples, models, ['true', 'noise1'], noise, 0, workers=2)
    def strip(records):  # as JSON text, so that NaN equals NaN
        return json.dumps([{k: v for k, v in r.items() if k != 'ms'} for r in records])
    assert len(alone) == 2 * 2 * 2 and strip(alone) == strip(pooled)


def test_refinement_evaluation_writes_the_table_and_the_picture(fake_data, tmp_path):
    from ihoi_core.refine import RefineConfig
    from ihoi_core.sdf.network import HandObjectSDF
    from ihoi_core.sdf.object_model import SDFObjectModel
    from ihoi_core.evaluation.refine_eval import evaluate_refinement

    class Ball(SDFObjectModel):  # a ball under the palm instead of the network's field
        def sdf_function(self, encoded):
            return lambda p: (np.linalg.norm(p - np.array([0.2, 0.0, -0.3]), axis=1)
                              - 0.35).astype(np.float32)

    report = evaluate_refinement(fake_data, tmp_path, Ball(model=HandObjectSDF(SMALL)), 'test',
                                 2, 1.0, config=RefineConfig(iterations=3))
    assert report['evaluated'] == 2
    for tag in ('before', 'after'):
        assert np.isfinite(report['table'][tag]['epe_mm'][0])
        assert np.isfinite(report['sim_median_mm'][tag])  # pybullet ran
    table = report['table']  # the paired change is the change of the means
    assert np.isclose(table['change']['epe_mm'][0],
                      table['after']['epe_mm'][0] - table['before']['epe_mm'][0])
    mean, low, high = table['change']['epe_mm']
    assert low <= mean <= high
    assert len(json.loads((tmp_path / 'refine_report.json').read_text())['rows']) == 2
    text = (tmp_path / 'refine_report.md').read_text()
    assert 'sim. displacement' in text and 'after - before (paired)' in text
    assert (tmp_path / 'refine_before_after.png').stat().st_size > 0


def test_eval_compares_ours_with_another_weights_file(fake_data, tmp_path):
    import argparse

    from ihoi_core.evaluation.cli import register
    latest = train(fake_data, tmp_path / 'run', SMALL, TINY, log=lambda *a: None)
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    args = parser.parse_args(['eval', str(fake_data), '-o', str(tmp_path / 'report'),
                              '--weights', str(latest), '--compare', f'before={latest}',
                              '--max-samples', '2', '--conditions', 'true', '--threads', '1'])
    assert args.func(args) == 0
    results = json.loads((tmp_path / 'report' / 'report.json').read_text())
    true = results['splits']['test']['results']['true']
    assert {'ours', 'before'} <= set(true) and 'before' in true['f5_ratio_ours_to']
    with pytest.raises(SystemExit, match='NAME=WEIGHTS'):
        args.func(parser.parse_args(['eval', str(fake_data), '-o', str(tmp_path / 'r2'),
                                     '--compare', str(latest)]))


def test_decoder_hidden_flag_narrows_the_point_decoder():
    import argparse

    from ihoi_core.sdf.network import HandObjectSDF
    from ihoi_core.training.cli import configs_from_args, register
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    model_cfg, _ = configs_from_args(parser.parse_args(['train', 'data', '-o', 'out',
                                                        '--decoder-hidden', '64']))
    assert model_cfg.decoder.hidden == 64
    assert model_cfg.decoder.layers == ModelConfig().decoder.layers
    widths = {m.out_features for m in HandObjectSDF(model_cfg).decoder.modules()
              if isinstance(m, torch.nn.Linear)}
    assert 64 in widths and ModelConfig().decoder.hidden not in widths


def test_a_student_of_its_own_weights_has_nothing_to_learn(fake_data, tmp_path):
    from ihoi_core.sdf.checkpoint import load_model
    from ihoi_core.training.dataset import load_compact
    from ihoi_core.training.losses import sdf_losses, with_teacher_labels
    teacher_path = train(fake_data, tmp_path / 'teacher', SMALL, TINY, log=lambda *a: None)
    teacher, _ = load_model(teacher_path)
    rng = np.random.default_rng(0)
    samples = load_compact(fake_data, None, 512, rng)
    batch = make_batch(samples, [0, 1], rng, 64, SMALL.encoder.crop_scale, 64,
                       AugmentConfig())
    taught = with_teacher_labels(teacher, batch)
    assert not torch.allclose(taught.sdf, batch.sdf)
    assert sdf_losses(teacher, taught, 0.3, 0.0)['l1'].item() < 1e-6
    assert sdf_losses(teacher, batch, 0.3, 0.0)['l1'].item() > 1e-3
    messages = []
    train(fake_data, tmp_path / 'student', SMALL, replace(TINY, teacher=str(teacher_path)),
          log=messages.append)
    assert any('labels from the teacher' in m for m in messages)
