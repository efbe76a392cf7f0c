"""Training the depth model (ModelConfig.depth_inputs) on the tiny fixture: the stored depth,
the sensed and dropped depth in batches, a short run that learns, and the CLI flag."""
import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from ihoi_core.data.format import read_shard
from ihoi_core.sdf.checkpoint import load_model, read_checkpoint
from ihoi_core.sdf.config import (AugmentConfig, DecoderConfig, EncoderConfig, ModelConfig,
                                  TrainConfig)
from ihoi_core.sdf.depth_crop import crop_depth
from ihoi_core.training.cli import configs_from_args, register
from ihoi_core.training.dataset import (background_plane, decode_depth_png, load_compact,
                                       make_batch)
from ihoi_core.training.train import train

TINY_DATA = Path(__file__).parents[1] / 'fixtures' / 'grasps_tiny'
DEPTH_SMALL = ModelConfig(EncoderConfig(crop_size=64, stem_channels=8,
                                        stage_channels=(8, 16, 16, 16), pixel_dim=4,
                                        global_dim=8), DecoderConfig(hidden=32),
                          depth_inputs=True)
NO_JITTER = AugmentConfig(mp_pose_probability=0.0, articulation_sigma_rad=0.0,
                          rotation_sigma_rad=0.0, translation_sigma_m=(0, 0, 0), scale_sigma=0.0,
                          crop_scale_jitter=0.0, crop_shift_jitter=0.0, color_jitter=0.0)


def test_the_clean_depth_is_kept_to_the_millimetre():
    samples = load_compact(TINY_DATA, 'train', 256, np.random.default_rng(0), with_depth=True)
    stored = read_shard(TINY_DATA / 'shard_00000.npz')[0].depth
    kept = decode_depth_png(samples[0].depth_png)
    assert kept.shape == stored.shape and (kept > 0).sum() == (stored > 0).sum()
    assert np.abs(kept - stored).max() <= 0.0005 + 1e-6
    rgb = load_compact(TINY_DATA, 'train', 256, np.random.default_rng(0))
    assert rgb[0].depth_png is None


def test_batches_carry_the_sensed_depth_or_none():
    samples = load_compact(TINY_DATA, 'train', 256, np.random.default_rng(0), with_depth=True)
    ids = np.arange(len(samples))
    rng = np.random.default_rng(0)
    val = make_batch(samples, ids, rng, 64, 2.0, 32, None, depth_inputs=True)
    assert val.depth.shape == (len(ids), 1, 64, 64)
    readings = val.depth[val.depth > 0]
    assert len(readings) > 0 and 0.2 < float(readings.median()) < 0.6  # the hands' distance
    assert all(val.depth[i].any() for i in ids)  # validation always has depth
    dropped = make_batch(samples, ids, rng, 64, 2.0, 32,
                         replace(NO_JITTER, depth_absent_probability=1.0), depth_inputs=True)
    assert not dropped.depth.any()
    assert make_batch(samples, ids, rng, 64, 2.0, 32, NO_JITTER).depth is None
    # the sensor's reading, not the clean depth: fewer readings, and noise on them
    clean = crop_depth(decode_depth_png(samples[0].depth_png), samples[0].K,
                       val.crop_K[0].double().numpy(), 64)
    sensed = val.depth[0, 0].numpy()
    assert 0 < (sensed > 0).sum() < (clean > 0).sum()
    both = (sensed > 0) & (clean > 0)
    assert 0 < np.abs(sensed[both] - clean[both]).mean() < 0.005



def test_the_background_plane_fills_only_the_empty_pixels_with_a_plane():
    K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
    depth = np.zeros((240, 320), np.float32)
    depth[100:140, 140:180] = 0.5
    for seed in range(5):
        out = background_plane(depth, K, 0.45, np.random.default_rng(seed), (0.05, 0.35))
        assert np.array_equal(out[100:140, 140:180], depth[100:140, 140:180])
        assert out.min() >= 0.5 - 1e-6
        v, u = np.nonzero((depth == 0) & (out > 0.5 + 1e-4))  # off the near clip: one plane
        z = out[v, u].astype(np.float64)
        X = np.stack([(u + 0.5 - 160) / 300 * z, (v + 0.5 - 120) / 300 * z, z, np.ones_like(z)], 1)
        assert np.linalg.svd(X, compute_uv=False)[-1] / np.sqrt(len(z)) < 1e-4


def test_background_readings_reach_the_network_only_near_the_hand():
    samples = load_compact(TINY_DATA, 'train', 256, np.random.default_rng(0), with_depth=True)
    ids = np.arange(len(samples))
    batch = make_batch(samples, ids, np.random.default_rng(0), 64, 2.0, 32,
                       replace(NO_JITTER, depth_absent_probability=0.0,
                               background_probability=1.0), depth_inputs=True)
    plain = make_batch(samples, ids, np.random.default_rng(0), 64, 2.0, 32,
                       replace(NO_JITTER, depth_absent_probability=0.0), depth_inputs=True)
    wrist_z = batch.hand.c_T_w[:, 2, 3][:, None, None, None]
    assert (batch.depth > 0).sum() > (plain.depth > 0).sum()  # the plane shows
    assert float((batch.depth - wrist_z)[batch.depth > 0].max()) <= 0.25 + 1e-6


def test_a_short_depth_run_learns(tmp_path):
    torch.manual_seed(0)
    cfg = TrainConfig(iterations=60, batch_size=2, points_per_sample=256,
                      points_kept_per_sample=1024, checkpoint_every=60, log_every=1,
                      val_every=60, val_samples=2, threads=1, learning_rate=2e-3,
                      augment=replace(NO_JITTER, depth_absent_probability=0.3))
    latest = train(TINY_DATA, tmp_path, DEPTH_SMALL, cfg, log=lambda *a: None)
    state = read_checkpoint(latest)
    l1 = [r['l1'] for r in state['history']['train']]
    assert len(l1) == 60 and np.mean(l1[-10:]) < 0.7 * np.mean(l1[:5])
    model, _ = load_model(latest)
    assert model.cfg.depth_inputs and model.encoder.stem[0].in_channels == 5


def test_the_cli_flag_makes_a_depth_model():
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    args = parser.parse_args(['train', 'data', '-o', 'out', '--depth-inputs',
                              '--depth-absent-probability', '0.4', '--init-weights', 'v1.pt'])
    model_cfg, cfg = configs_from_args(args)
    assert model_cfg.depth_inputs and cfg.augment.depth_absent_probability == 0.4
    assert cfg.init_weights == 'v1.pt' and not cfg.augment.place_mp_by_depth
    placed = configs_from_args(parser.parse_args(['train', 'data', '-o', 'out', '--depth-inputs',
                                                  '--place-mp-by-depth']))[1]
    assert placed.augment.place_mp_by_depth
    model_cfg, cfg = configs_from_args(parser.parse_args(['train', 'data', '-o', 'out']))
    assert model_cfg == ModelConfig() and cfg == TrainConfig()


def test_fits_with_depth_are_placed_at_the_true_distance_and_keep_their_rays():
    samples = load_compact(TINY_DATA, 'train', 256, np.random.default_rng(0), with_depth=True)
    s = samples[0]
    fit = s.c_T_w.copy()
    fit[:3, 3] *= 1.15  # a fit 15% farther, as the 2D keypoints allow
    samples = [replace(s, mp_detected=True, mp_c_T_w=fit, mp_articulation=s.articulation,
                       mp_hand_scale=s.hand_scale)]
    only_mp = replace(NO_JITTER, mp_pose_probability=1.0, depth_absent_probability=0.0,
                      placement_sigma=0.0)
    batches = [make_batch(samples, np.array([0]), np.random.default_rng(1), 64, 2.0, 32,
                          replace(only_mp, place_mp_by_depth=flag), depth_inputs=True)
               for flag in (False, True)]
    c_T_w = [b.hand.c_T_w[0].double().numpy() for b in batches]
    np.testing.assert_allclose(c_T_w[0][:3, 3], fit[:3, 3], atol=1e-6)
    np.testing.assert_allclose(c_T_w[1][:3, 3], s.c_T_w[:3, 3], atol=1e-6)  # at the truth
    scale = [float(b.hand.scale[0]) for b in batches]
    assert scale[1] == pytest.approx(scale[0] / 1.15, rel=1e-5)
    np.testing.assert_array_equal(batches[0].depth.numpy(), batches[1].depth.numpy())
    without_depth = make_batch(samples, np.array([0]), np.random.default_rng(1), 64, 2.0, 32,
                               replace(only_mp, place_mp_by_depth=True,
                                       depth_absent_probability=1.0), depth_inputs=True)
    np.testing.assert_allclose(without_depth.hand.c_T_w[0, :3, 3].double().numpy(),
                               fit[:3, 3], atol=1e-6)  # RGB-only at run time: the fit as it is


def test_a_checkpoint_from_before_the_depth_option_resumes(tmp_path):
    cfg = TrainConfig(iterations=1, batch_size=1, points_per_sample=32,
                      points_kept_per_sample=256, checkpoint_every=1, log_every=1, val_every=1,
                      val_samples=1, threads=1)
    rgb = replace(DEPTH_SMALL, depth_inputs=False)
    latest = train(TINY_DATA, tmp_path, rgb, cfg, log=lambda *a: None)
    state = read_checkpoint(latest)
    del state['model_config']['depth_inputs'], state['model_config']['depth_clamp']
    torch.save(state, latest)
    messages = []
    train(TINY_DATA, tmp_path, rgb, replace(cfg, iterations=2), log=messages.append)
    assert any('resumed' in m and 'step 1' in m for m in messages)
    assert read_checkpoint(latest)['step'] == 2
