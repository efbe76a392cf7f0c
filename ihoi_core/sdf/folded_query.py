"""HandObjectSDF.query for inference, rearranged to do less work per point, same values.

The decoder's per-point input (articulation.py) holds parts that are affine in the point: the
point itself, its relative depth and its 15 joint-frame coordinates (49 of its columns). Their
share of the first layer and of the skip layer is folded, per image and hand, into one 3-column
weight. The first layer and the skip layer's per-point half then run as one matrix product, so
neither the skip layer's input nor the linear parts are ever concatenated, and all the sines and
cosines come from one affine map of the point. Results equal model.query to float rounding.
A depth model's two per-point depth inputs (network.py) are not affine in the point: they are
computed as model.query does and join the product as ordinary columns.
"""
from __future__ import annotations

import math

import torch

from ihoi_core.frames import NORM_CENTER_W, NORM_HALF_SIZE_M
from ihoi_core.hand_model import NUM_ARTICULATED
from ihoi_core.sdf.articulation import HandCondition, point_input_dims
from ihoi_core.sdf.encoder import sample_levels
from ihoi_core.sdf.network import (DEPTH_CHANNELS, HandObjectSDF, ImageFeatures,
                                   observed_depth_inputs)


class FoldedQuery:
    """A callable like model.query(n_points, features, hand) -> (B, N) SDF, normalized units,
    for inference (its activations work in place: not for training). The model's weights are
    read at every fold, so it follows a model that changes; fold once per image and hand to
    query many chunks of points."""

    def __init__(self, model: HandObjectSDF):
        cfg = model.cfg
        self.model = model
        self.joints = cfg.conditioning == 'joints'
        self.point_frequencies = cfg.point_frequencies
        self.joint_frequencies = cfg.joint_frequencies if self.joints else 0
        # The original input's columns by role, in articulation.point_input_dims' order.
        roles = [('point', 3)]
        if self.point_frequencies:
            roles += [('sin', 3 * self.point_frequencies), ('cos', 3 * self.point_frequencies)]
        roles += [('depth', 1)]
        if self.joints:
            roles += [('joint', 3 * NUM_ARTICULATED)]
            if self.joint_frequencies:
                roles += [('sin', 3 * NUM_ARTICULATED * self.joint_frequencies),
                          ('cos', 3 * NUM_ARTICULATED * self.joint_frequencies)]
        assert sum(d for _, d in roles) == sum(point_input_dims(cfg))
        enc = cfg.encoder
        roles += [('pixel', enc.pixel_dim * len(enc.stage_channels))]
        if cfg.depth_inputs:
            roles += [('observed', DEPTH_CHANNELS)]
        self.cols: dict[str, list[int]] = {}
        start = 0
        for role, dim in roles:
            self.cols.setdefault(role, []).extend(range(start, start + dim))
            start += dim

    def _angles_map(self, joint_map: tuple[torch.Tensor, torch.Tensor] | None, batch: int,
                    dtype) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, 3, D) and (B, 1, D): the sine/cosine arguments as n_points @ G + g, in the
        order of self.cols['sin']; joint_map: _joint_map's (A, b), None without joints."""
        parts_G, parts_g = [], []
        if self.point_frequencies:
            freqs = (2.0 ** torch.arange(self.point_frequencies, dtype=dtype)) * math.pi
            G = torch.zeros(3, 3, self.point_frequencies, dtype=dtype)
            G[torch.arange(3), torch.arange(3)] = freqs  # column d L + k: 2^k pi n_d
            parts_G.append(G.reshape(1, 3, -1).expand(batch, -1, -1))
            parts_g.append(torch.zeros(batch, 1, 3 * self.point_frequencies, dtype=dtype))
        if self.joint_frequencies:
            A, b = joint_map  # j_points = n_points @ A + b, (B, 3, 45)
            freqs = (2.0 ** torch.arange(self.joint_frequencies, dtype=dtype)) * math.pi
            parts_G.append((A[..., None] * freqs).flatten(-2))
            parts_g.append((b[..., None] * freqs).flatten(-2))
        if not parts_G:
            return torch.zeros(batch, 3, 0, dtype=dtype), torch.zeros(batch, 1, 0, dtype=dtype)
        return torch.cat(parts_G, -1), torch.cat(parts_g, -1)

    @staticmethod
    def _joint_map(hand: HandCondition, dtype) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, 3, 45) A and (B, 1, 45) b with j_points = n_points @ A + b (joint_frame_points
        as an affine map of the normalized point)."""
        w_R_j = hand.w_T_j[:, 1:, :3, :3].to(dtype)  # (B, 15, 3, 3)
        w_t_j = hand.w_T_j[:, 1:, :3, 3].to(dtype)
        batch = w_R_j.shape[0]
        A_w = w_R_j.permute(0, 2, 1, 3).reshape(batch, 3, 3 * NUM_ARTICULATED)
        b_w = -torch.einsum('bjkl,bjk->bjl', w_R_j, w_t_j).reshape(batch, 1, -1)
        centre = torch.as_tensor(NORM_CENTER_W, dtype=dtype)
        # wrist = n H + centre: j = (wrist @ A_w + b_w) / H = n @ A_w + (centre @ A_w + b_w) / H
        return A_w, (centre[None, None] @ A_w + b_w) / NORM_HALF_SIZE_M

    def __call__(self, n_points: torch.Tensor, features: ImageFeatures,
                 hand: HandCondition) -> torch.Tensor:
        """n_points: (B, N, 3) normalized frame of `hand` -> (B, N) SDF, normalized units."""
        return self.fold(features, hand)(n_points)

    def fold(self, features: ImageFeatures, hand: HandCondition) -> 'FoldedHands':
        """The per-image-and-hand part of the query, computed once for all its points."""
        model, dec = self.model, self.model.decoder
        dtype = dec.layers[0].weight.dtype  # the points' too
        hidden = dec.cfg.hidden
        skip = dec.cfg.skip_layer
        c_R_w = hand.c_T_w[:, :3, :3].to(dtype)
        c_t_w = hand.c_T_w[:, :3, 3].to(dtype)
        centre = torch.as_tensor(NORM_CENTER_W, dtype=dtype)
        batch = c_R_w.shape[0]
        # The pixel of each point: uvw = (wrist @ R^T + t) @ K^T, affine in n_points.
        K_T = features.crop_K.transpose(1, 2)
        uv_map = NORM_HALF_SIZE_M * c_R_w.transpose(1, 2) @ K_T  # (B, 3, 3)
        uv_offset = ((centre @ c_R_w.transpose(1, 2)) + c_t_w)[:, None] @ K_T  # (B, 1, 3)
        depth_map = depth_offset = None
        if model.cfg.depth_inputs:  # the camera depth is affine in n_points too
            depth_map = NORM_HALF_SIZE_M * c_R_w[:, 2][:, :, None]  # (B, 3, 1)
            depth_offset = (centre @ c_R_w[:, 2].T)[:, None, None] + c_t_w[:, 2, None, None]
        joint_map = self._joint_map(hand, dtype) if self.joints else None
        G, g = self._angles_map(joint_map, batch, dtype)

        # The per-point weights of layer 0 and of the skip layer's input half, (2h, point_dim).
        w_in = torch.cat([dec.layers[0].weight, dec.layers[skip].weight[:, hidden:]], 0)
        # Linear columns: n itself, rel_depth = n . (row 2 of c_R_w) (the box centre's depth
        # cancels), and the joint-frame coordinates n @ A + b.
        w_n = w_in[:, self.cols['point']][None]  # (1, 2h, 3)
        w_n = w_n + w_in[:, self.cols['depth'][0]][None, :, None] * c_R_w[:, 2][:, None, :]
        bias = torch.cat([dec.layers[0].bias, dec.layers[skip].bias])[None]  # (1, 2h)
        if self.joints:
            A, b = joint_map
            w_j = w_in[:, self.cols['joint']]  # (2h, 45)
            w_n = w_n + w_j @ A.transpose(1, 2)
            bias = bias + (b @ w_j.T)[:, 0]
        sample = (self._raw_pose_sample(hand, features) if model.cfg.conditioning == 'raw_pose'
                  else features.global_feature)
        bias = bias + torch.cat([dec.sample_in(sample), dec.sample_skip(sample)], 1)
        fixed = [w_in[:, self.cols.get(role, [])][None].expand(len(w_n), -1, -1)
                 for role in ('sin', 'cos', 'pixel', 'observed')]
        weight = torch.cat([fixed[0], fixed[1], w_n, fixed[2], fixed[3]], 2)
        return FoldedHands(model, features, uv_map, uv_offset, depth_map, depth_offset,
                           G.transpose(1, 2).contiguous(), g.transpose(1, 2).contiguous(),
                           weight, bias[:, :, None])

    @staticmethod
    def _raw_pose_sample(hand: HandCondition, features: ImageFeatures) -> torch.Tensor:
        batch = hand.articulation.shape[0]
        return torch.cat([hand.articulation.reshape(batch, -1), (hand.scale - 1.0)[:, None],
                          features.global_feature], 1)


class FoldedHands:
    """FoldedQuery.fold's result: a callable (B, N, 3) normalized points -> (B, N) SDF. It
    works channels first (B, features, N): the sampled image features come that way, and each
    input block is then one contiguous copy."""

    def __init__(self, model: HandObjectSDF, features: ImageFeatures, uv_map, uv_offset,
                 depth_map, depth_offset, angles_map, angles_offset, weight, bias):
        self.model, self.features = model, features
        self.uv_map, self.uv_offset = uv_map, uv_offset
        self.depth_map, self.depth_offset = depth_map, depth_offset
        self.angles_map, self.angles_offset = angles_map, angles_offset  # (B, A, 3), (B, A, 1)
        self.weight, self.bias = weight, bias  # (B, 2h, D), (B, 2h, 1)

    def __call__(self, n_points: torch.Tensor) -> torch.Tensor:
        return self.decoder_tail(self.decoder_input(n_points))

    def decoder_input(self, n_points: torch.Tensor) -> torch.Tensor:
        """(B, N, 3) -> the folded product's inputs, (B, D, N): weight @ inputs + bias are
        layer 0's pre-activation and then the skip layer's per-point term."""
        features = self.features
        uvw = torch.baddbmm(self.uv_offset, n_points, self.uv_map)
        crop_uv = uvw[..., :2] / uvw[..., 2:].clamp_min(1e-3)
        pixel = sample_levels(features.levels, crop_uv, features.crop_size, channels_first=True)
        if self.depth_map is not None:
            c_depth = torch.baddbmm(self.depth_offset, n_points, self.depth_map)[..., 0]
            pixel.append(observed_depth_inputs(c_depth, crop_uv, features.depth_crop,
                                               features.crop_size,
                                               self.model.cfg.depth_clamp).transpose(1, 2))
        n_first = n_points.transpose(1, 2)
        parts = [n_first] + pixel
        if self.angles_map.shape[1]:
            angles = torch.baddbmm(self.angles_offset, self.angles_map, n_first)
            parts = [torch.sin(angles), torch.cos(angles)] + parts
        return torch.cat(parts, 1)

    def decoder_tail(self, inputs: torch.Tensor) -> torch.Tensor:
        """decoder_input's (B, D, N) -> (B, N) SDF: the product, then the decoder's layers."""
        dec = self.model.decoder
        hidden, skip = dec.cfg.hidden, dec.cfg.skip_layer
        batch = len(inputs)
        both = torch.baddbmm(self.bias, self.weight, inputs)  # (B, 2h, N)
        x, skip_term = _activate(dec, both[:, :hidden]), both[:, hidden:]
        for i in range(1, dec.cfg.layers):
            layer = dec.layers[i]
            if i == skip:
                x = torch.baddbmm(skip_term, layer.weight[:, :hidden].expand(batch, -1, -1), x)
            else:
                x = torch.baddbmm(layer.bias[:, None], layer.weight.expand(batch, -1, -1), x)
            x = _activate(dec, x)
        out = dec.out
        return torch.baddbmm(out.bias[:, None], out.weight.expand(batch, -1, -1), x)[:, 0]


def _activate(decoder, x: torch.Tensor) -> torch.Tensor:
    """The decoder's activation, in place where it can be (x is a temporary)."""
    return torch.relu_(x) if decoder.cfg.activation == 'relu' else decoder._act(x)
