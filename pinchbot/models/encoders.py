"""Point-cloud encoders of the paper behind one config: DP3 PointNet and PointBERT, plus the MLP head.

``EncoderConfig(name, preset)`` picks the family (``"pointnet"`` | ``"pointbert"``) and a size
preset (``"paper"`` | ``"small"``); every size is a field, and a field given explicitly overrides the
preset. After construction all fields hold concrete numbers (the preset is resolved), so the config
round-trips through YAML/JSON unchanged. (So ``dataclasses.replace(cfg, preset="paper")`` keeps the
resolved sizes; build a new ``EncoderConfig(name, "paper")`` to change preset.)

Input convention (the policy's): clouds (B, N, 3) float32 normalised as
``(p - REFERENCE_CLOUD_CENTER_M) * REFERENCE_CLOUD_SCALE`` (``pinchbot.frames``), i.e. 1 unit = 10 cm.

Output widths (``enc.out_dim``): PointNet ``pointnet_out_dim`` (1024 paper, 256 small);
PointBERT ``2 * trans_dim`` (768 paper, 256 small).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from pathlib import Path

from torch import nn

from pinchbot.config import check
from pinchbot.models.pointbert import PointBERT
from pinchbot.models.pointnet import DP3PointNet
from pinchbot.utils.checkpoint import load_state_dict_checked, load_weights, save_weights
from pinchbot.utils.io import atomic_write_json, read_json

ENCODER_NAMES = ("pointnet", "pointbert")
PRESETS = {
    # DP3 (Ze et al. 2024) and the reference Point-BERT config (Yu et al. 2022).
    "paper": dict(
        pointnet_dim1=64,
        pointnet_dim2=128,
        pointnet_dim3=256,
        pointnet_out_dim=1024,
        trans_dim=384,
        depth=12,
        num_heads=6,
        mlp_ratio=4.0,
        drop_path=0.1,
        num_group=64,
        group_size=32,
        group_dim=256,
    ),
    # For CPU work: ~0.04 M (PointNet) and ~0.58 M (PointBERT) parameters.
    "small": dict(
        pointnet_dim1=32,
        pointnet_dim2=64,
        pointnet_dim3=128,
        pointnet_out_dim=256,
        trans_dim=128,
        depth=4,
        num_heads=4,
        mlp_ratio=2.0,
        drop_path=0.0,
        num_group=32,
        group_size=16,
        group_dim=64,
    ),
}
POINTNET_FIELDS = ("pointnet_dim1", "pointnet_dim2", "pointnet_dim3", "pointnet_out_dim")
# Sizes that define PointBERT's weights (drop_path only regularises, so it may differ at load time).
POINTBERT_FIELDS = ("trans_dim", "depth", "num_heads", "mlp_ratio", "num_group", "group_size", "group_dim")


@dataclass
class EncoderConfig:
    """Which encoder and its sizes.

    name: "pointnet" (DP3 PointNet) or "pointbert".
    preset: "paper" or "small"; fills every size left as None.
    pointnet_dim1..3: widths of the per-point MLP (64, 128, 256 in DP3).
    pointnet_out_dim: width of the final projection (1024 in DP3) = the PointNet's out_dim.
    trans_dim: PointBERT token width (384); out_dim is 2 * trans_dim.
    depth, num_heads, mlp_ratio: transformer blocks (12), heads (6), MLP hidden / width (4.0).
    drop_path: largest stochastic-depth rate, reached at the last block (0.1).
    num_group, group_size: FPS centres (64) and kNN points per group (32).
    group_dim: width of the mini-PointNet group encoder (256).
    """

    name: str = "pointnet"
    preset: str = "paper"
    pointnet_dim1: int | None = None
    pointnet_dim2: int | None = None
    pointnet_dim3: int | None = None
    pointnet_out_dim: int | None = None
    trans_dim: int | None = None
    depth: int | None = None
    num_heads: int | None = None
    mlp_ratio: float | None = None
    drop_path: float | None = None
    num_group: int | None = None
    group_size: int | None = None
    group_dim: int | None = None

    def __post_init__(self):
        check(self.name in ENCODER_NAMES, f"encoder.name must be one of {ENCODER_NAMES}, got {self.name!r}")
        check(self.preset in PRESETS, f"encoder.preset must be one of {tuple(PRESETS)}, got {self.preset!r}")
        for key, value in PRESETS[self.preset].items():
            if getattr(self, key) is None:
                setattr(self, key, value)
        for key in POINTNET_FIELDS + (
            "trans_dim",
            "depth",
            "num_heads",
            "num_group",
            "group_size",
            "group_dim",
        ):
            value = getattr(self, key)
            check(
                isinstance(value, int) and not isinstance(value, bool) and value > 0,
                f"encoder.{key} must be a positive integer, got {value!r}",
            )
        check(self.mlp_ratio > 0, f"encoder.mlp_ratio must be positive, got {self.mlp_ratio!r}")
        check(0.0 <= self.drop_path < 1.0, f"encoder.drop_path must be in [0, 1), got {self.drop_path!r}")
        check(
            self.trans_dim % self.num_heads == 0,
            f"encoder.trans_dim ({self.trans_dim}) must be divisible by encoder.num_heads ({self.num_heads})",
        )

    @property
    def out_dim(self) -> int:
        return self.pointnet_out_dim if self.name == "pointnet" else 2 * self.trans_dim

    def architecture(self) -> dict:
        """The fields that decide the weights' names and shapes."""
        keys = POINTNET_FIELDS if self.name == "pointnet" else POINTBERT_FIELDS
        return {"name": self.name, **{k: getattr(self, k) for k in keys}}

    @classmethod
    def from_json_dict(cls, data: dict) -> EncoderConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        check(not unknown, f"unknown encoder config key(s) {unknown}; known: {sorted(known)}")
        return cls(**data)


def build_encoder(cfg: EncoderConfig) -> nn.Module:
    """-> nn.Module with ``forward(points (B, N, 3)) -> (B, out_dim)`` and attribute ``out_dim``."""
    if cfg.name == "pointnet":
        return DP3PointNet((cfg.pointnet_dim1, cfg.pointnet_dim2, cfg.pointnet_dim3), cfg.pointnet_out_dim)

    return PointBERT(
        trans_dim=cfg.trans_dim,
        depth=cfg.depth,
        num_heads=cfg.num_heads,
        mlp_ratio=cfg.mlp_ratio,
        drop_path=cfg.drop_path,
        num_group=cfg.num_group,
        group_size=cfg.group_size,
        group_dim=cfg.group_dim,
    )


class ProjectionHead(nn.Sequential):
    """The paper's 3-layer MLP head: Linear(in, h1) - GELU - Linear(h1, h2) - GELU - Linear(h2, out).

    (B, in_dim) -> (B, out_dim); defaults h1=1024, h2=512, out=512 as in the reference.
    """

    def __init__(self, in_dim: int, out_dim: int = 512, hidden1: int = 1024, hidden2: int = 512):
        super().__init__(
            nn.Linear(in_dim, hidden1),
            nn.GELU(),
            nn.Linear(hidden1, hidden2),
            nn.GELU(),
            nn.Linear(hidden2, out_dim),
        )
        self.out_dim = out_dim


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


ENCODER_WEIGHTS = "encoder.safetensors"
ENCODER_CONFIG = "encoder.json"


def save_encoder(
    encoder: nn.Module, cfg: EncoderConfig, out_dir: str | Path, meta: dict | None = None
) -> None:
    """Write ``encoder.safetensors`` + ``encoder.json`` (the EncoderConfig) into ``out_dir``, atomically."""

    out_dir = Path(out_dir)
    save_weights(out_dir / ENCODER_WEIGHTS, encoder.state_dict(), {"encoder": asdict(cfg), **(meta or {})})
    atomic_write_json(out_dir / ENCODER_CONFIG, asdict(cfg))


def load_encoder_config(path_or_dir: str | Path) -> EncoderConfig:
    """The EncoderConfig saved beside pre-trained weights (a folder or its ``encoder.safetensors``)."""
    path = Path(path_or_dir)
    cfg_path = path / ENCODER_CONFIG if path.is_dir() else path.with_name(ENCODER_CONFIG)
    if not cfg_path.exists():
        raise FileNotFoundError(
            f"{cfg_path}: no encoder config beside the weights (written by `pinchbot pretrain`)"
        )
    return EncoderConfig.from_json_dict(read_json(cfg_path))


def load_pretrained_encoder(encoder: nn.Module, path_or_dir: str | Path, cfg: EncoderConfig) -> dict:
    """Load weights written by ``pinchbot pretrain`` into ``encoder`` (built from ``cfg``).

    ``path_or_dir`` is the pre-training output folder or its ``encoder.safetensors``. Raises
    ValueError naming the first config field that differs (e.g. a PointNet checkpoint for a PointBERT
    policy, or another trans_dim), then any missing / unexpected / mis-shaped weight. Returns the
    checkpoint's metadata.
    """

    path = Path(path_or_dir)
    weights = path / ENCODER_WEIGHTS if path.is_dir() else path
    saved = load_encoder_config(path)
    want, have = cfg.architecture(), saved.architecture()
    for key in sorted(set(want) | set(have), key=lambda k: (k != "name", k)):
        if want.get(key) != have.get(key):
            raise ValueError(
                f"pre-trained encoder {weights} has {key}={have.get(key)!r} but the config asks for "
                f"{key}={want.get(key)!r}; pre-train with the same encoder config or change the config"
            )
    state, meta = load_weights(weights)
    load_state_dict_checked(encoder, state, what=f"pre-trained encoder {weights}")
    return meta
