"""DeepSDF-style decoder: an MLP from per-point features to a signed distance, with one skip
connection that re-reads the per-point input, conditioned on a per-sample vector.

Concatenating a per-sample vector c to every point's input x equals adding W_c c to the layer's
pre-activation; it is computed once per sample instead of once per point.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ihoi_core.sdf.config import DecoderConfig


class SDFDecoder(nn.Module):
    """(B, N, point_dim) per-point and (B, sample_dim) per-sample features -> (B, N) SDF."""

    def __init__(self, point_dim: int, sample_dim: int, cfg: DecoderConfig):
        super().__init__()
        if not 0 < cfg.skip_layer < cfg.layers:
            raise ValueError(f'skip_layer must be in 1..{cfg.layers - 1}, got {cfg.skip_layer}')
        if cfg.activation not in ('relu', 'softplus'):
            raise ValueError(f"activation must be 'relu' or 'softplus', got {cfg.activation!r}")
        self.cfg = cfg
        h = cfg.hidden
        self.layers = nn.ModuleList()
        for i in range(cfg.layers):
            cin = point_dim if i == 0 else h + (point_dim if i == cfg.skip_layer else 0)
            self.layers.append(nn.Linear(cin, h))
        self.sample_in = nn.Linear(sample_dim, h, bias=False)
        self.sample_skip = nn.Linear(sample_dim, h, bias=False)
        self.out = nn.Linear(h, 1)
        nn.init.normal_(self.out.weight, 0.0, 1e-3)
        nn.init.constant_(self.out.bias, 0.1)  # start as 'outside everywhere', a small distance

    def _act(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(x) if self.cfg.activation == 'relu' else F.softplus(x, beta=100.0)

    def forward(self, point_feats: torch.Tensor, sample_feats: torch.Tensor) -> torch.Tensor:
        x = point_feats
        for i, layer in enumerate(self.layers):
            if i == self.cfg.skip_layer:
                x = torch.cat([x, point_feats], -1)
            x = layer(x)
            if i == 0:
                x = x + self.sample_in(sample_feats)[:, None, :]
            elif i == self.cfg.skip_layer:
                x = x + self.sample_skip(sample_feats)[:, None, :]
            x = self._act(x)
        return self.out(x)[..., 0]
