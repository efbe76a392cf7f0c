"""The depth model (ModelConfig.depth_inputs): old weights unchanged, forward with and without
depth, the per-point depth gap on synthetic planes, the folded query and the object stage."""
from pathlib import Path

import numpy as np
import pytest
import torch

from ihoi_core.frames import NORM_HALF_SIZE_M
from ihoi_core.sdf import SHIPPED_WEIGHTS
from ihoi_core.sdf.checkpoint import FORMAT, load_model, save_atomic
from ihoi_core.sdf.config import DecoderConfig, EncoderConfig, ModelConfig
from ihoi_core.sdf.crop import CropBox, crop_intrinsics
from ihoi_core.sdf.depth_crop import crop_depth
from ihoi_core.sdf.folded_query import FoldedQuery
from ihoi_core.sdf.network import HandCondition, HandObjectSDF, observed_depth_inputs
from ihoi_core.sdf.object_model import SDFObjectModel
from test_sdf_object_model import IMAGE, INTR, _hand

SMALL = ModelConfig(EncoderConfig(crop_size=64, stem_channels=8, stage_channels=(8, 16, 16, 16),
                                  pixel_dim=4, global_dim=8), DecoderConfig(hidden=32))
DEPTH = ModelConfig(SMALL.encoder, SMALL.decoder, depth_inputs=True)


def _inputs(batch: int = 1, size: int = 64, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    image = torch.rand(batch, 3, size, size, generator=g)
    K = torch.tensor([[1.4 * size, 0.0, size / 2], [0.0, 1.4 * size, size / 2],
                      [0.0, 0.0, 1.0]]).expand(batch, 3, 3)
    c_T_w = torch.eye(4).repeat(batch, 1, 1)
    c_T_w[:, :3, 3] = torch.tensor([0.0, 0.0, 0.45]) + 0.02 * torch.rand(batch, 3, generator=g)
    hand = HandCondition(0.3 * torch.randn(batch, 15, 3, generator=g), torch.ones(batch), c_T_w)
    points = 2.0 * torch.rand(batch, 400, 3, generator=g) - 1.0
    # a wall at 0.5 m with a hole: readings through most of the box's depth range
    depth = torch.full((batch, 1, size, size), 0.5)
    depth[..., 20:30, 20:30] = 0.0
    return image, K, hand, points, depth


def _away_from_init(model: HandObjectSDF) -> HandObjectSDF:
    torch.manual_seed(1)
    for p in model.decoder.parameters():  # away from the near-constant initial output
        torch.nn.init.normal_(p, 0.0, 0.3)
    return model.eval()


def test_a_config_without_the_key_is_an_rgb_model():
    old = ModelConfig().to_dict()
    del old['depth_inputs'], old['depth_clamp']
    assert ModelConfig.from_dict(old) == ModelConfig()
    assert not ModelConfig.from_dict(old).depth_inputs


@pytest.mark.skipif(not Path(SHIPPED_WEIGHTS).exists(), reason='shipped weights not present')
def test_shipped_weights_are_an_rgb_model_that_ignores_depth():
    model, _ = load_model(SHIPPED_WEIGHTS)
    assert not model.cfg.depth_inputs and model.encoder.stem[0].in_channels == 3
    torch.set_num_threads(1)
    g = torch.Generator().manual_seed(0)
    crop = torch.rand(1, 3, 128, 128, generator=g)
    K = torch.tensor([[[190.0, 0, 64], [0, 190.0, 64], [0, 0, 1]]])
    c_T_w = torch.eye(4)[None].clone()
    c_T_w[0, :3, 3] = torch.tensor([0.01, -0.02, 0.45])
    hand = HandCondition(0.2 * torch.rand(1, 15, 3, generator=g), torch.ones(1), c_T_w)
    points = torch.rand(1, 512, 3, generator=g) * 2 - 1
    with torch.no_grad():
        plain = model.query(points, model.encode(crop, K), hand)
        given_depth = model.query(points, model.encode(crop, K, torch.ones(1, 1, 128, 128),
                                                       hand), hand)
    assert torch.isfinite(plain).all()
    assert torch.equal(plain, given_depth)  # an RGB model ignores depth, bit for bit


def test_depth_model_runs_with_and_without_depth():
    model = _away_from_init(HandObjectSDF(DEPTH))
    assert model.encoder.stem[0].in_channels == 5
    image, K, hand, points, depth = _inputs(batch=2)
    with torch.no_grad():
        absent = model(image, K, points, hand)
        zeros = model(image, K, points, hand, torch.zeros_like(depth))
        present = model(image, K, points, hand, depth)
    assert absent.shape == present.shape == (2, 400)
    assert torch.isfinite(absent).all() and torch.isfinite(present).all()
    torch.testing.assert_close(absent, zeros, rtol=0, atol=0)  # no depth = no readings
    assert (present - absent).abs().mean() > 1e-3  # the depth changes the prediction
    with pytest.raises(ValueError, match='conditioning hand'):
        model.encode(image, K, depth)


def test_the_point_depth_gap_is_exact_on_planes():
    """Two fronto-parallel planes (0.4 m left, 0.55 m right), a hole: crop_depth then the gap."""
    K = np.array([[200.0, 0.0, 80.0], [0.0, 200.0, 60.0], [0.0, 0.0, 1.0]])
    depth_m = np.full((120, 160), 0.55, np.float32)
    depth_m[:, :80] = 0.4
    depth_m[50:70, 100:120] = 0.0  # no reading
    box = CropBox(20, 10, 100)
    crop_K = crop_intrinsics(K, box, 64)
    crop = crop_depth(depth_m, K, crop_K, 64)
    # Points at known camera positions: away from the step, one in the hole, one outside.
    pixels = np.array([[40.0, 30.0], [105.0, 90.0], [110.0, 60.0], [60.0, 20.0], [500.0, 20.0]])
    z = np.array([0.38, 0.57, 0.5, 0.46, 0.5])
    plane = np.array([0.4, 0.55, np.nan, 0.4, np.nan])
    c_points = np.concatenate([(pixels - K[:2, 2]) / K[[0, 1], [0, 1]] * z[:, None],
                               z[:, None]], 1)
    uvw = c_points @ crop_K.T
    crop_uv = torch.tensor(uvw[:, :2] / uvw[:, 2:], dtype=torch.float32)[None]
    out = observed_depth_inputs(torch.tensor(z, dtype=torch.float32)[None], crop_uv,
                                torch.from_numpy(crop)[None, None], 64, 0.25)[0].numpy()
    gap = np.clip((z - plane) / NORM_HALF_SIZE_M, -0.25, 0.25)
    np.testing.assert_allclose(out[[0, 1], 0], gap[[0, 1]], rtol=0, atol=1e-6)
    assert out[3, 0] == pytest.approx(0.25)  # 6 cm behind, clamped
    np.testing.assert_array_equal(out[:, 1], [1, 1, 0, 1, 0])
    np.testing.assert_array_equal(out[[2, 4], 0], [0, 0])
    # crop_depth picks whole readings (no blend at the step or the hole's rim)
    assert set(np.unique(crop)) <= {0.0, np.float32(0.4), np.float32(0.55)}


@pytest.mark.parametrize('batch', [1, 2])
def test_folded_query_equals_the_module_query_for_a_depth_model(batch):
    model = _away_from_init(HandObjectSDF(DEPTH))
    image, K, hand, points, depth = _inputs(batch)
    with torch.no_grad():
        for crop in (depth, None):
            features = model.encode(image, K, crop, hand)
            expected = model.query(points, features, hand)
            folded = FoldedQuery(model)(points, features, hand)
            assert expected.std() > 0.05
            torch.testing.assert_close(folded, expected,
                                       atol=1e-4 * float(expected.abs().max()), rtol=0.0)


def test_object_model_gives_a_depth_model_the_frames_depth(tmp_path):
    torch.manual_seed(0)
    path = tmp_path / 'w.pt'
    save_atomic({'format': FORMAT, 'model_config': DEPTH.to_dict(),
                 'state_dict': _away_from_init(HandObjectSDF(DEPTH)).state_dict()}, path)
    om = SDFObjectModel(path)
    depth_m = np.full((INTR.height, INTR.width), 0.5, np.float32)
    depth_m[:, :100] = 0.0
    for handedness in ('right', 'left'):
        with_depth = om.encode(IMAGE, INTR, _hand(handedness), depth_m)
        crop = with_depth.features.depth_crop[0, 0].numpy()
        assert set(np.unique(crop)) == {0.0, np.float32(0.5)}
        # the left hand's crop is of the mirrored image: the hole moves to the other side
        hole_side = crop[:, :32].mean() < crop[:, 32:].mean()
        assert hole_side == (handedness == 'right')
        without = om.encode(IMAGE, INTR, _hand(handedness))
        assert not without.features.depth_crop.any()
        points = np.random.default_rng(0).uniform(-1, 1, (300, 3)).astype(np.float32)
        assert np.abs(om.sdf_function(with_depth)(points)
                      - om.sdf_function(without)(points)).mean() > 1e-3
    rgb = SDFObjectModel(model=HandObjectSDF(SMALL))
    assert rgb.encode(IMAGE, INTR, _hand(), depth_m).features.depth_crop is None



def test_the_network_does_not_see_the_room_behind_the_hand(tmp_path):
    from dataclasses import replace
    from ihoi_core.sdf.config import InferenceConfig
    path = tmp_path / 'w.pt'
    save_atomic({'format': FORMAT, 'model_config': DEPTH.to_dict(),
                 'state_dict': _away_from_init(HandObjectSDF(DEPTH)).state_dict()}, path)
    hand = _hand()
    wrist_z = float(hand.c_T_w[2, 3])
    depth_m = np.full((INTR.height, INTR.width), 2.0, np.float32)  # a wall behind the hand
    depth_m[:, 150:] = wrist_z + 0.05  # and an object near it
    crops = {}
    for behind in (0.25, None):
        om = SDFObjectModel(path, replace(InferenceConfig(), network_depth_behind_wrist_m=behind))
        crops[behind] = om.encode(IMAGE, INTR, hand, depth_m).features.depth_crop[0, 0].numpy()
    assert set(np.unique(crops[None])) == {np.float32(2.0), np.float32(wrist_z + 0.05)}
    assert set(np.unique(crops[0.25])) == {0.0, np.float32(wrist_z + 0.05)}
    assert np.array_equal(crops[0.25] > 0, crops[None] < 1.0)


def test_a_wall_just_behind_the_hand_reaches_neither_the_network_nor_the_object(tmp_path):
    from dataclasses import replace
    path = tmp_path / 'w.pt'
    save_atomic({'format': FORMAT, 'model_config': DEPTH.to_dict(),
                 'state_dict': _away_from_init(HandObjectSDF(DEPTH)).state_dict()}, path)
    hand = _hand()
    wrist = np.asarray(hand.c_T_w)[:3, 3]
    cloud = wrist + np.random.default_rng(0).uniform(-0.03, 0.03, (200, 3))  # the hand's mesh
    hand = replace(hand, c_mesh_vertices=cloud)
    depth_m = np.full((INTR.height, INTR.width), wrist[2] + 0.1, np.float32)  # a wall behind
    om = SDFObjectModel(path)
    seen = []
    encode = om.encode
    om.encode = lambda *args: seen.append(args[3]) or encode(*args)
    walled, _, status = om.predict_grid(IMAGE, INTR, hand, depth_m)
    assert status == 'ok' and len(seen) == 1
    assert seen[0].max() == 0.0  # every reading is the wall's: none is left for the network
    empty, _, _ = om.predict_grid(IMAGE, INTR, hand, np.zeros_like(depth_m))
    # the wall only carves the free space in front of it: no object surface is added
    assert not ((walled < 0) & (empty >= 0)).any()


def test_a_depth_run_started_from_rgb_weights_computes_the_rgb_model(tmp_path):
    from ihoi_core.sdf.checkpoint import WeightsError
    from ihoi_core.training.train import start_from
    rgb = _away_from_init(HandObjectSDF(SMALL))
    for p in rgb.encoder.parameters():  # the stem's RGB weights matter too
        p.data.add_(0.05 * torch.randn_like(p))
    save_atomic({'format': FORMAT, 'model_config': SMALL.to_dict(),
                 'state_dict': rgb.state_dict()}, tmp_path / 'rgb.pt')
    depth_model = HandObjectSDF(DEPTH)
    start_from(depth_model, tmp_path / 'rgb.pt')
    depth_model.eval()
    image, K, hand, points, depth = _inputs(batch=2)
    with torch.no_grad():
        expected = rgb(image, K, points, hand)
        for observed in (None, depth):  # the depth inputs start at zero: read, not used
            torch.testing.assert_close(depth_model(image, K, points, hand, observed), expected)
    other = ModelConfig(SMALL.encoder, DecoderConfig(hidden=16), depth_inputs=True)
    with pytest.raises(WeightsError, match='another architecture'):
        start_from(HandObjectSDF(other), tmp_path / 'rgb.pt')
