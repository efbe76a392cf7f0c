"""Training losses: L1 on the clamped SDF plus the eikonal term, on one batch."""
from __future__ import annotations

from dataclasses import dataclass, replace

import torch

from ihoi_core.sdf.network import HandCondition, HandObjectSDF


@dataclass
class Batch:
    """One training batch (torch tensors)."""

    image: torch.Tensor  # (B, 3, S, S) float crop in [0, 1]
    crop_K: torch.Tensor  # (B, 3, 3) crop intrinsics, pixels
    n_points: torch.Tensor  # (B, P, 3) query points, normalized frame of the conditioning hand
    sdf: torch.Tensor  # (B, P) true signed distance, normalized units (metres / 0.12)
    hand: HandCondition  # the conditioning hand (true pose, jittered, or MediaPipe-fitted)
    # (B, 1, S, S) the sensor's depth cropped like the image, metres, 0 = no reading (all 0
    # for a sample trained without depth); None for an RGB-only model
    depth: torch.Tensor | None = None


def with_teacher_labels(teacher: HandObjectSDF, batch: Batch) -> Batch:
    """The batch with the teacher network's SDF as the labels (distillation): a student learns
    the teacher's function, conditioned on the same image and hand."""
    with torch.no_grad():
        features = teacher.encode(batch.image, batch.crop_K, batch.depth, batch.hand)
        sdf = teacher.query(batch.n_points, features, batch.hand)
    return replace(batch, sdf=sdf)


def sdf_losses(model: HandObjectSDF, batch: Batch, clamp: float, eikonal_weight: float,
               eikonal_fraction: float = 1.0) -> dict[str, torch.Tensor]:
    """{'total', 'l1', 'eikonal'}.

    l1: mean |clamp(pred) - clamp(true)| over all points (normalized units); eikonal: mean
    (|d pred / d n_points| - 1)^2 over the first `eikonal_fraction` of each sample's points (the
    points are in random order, so that is a random subset; the double backward costs as much
    as the rest of the step, hence the option). Zero when eikonal_weight is 0.
    """
    features = model.encode(batch.image, batch.crop_K, batch.depth, batch.hand)
    count = batch.n_points.shape[1]
    n_eik = int(round(count * eikonal_fraction)) if eikonal_weight > 0 else 0
    preds = []
    eikonal = batch.sdf.new_zeros(())
    if n_eik > 0:
        n_points = batch.n_points[:, :n_eik].detach().requires_grad_(True)
        pred = model.query(n_points, features, batch.hand)
        grad, = torch.autograd.grad(pred.sum(), n_points, create_graph=True)
        eikonal = ((grad.norm(dim=-1) - 1.0) ** 2).mean()
        preds.append(pred)
    if n_eik < count:
        preds.append(model.query(batch.n_points[:, n_eik:], features, batch.hand))
    pred = torch.cat(preds, 1)
    l1 = (pred.clamp(-clamp, clamp) - batch.sdf.clamp(-clamp, clamp)).abs().mean()
    return {'total': l1 + eikonal_weight * eikonal, 'l1': l1, 'eikonal': eikonal}
