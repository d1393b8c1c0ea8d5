"""The conditional 1-D temporal U-Net of Diffusion Policy (Chi et al. 2023), used as the noise-prediction
network (diffusion objective) and as the direct chunk regressor (regression baseline).

The action chunk is a 1-D signal over time: (B, T, action_dim) is treated as ``action_dim`` channels of
length ``T``. Every residual block sees the condition ``[diffusion-step embedding, global condition]``
through FiLM (a per-channel scale and bias). The down path halves ``T`` at every level but the last,
so ``T`` must be divisible by ``2 ** (len(down_dims) - 1)`` (16 with three levels: 16 -> 8 -> 4).

Presets (``UNET_PRESETS``): ``paper`` is Diffusion Policy's default (down dims 256, 512, 1024,
step embedding 256, kernel 5, 8 groups); ``small`` (32, 64, 128) is for CPU training and fast replanning.
"""

from __future__ import annotations

import math

import torch
from torch import nn

UNET_PRESETS = {
    "paper": dict(down_dims=(256, 512, 1024), step_embed_dim=256, kernel_size=5, n_groups=8),
    "small": dict(down_dims=(32, 64, 128), step_embed_dim=64, kernel_size=5, n_groups=8),
}


class SinusoidalStepEmbedding(nn.Module):
    """Diffusion step k (B,) -> (B, dim): [sin(k w_i), cos(k w_i)], w_i geometric from 1 to 1/10000."""

    def __init__(self, dim: int):
        super().__init__()
        if dim % 2:
            raise ValueError(f"SinusoidalStepEmbedding: dim must be even, got {dim}")
        self.dim = dim

    def forward(self, k: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freqs = torch.exp(
            -math.log(10000.0) * torch.arange(half, device=k.device, dtype=torch.float32) / (half - 1)
        )
        angles = k.float()[:, None] * freqs[None, :]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


class Conv1dBlock(nn.Sequential):
    """Conv1d (same padding) -> GroupNorm -> Mish; (B, in, T) -> (B, out, T)."""

    def __init__(self, in_ch: int, out_ch: int, kernel_size: int, n_groups: int):
        super().__init__(
            nn.Conv1d(in_ch, out_ch, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(n_groups, out_ch),
            nn.Mish(),
        )


class ConditionalResidualBlock1D(nn.Module):
    """Two conv blocks; FiLM from the condition between them; 1x1-conv residual when widths differ.

    x (B, in, T), cond (B, cond_dim) -> (B, out, T).
    """

    def __init__(self, in_ch: int, out_ch: int, cond_dim: int, kernel_size: int, n_groups: int):
        super().__init__()
        self.block1 = Conv1dBlock(in_ch, out_ch, kernel_size, n_groups)
        self.block2 = Conv1dBlock(out_ch, out_ch, kernel_size, n_groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * out_ch))
        self.residual = nn.Conv1d(in_ch, out_ch, 1) if in_ch != out_ch else nn.Identity()
        self.out_ch = out_ch

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        scale, bias = self.film(cond).unsqueeze(-1).chunk(2, dim=1)
        h = self.block2(scale * self.block1(x) + bias)
        return h + self.residual(x)


class ConditionalUnet1D(nn.Module):
    """Noise (or chunk) prediction: sample (B, T, input_dim), timestep (B,) or scalar, global_cond
    (B, global_cond_dim) -> (B, T, input_dim).

    input_dim: action width (8). global_cond_dim: width of the observation condition.
    down_dims: channel widths of the levels; step_embed_dim: width of the diffusion-step embedding.
    """

    def __init__(
        self,
        input_dim: int,
        global_cond_dim: int,
        down_dims: tuple[int, ...] = (256, 512, 1024),
        step_embed_dim: int = 256,
        kernel_size: int = 5,
        n_groups: int = 8,
    ):
        super().__init__()
        if not down_dims:
            raise ValueError("ConditionalUnet1D: down_dims must hold at least one width")
        bad = [d for d in down_dims if d % n_groups]
        if bad:
            raise ValueError(
                f"ConditionalUnet1D: every down dim must be divisible by n_groups={n_groups}, got {bad}"
            )
        self.input_dim = input_dim
        self.down_factor = 2 ** (len(down_dims) - 1)
        self.step_encoder = nn.Sequential(
            SinusoidalStepEmbedding(step_embed_dim),
            nn.Linear(step_embed_dim, 4 * step_embed_dim),
            nn.Mish(),
            nn.Linear(4 * step_embed_dim, step_embed_dim),
        )
        cond_dim = step_embed_dim + global_cond_dim

        def res(i: int, o: int) -> ConditionalResidualBlock1D:
            return ConditionalResidualBlock1D(i, o, cond_dim, kernel_size, n_groups)

        widths = [input_dim, *down_dims]
        pairs = list(zip(widths[:-1], widths[1:]))
        self.down = nn.ModuleList()
        for level, (w_in, w_out) in enumerate(pairs):
            last = level == len(pairs) - 1
            self.down.append(
                nn.ModuleList(
                    [
                        res(w_in, w_out),
                        res(w_out, w_out),
                        nn.Conv1d(w_out, w_out, 3, stride=2, padding=1) if not last else nn.Identity(),
                    ]
                )
            )
        self.mid = nn.ModuleList([res(down_dims[-1], down_dims[-1]), res(down_dims[-1], down_dims[-1])])
        self.up = nn.ModuleList()
        for w_in, w_out in reversed(pairs[1:]):
            # input: this level's features concatenated with the skip connection of the same width
            self.up.append(
                nn.ModuleList(
                    [
                        res(2 * w_out, w_in),
                        res(w_in, w_in),
                        nn.ConvTranspose1d(w_in, w_in, 4, stride=2, padding=1),
                    ]
                )
            )
        self.final = nn.Sequential(
            Conv1dBlock(down_dims[0], down_dims[0], kernel_size, n_groups),
            nn.Conv1d(down_dims[0], input_dim, 1),
        )

    def forward(self, sample: torch.Tensor, timestep, global_cond: torch.Tensor) -> torch.Tensor:
        if sample.ndim != 3 or sample.shape[-1] != self.input_dim:
            raise ValueError(
                f"ConditionalUnet1D: sample must be (B, T, {self.input_dim}), got {tuple(sample.shape)}"
            )
        if sample.shape[1] % self.down_factor:
            raise ValueError(
                f"ConditionalUnet1D: the horizon T={sample.shape[1]} must be divisible by {self.down_factor} "
                f"(2 ** (levels - 1))"
            )
        b = sample.shape[0]
        t = torch.as_tensor(timestep, device=sample.device)
        t = t.expand(b) if t.ndim == 0 else t.reshape(b)
        cond = torch.cat([self.step_encoder(t), global_cond], dim=-1)

        x = sample.transpose(1, 2)  # (B, C, T)
        skips = []
        for block1, block2, downsample in self.down:
            x = block2(block1(x, cond), cond)
            skips.append(x)
            x = downsample(x)
        for block in self.mid:
            x = block(x, cond)
        for block1, block2, upsample in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            x = upsample(block2(block1(x, cond), cond))
        return self.final(x).transpose(1, 2)
