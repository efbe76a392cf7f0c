"""FoldedQuery (the inference query with the affine inputs folded) equals HandObjectSDF.query."""
from pathlib import Path

import numpy as np
import pytest
import torch

from ihoi_core.sdf import SHIPPED_WEIGHTS
from ihoi_core.sdf.checkpoint import load_model
from ihoi_core.sdf.config import DecoderConfig, EncoderConfig, ModelConfig
from ihoi_core.sdf.folded_query import FoldedQuery
from ihoi_core.sdf.network import HandCondition, HandObjectSDF


def _small(**changes) -> ModelConfig:
    decoder = changes.pop('decoder', DecoderConfig(hidden=32))
    return ModelConfig(EncoderConfig(crop_size=64, stem_channels=8,
                                     stage_channels=(8, 16, 16, 16), pixel_dim=4, global_dim=8),
                       decoder, **changes)


def _inputs(model: HandObjectSDF, batch: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    s = model.cfg.encoder.crop_size
    image = torch.rand(batch, 3, s, s, generator=g)
    K = torch.tensor([[1.4 * s, 0.0, s / 2], [0.0, 1.4 * s, s / 2], [0.0, 0.0, 1.0]])
    c_T_w = torch.eye(4).repeat(batch, 1, 1)
    angle = torch.rand(batch, generator=g)
    c_T_w[:, 0, 0], c_T_w[:, 0, 2] = torch.cos(angle), torch.sin(angle)
    c_T_w[:, 2, 0], c_T_w[:, 2, 2] = -torch.sin(angle), torch.cos(angle)
    c_T_w[:, :3, 3] = torch.tensor([0.02, -0.01, 0.45]) + 0.02 * torch.rand(batch, 3, generator=g)
    hand = HandCondition(0.3 * torch.randn(batch, 15, 3, generator=g),
                         1.0 + 0.1 * torch.rand(batch, generator=g), c_T_w)
    points = 2.0 * torch.rand(batch, 500, 3, generator=g) - 1.0
    with torch.no_grad():
        features = model.encode(image, K.expand(batch, 3, 3))
    return points, features, hand


@pytest.mark.parametrize('cfg', [
    _small(), _small(conditioning='none'), _small(conditioning='raw_pose'),
    _small(point_frequencies=0, joint_frequencies=0), _small(joint_frequencies=2),
    _small(decoder=DecoderConfig(hidden=24, layers=4, skip_layer=1, activation='softplus')),
], ids=['joints', 'none', 'raw_pose', 'no_frequencies', 'two_joint_octaves', 'softplus'])
@pytest.mark.parametrize('batch', [1, 2])
def test_folded_query_equals_the_module_query(cfg, batch):
    torch.manual_seed(0)
    model = HandObjectSDF(cfg).eval()
    for p in model.decoder.parameters():  # away from the near-constant initial output
        torch.nn.init.normal_(p, 0.0, 0.3)
    points, features, hand = _inputs(model, batch)
    with torch.no_grad():
        expected = model.query(points, features, hand)
        folded = FoldedQuery(model)(points, features, hand)
    assert expected.std() > 0.05
    torch.testing.assert_close(folded, expected, atol=1e-4 * float(expected.abs().max()),
                               rtol=0.0)


@pytest.mark.skipif(not Path(SHIPPED_WEIGHTS).exists(), reason='shipped weights not present')
def test_folded_query_equals_the_shipped_model_to_1e_5():
    model = load_model(Path(SHIPPED_WEIGHTS))[0]
    points, features, hand = _inputs(model, 1, seed=3)
    with torch.inference_mode():
        expected = model.query(points, features, hand)
        folded = FoldedQuery(model)(points, features, hand)
    assert float((expected < 0).float().mean()) < 1.0
    np.testing.assert_allclose(folded.numpy(), expected.numpy(), atol=1e-5, rtol=0.0)
