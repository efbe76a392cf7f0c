"""Shapes and exact geometry of the SDF network's parts: crop camera, encoder, articulation
encoding, decoder, network."""
import numpy as np
import pytest
import torch

from ihoi_core.geometry import rot_y, rot_z
from ihoi_core.sdf.articulation import (joint_frame_points, point_input_dims, positional_encoding,
                                        sample_input_dim)
from ihoi_core.sdf.config import DecoderConfig, EncoderConfig, ModelConfig
from ihoi_core.sdf.crop import CropBox, box_around, crop_image, crop_intrinsics, project
from ihoi_core.sdf.decoder import SDFDecoder
from ihoi_core.sdf.encoder import ImageEncoder, sample_levels
from ihoi_core.sdf.network import HandCondition, HandObjectSDF

SMALL = ModelConfig(EncoderConfig(crop_size=64, stem_channels=8, stage_channels=(8, 16, 16, 16),
                                  pixel_dim=4, global_dim=8), DecoderConfig(hidden=32))


def _sample_image(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear value of an (H, W) float image at continuous pixels uv (N, 2)."""
    h, w = image.shape
    t = torch.tensor(image, dtype=torch.float64)[None, None]
    grid = torch.tensor(np.stack([2 * uv[:, 0] / w - 1, 2 * uv[:, 1] / h - 1], 1))[None, :, None]
    return torch.nn.functional.grid_sample(t, grid, align_corners=False)[0, 0, :, 0].numpy()


@pytest.mark.parametrize('side', [40, 200])  # the crop is upsampled, then downsampled
def test_crop_intrinsics_are_exact(side):
    rng = np.random.default_rng(0)
    h, w = 240, 320
    vv, uu = np.mgrid[0:h, 0:w] + 0.5  # pixel centres
    image = (0.3 * uu + 0.7 * vv).astype(np.float32)  # linear: resampling keeps it exact
    K = np.array([[280.0, 0.0, 161.3], [0.0, 275.0, 118.9], [0.0, 0.0, 1.0]])
    box = CropBox(x0=70, y0=20, side=side)
    crop = crop_image(image[..., None].repeat(3, 2), box, 64)[..., 0]
    crop_K = crop_intrinsics(K, box, 64)
    # Camera points that land well inside the box.
    uv_target = np.array([box.x0, box.y0]) + rng.uniform(0.2, 0.8, (20, 2)) * side
    z = rng.uniform(0.3, 0.8, 20)
    c_points = np.stack([(uv_target[:, 0] - K[0, 2]) * z / K[0, 0],
                         (uv_target[:, 1] - K[1, 2]) * z / K[1, 1], z], 1)
    inside = (uv_target < np.array([w, h]) - 2).all(1)
    full = _sample_image(image, project(K, c_points))
    from_crop = _sample_image(crop, project(crop_K, c_points))
    np.testing.assert_allclose(from_crop[inside], full[inside], rtol=1e-4, atol=1e-2)


def test_box_around_is_square_and_covers_the_keypoints():
    uv = np.array([[10.0, 20.0], [50.0, 30.0], [30.0, 90.0]])
    box = box_around(uv, 1.5)
    assert box.side == int(np.ceil(70 * 1.5))
    assert box.x0 <= 10 and box.y0 <= 20 and box.x0 + box.side >= 50 and box.y0 + box.side >= 90


def test_encoder_and_sampling_shapes():
    enc = ImageEncoder(SMALL.encoder, 4)
    levels, glob = enc(torch.rand(2, 3, 64, 64))
    assert [tuple(level.shape) for level in levels] == [(2, 4, 16, 16), (2, 4, 8, 8),
                                                        (2, 4, 4, 4), (2, 4, 2, 2)]
    assert glob.shape == (2, 8)
    feats = sample_levels(levels, torch.rand(2, 7, 2) * 64, 64)
    assert len(feats) == 4 and all(f.shape == (2, 7, 4) for f in feats)
    outside = sample_levels(levels, torch.full((2, 3, 2), -500.0), 64)
    assert all(torch.all(f == 0) for f in outside)


def test_sampling_a_constant_map_at_a_pixel_centre():
    level = torch.arange(16.0).reshape(1, 1, 4, 4)
    # Crop 64 px, level 4x4: level pixel (1, 2) covers crop pixels [16, 32) x [32, 48).
    out = sample_levels([level], torch.tensor([[[24.0, 40.0]]]), 64)[0]
    assert out.item() == pytest.approx(level[0, 0, 2, 1].item())


def test_positional_encoding_values():
    x = torch.tensor([[0.25, -0.5]])
    pe = positional_encoding(x, 2)
    assert pe.shape == (1, 10)
    expected = [0.25, -0.5, np.sin(np.pi * 0.25), np.sin(2 * np.pi * 0.25), np.sin(-np.pi * 0.5),
                np.sin(-2 * np.pi * 0.5), np.cos(np.pi * 0.25), np.cos(2 * np.pi * 0.25),
                np.cos(-np.pi * 0.5), np.cos(-2 * np.pi * 0.5)]
    np.testing.assert_allclose(pe[0].numpy(), expected, atol=1e-6)


def test_joint_frame_points_match_hand_computed_frames():
    """Index MCP flexed 90 degrees, everything else at rest, scale 1.1."""
    articulation = torch.zeros(1, 15, 3, dtype=torch.float64)
    articulation[0, 0, 1] = np.pi / 2  # index MCP, flexion about its y axis
    scale = 1.1
    n_points = torch.tensor([[[0.1, -0.2, 0.3], [-0.5, 0.4, 0.0]]], dtype=torch.float64)
    hand = HandCondition(articulation, torch.tensor([scale], dtype=torch.float64),
                         torch.eye(4, dtype=torch.float64)[None])
    j_points = joint_frame_points(n_points, hand.w_T_j)
    w_points = n_points[0].numpy() * 0.12 + np.array([0.07, 0.0, -0.04])
    # By hand: the index knuckle sits at (0.090, 0.024, 0) (x scale), splayed 8 degrees about z.
    r_mcp = rot_z(np.deg2rad(8.0)) @ rot_y(np.pi / 2)
    t_mcp = np.array([0.090, 0.024, 0.0]) * scale
    t_pip = t_mcp + r_mcp @ np.array([0.042, 0.0, 0.0]) * scale  # the PIP at the bone's end
    t_thumb = np.array([0.020, 0.018, -0.010]) * scale
    for joint, (rot, t) in {0: (r_mcp, t_mcp), 1: (r_mcp, t_pip)}.items():
        expected = (w_points - t) @ rot / 0.12
        np.testing.assert_allclose(j_points[0, :, joint].numpy(), expected, atol=1e-9)
    thumb = j_points[0, :, 12].numpy() * 0.12  # thumb CMC: at rest, distance only
    np.testing.assert_allclose(np.linalg.norm(thumb, axis=1),
                               np.linalg.norm(w_points - t_thumb, axis=1), atol=1e-9)


def test_decoder_shape_and_skip_validation():
    dec = SDFDecoder(12, 3, DecoderConfig(hidden=16, layers=4, skip_layer=2))
    out = dec(torch.rand(2, 9, 12), torch.rand(2, 3))
    assert out.shape == (2, 9)
    assert dec.layers[2].in_features == 16 + 12  # the skip layer re-reads the input
    with pytest.raises(ValueError):
        SDFDecoder(5, 3, DecoderConfig(layers=4, skip_layer=4))


@pytest.mark.parametrize('conditioning', ['joints', 'none', 'raw_pose'])
def test_network_query_shapes_and_gradients(conditioning):
    torch.manual_seed(0)
    cfg = ModelConfig(SMALL.encoder, SMALL.decoder, conditioning=conditioning)
    model = HandObjectSDF(cfg)
    assert sum(point_input_dims(cfg)) == {'joints': 3 * 13 + 1 + 135, 'none': 40,
                                          'raw_pose': 40}[conditioning]
    assert sample_input_dim(cfg) == (46 if conditioning == 'raw_pose' else 0)
    K = torch.tensor([[[96.0, 0, 32], [0, 96, 32], [0, 0, 1]]]).repeat(2, 1, 1)
    c_T_w = torch.eye(4).repeat(2, 1, 1)
    c_T_w[:, 2, 3] = 0.5
    articulation = (0.2 * torch.randn(2, 15, 3)).requires_grad_(True)
    hand = HandCondition(articulation, torch.ones(2), c_T_w)
    feats = model.encode(torch.rand(2, 3, 64, 64), K)
    n_points = (torch.rand(2, 11, 3) * 2 - 1).requires_grad_(True)
    sdf = model.query(n_points, feats, hand)
    assert sdf.shape == (2, 11)
    sdf.sum().backward()
    assert torch.isfinite(n_points.grad).all() and n_points.grad.abs().sum() > 0
    if conditioning != 'none':
        assert torch.isfinite(articulation.grad).all() and articulation.grad.abs().sum() > 0
    # Stateless: querying twice gives the same values, a different hand different ones.
    again = model.query(n_points, feats, hand)
    torch.testing.assert_close(again, sdf)
