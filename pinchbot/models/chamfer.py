"""Batched, differentiable Chamfer distance in torch (the training loss of reconstruction pre-training).

Same definition as ``pinchbot.eval.metrics.chamfer_distance``: the SUM of the two directional mean
nearest-neighbour distances, Euclidean (not squared). ``squared=True`` gives the squared variant
(Point-BERT's "CD-L2"), which is smoother near zero.
"""

from __future__ import annotations

import torch


def chamfer_distance_batched(a: torch.Tensor, b: torch.Tensor, squared: bool = False) -> torch.Tensor:
    """a (B, N, 3), b (B, M, 3), same units -> (B,) Chamfer distance in those units."""
    if a.ndim != 3 or b.ndim != 3 or a.shape[0] != b.shape[0] or a.shape[-1] != 3 or b.shape[-1] != 3:
        raise ValueError(
            f"chamfer_distance_batched expects (B, N, 3) and (B, M, 3), got {tuple(a.shape)} "
            f"and {tuple(b.shape)}"
        )
    d2 = (
        a.square().sum(-1)[:, :, None] + b.square().sum(-1)[:, None, :] - 2.0 * a @ b.transpose(1, 2)
    ).clamp_min(0)
    a_to_b, b_to_a = d2.min(dim=2).values, d2.min(dim=1).values
    if not squared:
        # The clamp keeps the gradient finite where a point sits exactly on its neighbour.
        a_to_b, b_to_a = a_to_b.clamp_min(1e-12).sqrt(), b_to_a.clamp_min(1e-12).sqrt()
    return a_to_b.mean(dim=1) + b_to_a.mean(dim=1)
