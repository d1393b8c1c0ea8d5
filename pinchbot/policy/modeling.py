"""The PinchBot policy network: shared encoder + projection head + conditional U-Net, and its objectives.

Conditioning (paper Sec. IV; docs/conventions.md [method]):

* goal variant: ``[state_emb (E), prev_action (8), goal_emb (E)]``;
* sub-goal variant: ``[prev_action (8), state_emb, subgoal_1_emb, ..., subgoal_S_emb]``, i.e.
  ``N = S + 1 = (horizon + step) / step`` clouds counting the state; with ``subgoal_weighting`` the
  i-th cloud's embedding (i = 0 the state) is scaled by ``subgoal_discount ** i``.

State, goal and sub-goal clouds go through ONE encoder and ONE head (a single batched call). With
``shape_features`` each cloud's four bowl measures (``shape_features``) follow, in the clouds' order;
with ``sector_features`` K > 0 then each cloud's rim radius in K sectors (``sector_features``).

Objectives (``PolicyConfig.objective``):

* ``diffusion``: DDPM (diffusers ``DDPMScheduler``) at a uniformly drawn step, MSE between the
  U-Net's output and its target: the true noise (``prediction_type`` "epsilon", the paper's) or the
  clean chunk ("sample", DP3's). Sampling runs the chain of a DDPM or DDIM scheduler from
  Gaussian noise with clipped samples.
* ``regression`` (ablation): the same U-Net is fed a zero sample and diffusion step 0 (a constant
  input, so its step embedding is a learned bias) and trained with MSE to the normalised chunk; one
  forward pass at inference. Using the same network keeps the comparison about the objective only.

All tensors here are normalised (``pinchbot.data.normalizer``); physical units live in ``policy.py``.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from pinchbot.frames import ACTION_DIM, REFERENCE_CLOUD_SCALE
from pinchbot.metrics import DIAMETER_FRACTION
from pinchbot.models.encoders import ProjectionHead, build_encoder
from pinchbot.models.unet import ConditionalUnet1D
from pinchbot.policy.config import PolicyConfig, PolicySpec


def make_noise_scheduler(cfg: PolicyConfig):
    """The training (DDPM) scheduler: ``num_train_timesteps`` steps, ``prediction_type``, clipped samples."""
    from diffusers import DDPMScheduler

    return DDPMScheduler(
        num_train_timesteps=cfg.num_train_timesteps,
        beta_schedule=cfg.beta_schedule,
        prediction_type=cfg.prediction_type,
        clip_sample=True,
    )


def make_inference_scheduler(cfg: PolicyConfig):
    """DDPM or DDIM (same betas as training) with ``num_inference_steps`` steps already set."""
    from diffusers import DDIMScheduler

    ddpm = make_noise_scheduler(cfg)
    if cfg.inference_scheduler == "ddpm":
        scheduler = ddpm
    else:
        # set_alpha_to_one: the last step lands on the clean sample, as in Diffusion Policy's DDIM config.
        scheduler = DDIMScheduler.from_config(ddpm.config, set_alpha_to_one=True, steps_offset=0)
    scheduler.set_timesteps(cfg.num_inference_steps)
    return scheduler


SHAPE_FEATURES = 4  # per cloud: radius (95 % quantile, mean) and height (95 % quantile, mean)
# Normalised clouds are metres x REFERENCE_CLOUD_SCALE: this gain turns them into centimetres, so a
# millimetre is 0.1 in the condition (the embeddings' entries are of order 1).
SHAPE_FEATURE_GAIN = 100.0 / REFERENCE_CLOUD_SCALE


def shape_features(clouds: torch.Tensor) -> torch.Tensor:
    """Normalised clouds (B, N, 3) -> (B, 4), in cm: the radius of the points about the cloud's own
    vertical axis (the mean of its xy points) as its ``DIAMETER_FRACTION`` (95 %) quantile, as
    ``pinchbot.metrics.bowl_radius`` measures it on a cloud in metres, and as its mean; and the height
    above the reference centre as its 95 % quantile and its mean. Rotations about any vertical axis
    leave them unchanged."""
    xy = clouds[..., :2]
    r = torch.linalg.vector_norm(xy - xy.mean(dim=-2, keepdim=True), dim=-1)
    z = clouds[..., 2]
    q = torch.tensor(DIAMETER_FRACTION, dtype=clouds.dtype, device=clouds.device)
    feats = [torch.quantile(r, q, dim=-1), r.mean(-1), torch.quantile(z, q, dim=-1), z.mean(-1)]
    return SHAPE_FEATURE_GAIN * torch.stack(feats, dim=-1)


def sector_features(clouds: torch.Tensor, k: int) -> torch.Tensor:
    """Normalised clouds (B, N, 3) -> (B, k), in cm: the rim radius of each of ``k`` equal sectors of
    polar angle about the stage centre (the origin of normalised xy, and of the polar action frame's
    phi), sector i covering [-180 + i * 360 / k, -180 + (i + 1) * 360 / k) deg: the nearest-rank
    ``DIAMETER_FRACTION`` (95 %) quantile of the radius of its points, 0 for a sector without points. Where
    ``shape_features`` says how wide the bowl is, these say where around the wall it is too wide or
    too narrow (the unevenness one ring's missed or repeated pinches leave); a rotation of the scene
    about the stage centre shifts them cyclically, as it shifts the actions' phi."""
    xy = clouds[..., :2]
    r = torch.linalg.vector_norm(xy, dim=-1)
    angle = torch.atan2(xy[..., 1], xy[..., 0])
    sector = ((angle + torch.pi) * (k / (2 * torch.pi))).long().clamp_(0, k - 1)
    # Sorted by (sector, radius), each sector's points are contiguous with growing radius: the
    # nearest-rank quantile is the one at rank ceil(q * count) of its run.
    span = r.amax() + 1.0 if r.numel() else r.new_tensor(1.0)  # a tensor: no device sync per batch
    r_sorted, _ = torch.sort(sector * span + r, dim=-1)
    count = torch.zeros(r.shape[0], k, dtype=torch.long, device=r.device).scatter_add_(
        1, sector, torch.ones_like(sector)
    )
    start = count.cumsum(dim=1) - count
    rank = torch.ceil(DIAMETER_FRACTION * count).long().clamp_(min=1)
    index = (start + rank - 1).clamp_(max=r.shape[-1] - 1)
    q = r_sorted.gather(1, index) - torch.arange(k, device=r.device) * span
    return SHAPE_FEATURE_GAIN * torch.where(count > 0, q, 0.0)


class PolicyModel(nn.Module):
    """Encoder + head + U-Net. ``forward(batch, generator)`` returns the training loss (so DDP wraps it).

    spec: the ``PolicySpec`` (network config + the horizon, conditioning and number of sub-goals it is
    trained with). Pre-trained encoder weights are loaded by the trainer, not here, so a saved run
    reloads without the pre-training folder.
    """

    def __init__(self, spec: PolicySpec):
        super().__init__()
        cfg = spec.policy
        self.spec = spec
        self.cfg = cfg
        self.horizon = spec.horizon
        self.conditioning = spec.conditioning
        self.n_subgoals = spec.n_subgoals
        self.n_clouds = 2 if self.conditioning == "goal" else 1 + self.n_subgoals
        self.encoder = build_encoder(cfg.encoder)
        self.head = ProjectionHead(cfg.encoder.out_dim, cfg.embed_dim, *cfg.head_hidden)
        per_cloud = cfg.embed_dim + SHAPE_FEATURES * cfg.shape_features + cfg.sector_features
        self.cond_dim = ACTION_DIM + self.n_clouds * per_cloud + int(cfg.ring_direction)
        self.unet = ConditionalUnet1D(
            ACTION_DIM,
            self.cond_dim,
            down_dims=cfg.down_dims,
            step_embed_dim=cfg.step_embed_dim,
            kernel_size=cfg.kernel_size,
            n_groups=cfg.n_groups,
        )
        weighted = cfg.subgoal_weighting and self.conditioning == "subgoal"
        weights = [cfg.subgoal_discount**i if weighted else 1.0 for i in range(self.n_clouds)]
        self.register_buffer("cloud_weights", torch.tensor(weights, dtype=torch.float32), persistent=False)
        if cfg.freeze_encoder:
            self.encoder.requires_grad_(False)
        self.noise_scheduler = make_noise_scheduler(cfg)

    def train(self, mode: bool = True):
        super().train(mode)
        if self.cfg.freeze_encoder:
            self.encoder.eval()  # a frozen encoder keeps its normalisation statistics too
        return self

    # ------------------------------------------------------------------ conditioning
    def embed(self, clouds: torch.Tensor) -> torch.Tensor:
        """Normalised clouds (B, N, 3) -> embeddings (B, embed_dim)."""
        if self.cfg.freeze_encoder:
            with torch.no_grad():
                features = self.encoder(clouds)
        else:
            features = self.encoder(clouds)
        return self.head(features)

    def condition(self, batch: dict) -> torch.Tensor:
        """Batch (``state`` (B,N,3), ``prev_action`` (B,8), ``goal`` (B,N,3) or ``subgoals`` (B,S,N,3))
        -> condition (B, cond_dim)."""
        state, prev = batch["state"], batch["prev_action"]
        b = state.shape[0]
        if self.conditioning == "goal":
            clouds = torch.stack([state, batch["goal"]], dim=1)
        else:
            sub = batch["subgoals"]
            if sub.ndim != 4 or sub.shape[1] != self.n_subgoals:
                raise ValueError(
                    f"subgoals must have shape (B, {self.n_subgoals}, N, 3) for this policy, "
                    f"got {tuple(sub.shape)}"
                )
            clouds = torch.cat([state[:, None], sub], dim=1)
        flat = clouds.reshape(-1, *clouds.shape[2:])
        emb = self.embed(flat).reshape(b, self.n_clouds, -1)
        emb = emb * self.cloud_weights[None, :, None]
        if self.conditioning == "goal":
            parts = [emb[:, 0], prev, emb[:, 1]]
        else:
            parts = [prev, emb.reshape(b, -1)]
        if self.cfg.shape_features:
            parts.append(shape_features(flat).reshape(b, -1))
        if self.cfg.sector_features:
            parts.append(sector_features(flat, self.cfg.sector_features).reshape(b, -1))
        if self.cfg.ring_direction:
            if "direction" not in batch:
                raise ValueError("batch is missing 'direction' (B, 1), needed by policy.ring_direction")
            parts.append(batch["direction"].to(prev.dtype))
        return torch.cat(parts, dim=-1)

    # ------------------------------------------------------------------ objectives
    def forward(self, batch: dict, generator: torch.Generator | None = None) -> torch.Tensor:
        """The training loss (scalar) on a normalised batch (``action`` (B, horizon, 8) is the target)."""
        action = batch["action"]
        if action.shape[1:] != (self.horizon, ACTION_DIM):
            raise ValueError(
                f"action must have shape (B, {self.horizon}, {ACTION_DIM}), got {tuple(action.shape)}"
            )
        cond = self.condition(batch)
        if self.cfg.objective == "regression":
            return F.mse_loss(self.regress(cond), action)
        b = action.shape[0]
        noise = torch.randn(action.shape, generator=generator, device=action.device, dtype=action.dtype)
        steps = torch.randint(
            0, self.cfg.num_train_timesteps, (b,), generator=generator, device=action.device
        )
        noisy = self.noise_scheduler.add_noise(action, noise, steps)
        target = action if self.cfg.prediction_type == "sample" else noise
        return F.mse_loss(self.unet(noisy, steps, cond), target)

    def regress(self, cond: torch.Tensor) -> torch.Tensor:
        """Regression objective: condition (B, cond_dim) -> chunk (B, horizon, 8) in one pass."""
        zeros = torch.zeros(cond.shape[0], self.horizon, ACTION_DIM, device=cond.device, dtype=cond.dtype)
        return self.unet(zeros, 0, cond)

    # ------------------------------------------------------------------ inference
    @torch.no_grad()
    def sample(
        self,
        cond: torch.Tensor,
        scheduler=None,
        generator: torch.Generator | None = None,
        noise: torch.Tensor | None = None,
        unet=None,
    ) -> torch.Tensor:
        """Condition (B, cond_dim) -> normalised chunks (B, horizon, 8).

        Diffusion: start from N(0, I) drawn with ``generator`` (a CPU generator is fine on any device),
        or from ``noise`` (B, horizon, 8) when given (the latent action a steering actor picks), and
        denoise with ``scheduler`` (``make_inference_scheduler``; timesteps already set).
        Regression: one forward pass; ``scheduler`` and ``generator`` are unused. ``unet``: a
        callable standing in for ``self.unet`` (``SteeredPolicy.decoder``'s ONNX Runtime copy); default
        this one.
        """
        if self.cfg.objective == "regression":
            return self.regress(cond)
        if scheduler is None:
            scheduler = make_inference_scheduler(self.cfg)
        shape = (cond.shape[0], self.horizon, ACTION_DIM)
        gen_device = generator.device if generator is not None else cond.device
        if noise is None:
            x = torch.randn(shape, generator=generator, device=gen_device, dtype=cond.dtype).to(cond.device)
        elif tuple(noise.shape) != shape:
            raise ValueError(f"noise must have shape {shape}, got {tuple(noise.shape)}")
        else:
            x = noise.to(device=cond.device, dtype=cond.dtype)
        net = self.unet if unet is None else unet
        for t in scheduler.timesteps:
            out = net(x, t.to(cond.device), cond)  # the noise or the clean chunk (prediction_type)
            x = scheduler.step(out, t, x, generator=generator).prev_sample
        return x
