"""DP3 PointNet (Ze et al. 2024, ``PointNetEncoderXYZ`` with LayerNorm on).

A per-point MLP 3-64-128-256 (Linear, LayerNorm, ReLU at every layer), max-pool over the points,
then a linear projection to ``out_dim`` (1024 in the paper) followed by LayerNorm. The max-pool makes
the encoder exactly invariant to the order of the input points.
"""

from __future__ import annotations

import torch
from torch import nn


class DP3PointNet(nn.Module):
    """points (B, N, 3) float32, normalised -> embedding (B, out_dim)."""

    def __init__(self, channels: tuple[int, ...] = (64, 128, 256), out_dim: int = 1024):
        super().__init__()
        layers: list[nn.Module] = []
        width = 3
        for c in channels:
            layers += [nn.Linear(width, c), nn.LayerNorm(c), nn.ReLU()]
            width = c
        self.mlp = nn.Sequential(*layers)
        self.final_projection = nn.Sequential(nn.Linear(width, out_dim), nn.LayerNorm(out_dim))
        self.out_dim = out_dim

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        if points.ndim != 3 or points.shape[-1] != 3:
            raise ValueError(f"DP3PointNet expects points of shape (B, N, 3), got {tuple(points.shape)}")
        features = self.mlp(points)  # (B, N, C)
        return self.final_projection(features.max(dim=1).values)
