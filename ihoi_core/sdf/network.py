"""HandObjectSDF: the articulation-conditioned implicit SDF network (a plain, stateless module).

`encode(image_crop, crop_K)` runs the image encoder once; `query(n_points, features, hand)` returns
the signed distance at any number of points for that image and hand. Prediction is in the
normalized frame of the conditioning hand (frames.py), in normalized units: multiply by
NORM_HALF_SIZE_M for metres. Both are differentiable in the points and the hand's parameters.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from ihoi_core.frames import NORM_HALF_SIZE_M
from ihoi_core.sdf.articulation import (HandCondition, encode_points, normalized_to_wrist,
                                        point_input_dims, sample_input_dim)
from ihoi_core.sdf.config import ModelConfig
from ihoi_core.sdf.decoder import SDFDecoder
from ihoi_core.sdf.encoder import ImageEncoder, sample_levels


@dataclass
class ImageFeatures:
    """What `encode` returns: the crop's features and its camera."""

    levels: list[torch.Tensor]  # [(B, pixel_dim, h, w)] pyramid levels covering the crop
    global_feature: torch.Tensor  # (B, G)
    crop_K: torch.Tensor  # (B, 3, 3) intrinsics of the crop, pixels
    crop_size: int  # crop side, pixels


class HandObjectSDF(nn.Module):
    """Image crop + hand -> signed distance of the held object at normalized-frame points."""

    def __init__(self, cfg: ModelConfig = ModelConfig()):
        super().__init__()
        self.cfg = cfg
        enc = cfg.encoder
        self.encoder = ImageEncoder(enc, enc.pixel_dim)
        pixel_dims = [enc.pixel_dim] * len(enc.stage_channels)
        self.decoder = SDFDecoder(sum(point_input_dims(cfg) + pixel_dims),
                                  sample_input_dim(cfg) + enc.global_dim, cfg.decoder)

    def encode(self, image_crop: torch.Tensor, crop_K: torch.Tensor) -> ImageFeatures:
        """image_crop: (B, 3, S, S) float RGB in [0, 1]; crop_K: (B, 3, 3) its intrinsics."""
        levels, global_feature = self.encoder(image_crop)
        return ImageFeatures(levels, global_feature, crop_K.to(image_crop.dtype),
                             image_crop.shape[-1])

    def query(self, n_points: torch.Tensor, features: ImageFeatures,
              hand: HandCondition) -> torch.Tensor:
        """n_points: (B, N, 3) normalized frame of `hand` -> (B, N) SDF, normalized units."""
        c_R_w, c_t_w = hand.c_T_w[:, :3, :3], hand.c_T_w[:, :3, 3]
        c_points = normalized_to_wrist(n_points) @ c_R_w.transpose(1, 2) + c_t_w[:, None]
        c_centre = normalized_to_wrist(n_points.new_zeros(1, 1, 3)) @ c_R_w.transpose(1, 2) \
            + c_t_w[:, None]  # (B, 1, 3) the normalized box's centre
        rel_depth = (c_points[..., 2] - c_centre[..., 2]) / NORM_HALF_SIZE_M
        uvw = c_points @ features.crop_K.transpose(1, 2)
        crop_uv = uvw[..., :2] / uvw[..., 2:].clamp_min(1e-3)
        pixel = sample_levels(features.levels, crop_uv, features.crop_size)
        per_point, per_sample = encode_points(n_points, rel_depth, hand, self.cfg)
        per_sample = torch.cat([per_sample, features.global_feature], 1)
        return self.decoder(torch.cat(per_point + pixel, -1), per_sample)

    def forward(self, image_crop: torch.Tensor, crop_K: torch.Tensor, n_points: torch.Tensor,
                hand: HandCondition) -> torch.Tensor:
        """encode then query: (B, N) SDF, normalized units."""
        return self.query(n_points, self.encode(image_crop, crop_K), hand)
