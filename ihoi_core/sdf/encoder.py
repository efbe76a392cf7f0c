"""Image encoder: a small ResNet feature pyramid of our own (no torchvision), and the bilinear
sampling of its levels at the query points' projections (PIFu's pixel-aligned features)."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ihoi_core.sdf.config import EncoderConfig

_MEAN, _STD = 0.5, 0.25  # image normalization of [0, 1] RGB


class BasicBlock(nn.Module):
    """ResNet basic block: two 3x3 convolutions with batch norm and an identity/1x1 shortcut."""

    def __init__(self, cin: int, cout: int, stride: int):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.shortcut = nn.Identity()
        if stride != 1 or cin != cout:
            self.shortcut = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False),
                                          nn.BatchNorm2d(cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = F.relu(self.bn1(self.conv1(x)))
        return F.relu(self.bn2(self.conv2(out)) + self.shortcut(x))


class ImageEncoder(nn.Module):
    """Crop (B, 3, S, S) in [0, 1] -> pyramid levels [(B, out_dim, S/4, S/4), (.., S/8), ...]
    one per stage (each stage's output through a 1x1 convolution), and a global feature
    (B, global_dim). `extra_channels` more input channels (already normalized) may follow the
    RGB ones, such as the depth channels of network.py."""

    def __init__(self, cfg: EncoderConfig, out_dim: int, extra_channels: int = 0):
        super().__init__()
        self.stem = nn.Sequential(nn.Conv2d(3 + extra_channels, cfg.stem_channels, 5, 2, 2,
                                            bias=False),
                                  nn.BatchNorm2d(cfg.stem_channels), nn.ReLU(inplace=True))
        stages, cin = [], cfg.stem_channels
        for cout in cfg.stage_channels:
            blocks = [BasicBlock(cin, cout, 2)]
            blocks += [BasicBlock(cout, cout, 1) for _ in range(cfg.blocks_per_stage - 1)]
            stages.append(nn.Sequential(*blocks))
            cin = cout
        self.stages = nn.ModuleList(stages)
        self.lateral = nn.ModuleList(nn.Conv2d(c, out_dim, 1) for c in cfg.stage_channels)
        self.global_fc = nn.Linear(cfg.stage_channels[-1], cfg.global_dim)

    def forward(self, image: torch.Tensor, extra: torch.Tensor | None = None
                ) -> tuple[list[torch.Tensor], torch.Tensor]:
        """image: (B, 3, S, S) RGB in [0, 1]; extra: (B, extra_channels, S, S) or None."""
        x = (image - _MEAN) / _STD
        if extra is not None:
            x = torch.cat([x, extra.to(x.dtype)], 1)
        x = self.stem(x)
        levels = []
        for stage, lateral in zip(self.stages, self.lateral):
            x = stage(x)
            levels.append(lateral(x))
        return levels, F.relu(self.global_fc(x.mean(dim=(2, 3))))


def sample_levels(levels: list[torch.Tensor], crop_uv: torch.Tensor, crop_size: int,
                  channels_first: bool = False) -> list[torch.Tensor]:
    """Bilinear features at crop pixel coordinates, at every level.

    levels: [(B, C, h, w)] feature maps covering the whole crop; crop_uv: (B, N, 2) continuous
    pixels of the crop (pixel i covers [i, i + 1)); returns one (B, N, C) per level, or
    (B, C, N) with channels_first, zero for points that project outside the crop.
    """
    grid = (2.0 * crop_uv / crop_size - 1.0)[:, :, None, :]  # (B, N, 1, 2), align_corners=False
    sampled = [F.grid_sample(level, grid, mode='bilinear', padding_mode='zeros',
                             align_corners=False)[..., 0] for level in levels]
    return sampled if channels_first else [values.transpose(1, 2) for values in sampled]
