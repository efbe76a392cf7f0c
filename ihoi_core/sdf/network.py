"""HandObjectSDF: the articulation-conditioned implicit SDF network (a plain, stateless module).

`encode(image_crop, crop_K)` runs the image encoder once; `query(n_points, features, hand)` returns
the signed distance at any number of points for that image and hand. Prediction is in the
normalized frame of the conditioning hand (frames.py), in normalized units: multiply by
NORM_HALF_SIZE_M for metres. Both are differentiable in the points and the hand's parameters.

With `ModelConfig.depth_inputs` the network also reads an aligned depth image, cropped like the
image (`depth_crop`: (B, 1, S, S) metres, 0 = no reading; None = no depth at all, the RGB case):
- the encoder gets two more channels: the observed depth minus the wrist's depth and a validity
  flag (`depth_channels`);
- every point gets two more decoder inputs, raw (not positionally encoded, so that the sign and
  size of the gap stay one linear read-out): its camera depth minus the observed depth at its
  projection, nearest pixel (negative: in front of the surface, free space; slightly positive:
  likely inside), and the validity flag of that pixel (`observed_depth_inputs`).
Both depths are in normalized units (metres / NORM_HALF_SIZE_M), clamped at
+-ModelConfig.depth_clamp, and 0 with a 0 flag where there is no reading.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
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
    # (B, 1, S, S) metres, 0 = no reading, for a depth model (zeros when the frame had no
    # depth); None for an RGB-only model
    depth_crop: torch.Tensor | None = None


DEPTH_CHANNELS = 2  # the encoder's extra inputs of a depth model: relative depth, validity


def depth_channels(depth_crop: torch.Tensor, wrist_depth: torch.Tensor,
                   clamp: float) -> torch.Tensor:
    """The encoder's depth inputs: (B, 1, S, S) metres (0 = no reading) and (B,) the wrist's
    camera depth -> (B, 2, S, S): [clamp((depth - wrist) / H), valid], both 0 where no reading."""
    valid = depth_crop > 0
    relative = ((depth_crop - wrist_depth[:, None, None, None]) / NORM_HALF_SIZE_M)
    relative = torch.where(valid, relative.clamp(-clamp, clamp), torch.zeros_like(relative))
    return torch.cat([relative, valid.to(depth_crop.dtype)], 1)


def observed_depth_inputs(c_depth: torch.Tensor, crop_uv: torch.Tensor, depth_crop: torch.Tensor,
                          crop_size: int, clamp: float) -> torch.Tensor:
    """Per point: c_depth (B, N) metres, its projection crop_uv (B, N, 2) continuous crop
    pixels, depth_crop (B, 1, S, S) metres -> (B, N, 2): [clamp((c_depth - observed) / H),
    valid], observed at the nearest pixel (a bilinear blend would invent depths at edges), both
    0 where there is no reading or the point projects outside the crop."""
    grid = (2.0 * crop_uv / crop_size - 1.0)[:, :, None, :]  # as encoder.sample_levels
    observed = F.grid_sample(depth_crop.to(c_depth.dtype), grid, mode='nearest',
                             padding_mode='zeros', align_corners=False)[:, 0, :, 0]  # (B, N)
    valid = observed > 0
    gap = ((c_depth - observed) / NORM_HALF_SIZE_M).clamp(-clamp, clamp)
    return torch.stack([torch.where(valid, gap, torch.zeros_like(gap)), valid.to(gap.dtype)], -1)


class HandObjectSDF(nn.Module):
    """Image crop + hand -> signed distance of the held object at normalized-frame points."""

    def __init__(self, cfg: ModelConfig = ModelConfig()):
        super().__init__()
        self.cfg = cfg
        enc = cfg.encoder
        depth_dims = [DEPTH_CHANNELS] if cfg.depth_inputs else []
        self.encoder = ImageEncoder(enc, enc.pixel_dim, sum(depth_dims))
        pixel_dims = [enc.pixel_dim] * len(enc.stage_channels)
        self.decoder = SDFDecoder(sum(point_input_dims(cfg) + pixel_dims + depth_dims),
                                  sample_input_dim(cfg) + enc.global_dim, cfg.decoder)

    def encode(self, image_crop: torch.Tensor, crop_K: torch.Tensor,
               depth_crop: torch.Tensor | None = None,
               hand: HandCondition | None = None) -> ImageFeatures:
        """image_crop: (B, 3, S, S) float RGB in [0, 1]; crop_K: (B, 3, 3) its intrinsics.
        depth_crop: (B, 1, S, S) metres (0 = no reading) or None, read by a depth model only
        (see the module doc), which then also needs the conditioning hand."""
        extra = None
        if self.cfg.depth_inputs:
            if depth_crop is None:
                depth_crop = image_crop.new_zeros(image_crop.shape[0], 1, *image_crop.shape[2:])
                extra = image_crop.new_zeros(image_crop.shape[0], DEPTH_CHANNELS,
                                             *image_crop.shape[2:])
            elif hand is None:
                raise ValueError('a depth crop needs the conditioning hand (its wrist depth)')
            else:
                depth_crop = depth_crop.to(image_crop.dtype)
                extra = depth_channels(depth_crop, hand.c_T_w[:, 2, 3].to(image_crop.dtype),
                                       self.cfg.depth_clamp)
        levels, global_feature = self.encoder(image_crop, extra)
        return ImageFeatures(levels, global_feature, crop_K.to(image_crop.dtype),
                             image_crop.shape[-1], depth_crop if self.cfg.depth_inputs else None)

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
        if self.cfg.depth_inputs:
            pixel = pixel + [observed_depth_inputs(c_points[..., 2], crop_uv, features.depth_crop,
                                                   features.crop_size, self.cfg.depth_clamp)]
        return self.decoder(torch.cat(per_point + pixel, -1), per_sample)

    def forward(self, image_crop: torch.Tensor, crop_K: torch.Tensor, n_points: torch.Tensor,
                hand: HandCondition, depth_crop: torch.Tensor | None = None) -> torch.Tensor:
        """encode then query: (B, N) SDF, normalized units."""
        return self.query(n_points, self.encode(image_crop, crop_K, depth_crop, hand), hand)
