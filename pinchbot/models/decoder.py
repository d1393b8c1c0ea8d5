"""Reconstruction decoder for pre-training: embedding (B, D) -> cloud (B, n_points, 3).

A fully connected point-set decoder (Achlioptas et al. 2018 style): an MLP from the encoder's
embedding to ``n_points * 3`` coordinates, in the encoder's normalised units. It is only used during
pre-training; the policy keeps the encoder and discards the decoder.
"""

from __future__ import annotations

import torch
from torch import nn


class ReconstructionDecoder(nn.Module):
    """embedding (B, in_dim) -> points (B, n_points, 3)."""

    def __init__(self, in_dim: int, n_points: int = 1024, hidden: int = 1024):
        super().__init__()
        self.n_points = n_points
        self.net = nn.Sequential(
            nn.Linear(in_dim, hidden),
            nn.GELU(),
            nn.Linear(hidden, hidden),
            nn.GELU(),
            nn.Linear(hidden, n_points * 3),
        )

    def forward(self, embedding: torch.Tensor) -> torch.Tensor:
        return self.net(embedding).reshape(embedding.shape[0], self.n_points, 3)


class Autoencoder(nn.Module):
    """Encoder + decoder; ``forward(points (B, N, 3)) -> reconstruction (B, n_points, 3)``."""

    def __init__(self, encoder: nn.Module, decoder: ReconstructionDecoder):
        super().__init__()
        self.encoder = encoder
        self.decoder = decoder

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        return self.decoder(self.encoder(points))
