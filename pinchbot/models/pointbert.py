"""PointBERT backbone (Yu et al. 2022) in plain, batched PyTorch (no compiled extension).

Pipeline: farthest-point sampling of ``num_group`` centres, kNN groups of ``group_size`` points in
centre-relative coordinates, a mini-PointNet per group -> one token per group, a learned positional
embedding of the centres, a cls token, a pre-norm transformer (``depth`` blocks of width
``trans_dim``, ``num_heads`` heads, stochastic depth up to ``drop_path``), and the output
``[cls, max-pool over group tokens]`` of width ``2 * trans_dim`` (768 for the paper's 384).

Sampling: in eval mode FPS starts at the point farthest from the centroid, which does not depend on
the order of the points, so the encoder is deterministic and permutation invariant. In training mode
it starts at a random point (drawn from torch's global generator, so a seeded run repeats), which
acts as a small augmentation.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


@torch.no_grad()
def farthest_point_sample(points: torch.Tensor, n_samples: int, random_start: bool = False) -> torch.Tensor:
    """Indices (B, n_samples) of farthest-point samples of ``points`` (B, N, 3).

    The first sample is the point farthest from the centroid (or a random point if
    ``random_start``); each next one maximises the distance to those already chosen.
    """
    b, n, _ = points.shape
    if random_start:
        far = torch.randint(0, n, (b,), device=points.device)
    else:
        far = (points - points.mean(dim=1, keepdim=True)).square().sum(-1).argmax(dim=1)
    batch = torch.arange(b, device=points.device)
    idx = torch.empty(b, n_samples, dtype=torch.long, device=points.device)
    dist = torch.full((b, n), float("inf"), device=points.device, dtype=points.dtype)
    for i in range(n_samples):
        idx[:, i] = far
        dist = torch.minimum(dist, (points - points[batch, far][:, None]).square().sum(-1))
        far = dist.argmax(dim=1)
    return idx


def group_points(points: torch.Tensor, num_group: int, group_size: int, random_start: bool = False):
    """FPS centres + kNN groups.

    points (B, N, 3) -> neighbourhoods (B, G, K, 3) relative to their centre, centres (B, G, 3).
    """
    b, n, _ = points.shape
    if n < max(num_group, group_size):
        raise ValueError(
            f"PointBERT needs at least max(num_group={num_group}, group_size={group_size}) points, got {n}"
        )
    batch = torch.arange(b, device=points.device)
    centres = points[batch[:, None], farthest_point_sample(points, num_group, random_start)]  # (B, G, 3)
    with torch.no_grad():
        knn = torch.cdist(centres, points).topk(group_size, dim=-1, largest=False).indices  # (B, G, K)
    neighbourhoods = points[batch[:, None, None], knn] - centres[:, :, None]
    return neighbourhoods, centres


class GroupEncoder(nn.Module):
    """Mini-PointNet per group: (B, G, K, 3) -> tokens (B, G, width).

    Point-BERT's two-stage design: a shared MLP, a max-pooled group feature concatenated back to every
    point, a second MLP and a final max-pool. Widths are width/2, width, 2*width, width (128, 256, 512,
    256 in the paper).
    """

    def __init__(self, width: int = 256):
        super().__init__()
        half = max(width // 2, 1)
        self.first_mlp = nn.Sequential(
            nn.Linear(3, half), _PointBatchNorm(half), nn.ReLU(), nn.Linear(half, width)
        )
        self.second_mlp = nn.Sequential(
            nn.Linear(2 * width, 2 * width),
            _PointBatchNorm(2 * width),
            nn.ReLU(),
            nn.Linear(2 * width, width),
        )

    def forward(self, groups: torch.Tensor) -> torch.Tensor:
        f = self.first_mlp(groups)  # (B, G, K, C)
        pooled = f.max(dim=2, keepdim=True).values.expand_as(f)
        f = self.second_mlp(torch.cat([pooled, f], dim=-1))
        return f.max(dim=2).values


class _PointBatchNorm(nn.BatchNorm1d):
    """BatchNorm over every point of every group: (..., C) -> (..., C)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shape = x.shape
        return super().forward(x.reshape(-1, shape[-1])).reshape(shape)


class DropPath(nn.Module):
    """Stochastic depth: drop the whole residual branch of a sample with probability ``p`` (training only)."""

    def __init__(self, p: float = 0.0):
        super().__init__()
        self.p = p

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.p == 0.0 or not self.training:
            return x
        keep = 1.0 - self.p
        mask = x.new_empty((x.shape[0],) + (1,) * (x.ndim - 1)).bernoulli_(keep)
        return x * mask / keep


class Block(nn.Module):
    """Pre-norm transformer block: x + DropPath(Attn(LN(x))), then x + DropPath(MLP(LN(x)))."""

    def __init__(self, dim: int, num_heads: int, mlp_ratio: float, drop_path: float):
        super().__init__()
        self.num_heads = num_heads
        self.norm1 = nn.LayerNorm(dim)
        self.qkv = nn.Linear(dim, 3 * dim, bias=False)
        self.proj = nn.Linear(dim, dim)
        self.norm2 = nn.LayerNorm(dim)
        hidden = int(dim * mlp_ratio)
        self.mlp = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, dim))
        self.drop_path = DropPath(drop_path)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, t, c = x.shape
        qkv = (
            self.qkv(self.norm1(x))
            .reshape(b, t, 3, self.num_heads, c // self.num_heads)
            .permute(2, 0, 3, 1, 4)
        )
        attn = F.scaled_dot_product_attention(qkv[0], qkv[1], qkv[2])  # (B, H, T, C/H)
        x = x + self.drop_path(self.proj(attn.transpose(1, 2).reshape(b, t, c)))
        return x + self.drop_path(self.mlp(self.norm2(x)))


class PointBERT(nn.Module):
    """points (B, N, 3) float32, normalised -> embedding (B, 2 * trans_dim)."""

    def __init__(
        self,
        trans_dim: int = 384,
        depth: int = 12,
        num_heads: int = 6,
        mlp_ratio: float = 4.0,
        drop_path: float = 0.1,
        num_group: int = 64,
        group_size: int = 32,
        group_dim: int = 256,
    ):
        super().__init__()
        self.num_group, self.group_size = num_group, group_size
        self.group_encoder = GroupEncoder(group_dim)
        self.reduce_dim = nn.Linear(group_dim, trans_dim)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, trans_dim))
        self.cls_pos = nn.Parameter(torch.zeros(1, 1, trans_dim))
        self.pos_embed = nn.Sequential(nn.Linear(3, 128), nn.GELU(), nn.Linear(128, trans_dim))
        rates = torch.linspace(0, drop_path, depth).tolist()
        self.blocks = nn.ModuleList(Block(trans_dim, num_heads, mlp_ratio, r) for r in rates)
        self.norm = nn.LayerNorm(trans_dim)
        self.out_dim = 2 * trans_dim
        nn.init.trunc_normal_(self.cls_token, std=0.02)
        nn.init.trunc_normal_(self.cls_pos, std=0.02)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        if points.ndim != 3 or points.shape[-1] != 3:
            raise ValueError(f"PointBERT expects points of shape (B, N, 3), got {tuple(points.shape)}")
        groups, centres = group_points(points, self.num_group, self.group_size, random_start=self.training)
        tokens = self.reduce_dim(self.group_encoder(groups))  # (B, G, D)
        b = tokens.shape[0]
        x = torch.cat([self.cls_token.expand(b, -1, -1), tokens], dim=1)
        x = x + torch.cat([self.cls_pos.expand(b, -1, -1), self.pos_embed(centres)], dim=1)
        for block in self.blocks:
            x = block(x)
        x = self.norm(x)
        return torch.cat([x[:, 0], x[:, 1:].max(dim=1).values], dim=-1)
