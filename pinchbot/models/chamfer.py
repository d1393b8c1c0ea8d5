"""Batched, differentiable Chamfer distance in torch (the training loss of reconstruction pre-training).

Same definition as ``pinchbot.metrics.chamfer_distance``: the SUM of the two directional mean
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
    # Nearest neighbours without gradient (one (B, N, M) distance matrix), then the distances to them
    # with gradient on (B, N, 3) tensors: the same value and (sub)gradient as a min over the matrix,
    # at a fraction of the memory and time of back-propagating through it.
    with torch.no_grad():
        d = torch.cdist(a.detach(), b.detach())
        nearest_in_b, nearest_in_a = d.min(dim=2).indices, d.min(dim=1).indices  # (B, N), (B, M)
    a_to_b = (a - torch.gather(b, 1, nearest_in_b[..., None].expand(-1, -1, 3))).square().sum(-1)
    b_to_a = (b - torch.gather(a, 1, nearest_in_a[..., None].expand(-1, -1, 3))).square().sum(-1)
    if not squared:
        # The epsilon keeps the gradient finite where a point sits exactly on its neighbour.
        a_to_b, b_to_a = (a_to_b + 1e-12).sqrt(), (b_to_a + 1e-12).sqrt()
    return a_to_b.mean(dim=1) + b_to_a.mean(dim=1)
