"""Configuration of the PinchBot policy: network, objective, conditioning weights, diffusion and inference.

``PolicyConfig`` is the network and how it is sampled. ``PolicySpec`` is what a trained policy needs
at run time and nothing more (like LeRobot's policy configs, which own ``horizon`` and
``n_action_steps``): the ``PolicyConfig`` plus the shapes it was trained on (horizon, points per
cloud, conditioning, sub-goal step). Training copies those shapes from its sampler section once
(``PolicySpec.from_training``) and writes the spec beside the weights, so loading a policy needs
nothing from the training code or the data layer.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pinchbot.config import POSITIVE_INT, TRUE_OR_FALSE, check, check_fields, is_positive_int, one_of
from pinchbot.frames import ACTION_FRAMES
from pinchbot.models.encoders import EncoderConfig
from pinchbot.models.unet import UNET_PRESETS

OBJECTIVES = ("diffusion", "regression")
TERMINATIONS = ("chunk", "plateau")
SAMPLE_REDUCTIONS = ("medoid", "mean")
INFERENCE_SCHEDULERS = ("ddpm", "ddim")
BETA_SCHEDULES = ("squaredcos_cap_v2", "linear", "scaled_linear")
PREDICTION_TYPES = ("epsilon", "sample")


def _widths(least: int, most: int | None = None):
    def ok(v) -> bool:
        return least <= len(v) <= (most or len(v)) and all(is_positive_int(w) for w in v)

    return ok


# "policy.FIELD must be REQUIREMENT, got VALUE" (``pinchbot.config.check_fields``), one row per field
# that is checked on its own, in the order of the fields; ``PolicyConfig.__post_init__`` adds the
# encoder section, the U-Net preset, and the checks that relate two fields.
FIELD_RULES = {
    "objective": one_of(OBJECTIVES),
    "pretrained": ("a path or null", lambda v: v is None or (isinstance(v, str) and v.strip() != "")),
    "freeze_encoder": TRUE_OR_FALSE,
    "embed_dim": POSITIVE_INT,
    "head_hidden": ("two positive widths", _widths(2, 2)),
    "down_dims": ("one or more positive widths", _widths(1)),
    "n_groups": POSITIVE_INT,
    "step_embed_dim": ("a positive even integer", lambda v: is_positive_int(v) and v % 2 == 0),
    "kernel_size": ("a positive odd integer", lambda v: is_positive_int(v) and v % 2 == 1),
    "shape_features": TRUE_OR_FALSE,
    "sector_features": (
        "a number of sectors in [0, 360]",
        lambda v: isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 360,
    ),
    "canonical_rotation": TRUE_OR_FALSE,
    "ring_direction": TRUE_OR_FALSE,
    "subgoal_weighting": TRUE_OR_FALSE,
    "subgoal_discount": ("in (0, 1]", lambda v: 0.0 < v <= 1.0),
    "n_action_steps": POSITIVE_INT,
    "action_frame": one_of(ACTION_FRAMES),
    "num_train_timesteps": POSITIVE_INT,
    "beta_schedule": one_of(BETA_SCHEDULES),
    "prediction_type": one_of(PREDICTION_TYPES),
    "inference_scheduler": one_of(INFERENCE_SCHEDULERS),
    "termination": one_of(TERMINATIONS),
    "plateau_window": POSITIVE_INT,
    "plateau_window_working": (
        "an integer >= 0",
        lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0,
    ),
    "plateau_gain_mm": ("a number >= 0", lambda v: isinstance(v, (int, float)) and v >= 0),
    "samples": POSITIVE_INT,
    "sample_reduce": one_of(SAMPLE_REDUCTIONS),
}


@dataclass
class PolicyConfig:
    """The policy network and how it is sampled.

    objective: "diffusion" (DDPM, epsilon prediction; the paper's method) or "regression" (the
        ablation: the same encoder, head and U-Net map the condition to the chunk in one forward pass,
        trained with MSE to the normalised chunk; the U-Net is fed zeros as the sample and step 0).
    encoder: the point-cloud encoder (``EncoderConfig``: name pointnet | pointbert, preset paper | small).
    pretrained: a ``pinchbot pretrain --out`` folder (or its encoder.safetensors) whose weights
        initialise the encoder, or null to train it from scratch.
    freeze_encoder: keep the encoder's weights fixed (the projection head and U-Net still train).
    embed_dim: width of the projection head's output, the cloud embedding (paper 512).
    head_hidden: the head's two hidden widths (reference 1024, 512).
    unet_preset: "paper" (down dims 256, 512, 1024) or "small" (CPU); fills every U-Net size left null.
    down_dims, step_embed_dim, kernel_size, n_groups: U-Net sizes (see ``pinchbot.models.unet``).
    shape_features: also condition on each cloud's bowl measures (``modeling.shape_features``: its
        radius about its own vertical axis and its height, 95 % quantile and mean of each, in cm), four
        numbers per cloud appended to the condition. Off (the paper's) by default; docs/termination.md
        measures it. The measures are rotation-invariant, like the augmentation.
    sector_features: K > 0 also conditions on each cloud's rim radius in K sectors of polar angle
        about the stage centre (``modeling.sector_features``, cm), K numbers per cloud after the
        shape features: where around the wall the bowl is too wide or narrow. 0 (the paper's): off.
    canonical_rotation: show the network every observation (clouds, previous action) rotated about the
        stage axis so that the previous action lies at polar angle 0, and rotate its chunk back
        (``data.augmentation.canonical_angle_deg``); training samples are rotated so instead of by a
        random augmentation angle. The policy is then equivariant to rotations of the scene by
        construction, and a chunk's polar angles are relative to the last pinch. Off (the paper's:
        random rotation augmentation) by default; docs/termination.md measures it.
    subgoal_weighting: in the sub-goal variant, scale the i-th cloud's embedding (i = 0 the current
        state, then the sub-goals) by ``subgoal_discount ** i`` as the reference does.
    subgoal_discount: that factor (reference 0.9), in (0, 1].
    n_action_steps: actions handed out from each predicted chunk before replanning (paper 4).
    action_frame: how the network sees an action (``pinchbot.frames.to_action_frame``): "world" (the
        paper's), "radial" (Rz relative to the pinch's polar angle about the stage centre) or "polar"
        (also x, y as radius and polar angle). The policy's inputs and outputs are physical
        world-frame actions either way.
    num_train_timesteps: DDPM training steps (paper 100).
    beta_schedule: DDPM noise schedule (paper "squaredcos_cap_v2").
    prediction_type: what the U-Net predicts from a noised chunk: "epsilon" (the noise; the paper's
        and Diffusion Policy's) or "sample" (the clean chunk, as DP3 trains); the training loss is
        the MSE to that target and the schedulers read the output accordingly.
    inference_scheduler: "ddpm" (the full chain) or "ddim" (deterministic, fewer steps).
    num_inference_steps: denoising steps at inference (<= num_train_timesteps; 100 for DDPM-100).
    termination: where an action's gamma comes from. "chunk" (the paper's): the gamma column of the
        predicted chunk. "plateau": gamma +1 on the action taken from a state whose Chamfer distance to
        the goal (both observed clouds, ``pinchbot.metrics.chamfer_mm``) improved by less than
        ``plateau_gain_mm`` over the last ``plateau_window`` actions, -1 otherwise; the chunk's gamma
        is ignored, unless ``plateau_window_working`` is set. It changes inference only (the network
        and its training are the paper's), so a run trained either way can be evaluated either way.
        docs/termination.md has the measurements.
    plateau_window: actions over which the best CD so far must improve (>= 1).
    plateau_window_working: 0 (default: one window) or a longer window [actions] that applies while the
        chunk's own gamma for the action says the policy is still working (< 0): a stall in the middle
        of the bowl (a ring that widens it slowly) is given that long before the plateau stops it,
        while a policy that says it is done stops after ``plateau_window``.
    plateau_gain_mm: the improvement [mm] below which the shape counts as no longer approaching the
        goal (>= 0).
    samples: chunks drawn per replanning (diffusion; >= 1, default 1, the paper's). With more, one
        batch of ``samples`` chunks is denoised and reduced by ``sample_reduce``: "medoid" executes the
        sampled chunk whose executed actions (the first ``n_action_steps``, normalised) lie closest to
        the others' (the least summed distance: a real sample, so a multimodal choice stays one mode),
        "mean" their average. Inference only, like ``termination``; docs/termination.md measures it.
    """

    objective: str = "diffusion"
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    pretrained: str | None = None
    freeze_encoder: bool = False
    embed_dim: int = 512
    head_hidden: tuple[int, ...] = (1024, 512)
    unet_preset: str = "paper"
    down_dims: tuple[int, ...] | None = None
    step_embed_dim: int | None = None
    kernel_size: int | None = None
    n_groups: int | None = None
    shape_features: bool = False
    sector_features: int = 0
    canonical_rotation: bool = False
    ring_direction: bool = False
    subgoal_weighting: bool = True
    subgoal_discount: float = 0.9
    n_action_steps: int = 4
    action_frame: str = "world"
    num_train_timesteps: int = 100
    beta_schedule: str = "squaredcos_cap_v2"
    prediction_type: str = "epsilon"
    inference_scheduler: str = "ddpm"
    num_inference_steps: int = 100
    termination: str = "chunk"
    plateau_window: int = 8
    plateau_window_working: int = 0
    plateau_gain_mm: float = 0.5
    samples: int = 1
    sample_reduce: str = "medoid"

    def __post_init__(self):
        check(
            isinstance(self.encoder, EncoderConfig),
            "policy.encoder must be an encoder section (name, preset, ...)",
        )
        # The preset fills the U-Net sizes left null, so it is checked before them.
        check_fields(self, "policy", {"unet_preset": one_of(UNET_PRESETS)})
        for key, value in UNET_PRESETS[self.unet_preset].items():
            if getattr(self, key) is None:
                setattr(self, key, value)
        self.head_hidden, self.down_dims = tuple(self.head_hidden), tuple(self.down_dims)
        check_fields(self, "policy", FIELD_RULES)
        # The checks that relate two fields.
        check(
            all(d % self.n_groups == 0 for d in self.down_dims),
            f"policy.down_dims {self.down_dims} must all be divisible by policy.n_groups ({self.n_groups})",
        )
        check(
            not self.ring_direction or self.action_frame == "polar-step",
            f"policy.ring_direction needs policy.action_frame: polar-step, got {self.action_frame!r}",
        )
        check(
            is_positive_int(steps := self.num_inference_steps) and steps <= self.num_train_timesteps,
            f"policy.num_inference_steps must be an integer in [1, policy.num_train_timesteps="
            f"{self.num_train_timesteps}], got {self.num_inference_steps!r}",
        )

    def check_against(self, data) -> None:
        """Checks that need the sample shapes (a ``SamplerConfig`` or a ``PolicySpec``)."""
        factor = 2 ** (len(self.down_dims) - 1)
        check(
            data.horizon % factor == 0,
            f"sampler.horizon ({data.horizon}) must be divisible by {factor} for a U-Net with "
            f"{len(self.down_dims)} levels (policy.down_dims)",
        )
        check(
            self.n_action_steps <= data.horizon,
            f"policy.n_action_steps ({self.n_action_steps}) must be <= sampler.horizon ({data.horizon})",
        )


@dataclass
class PolicySpec:
    """A trained policy's run-time config (``RUN_DIR/policy.yaml``).

    policy: the network, objective and inference settings.
    horizon: actions per predicted chunk; n_points: points per cloud the encoder sees;
    conditioning: "goal" or "subgoal"; subgoal_step: actions between sub-goal clouds.
    """

    policy: PolicyConfig = field(default_factory=PolicyConfig)
    horizon: int = 16
    n_points: int = 2048
    conditioning: str = "goal"
    subgoal_step: int = 8

    def __post_init__(self):
        check(is_positive_int(self.horizon), f"horizon must be a positive integer, got {self.horizon!r}")
        check(is_positive_int(self.n_points), f"n_points must be a positive integer, got {self.n_points!r}")
        check(self.conditioning in ("goal", "subgoal"), f"unknown conditioning {self.conditioning!r}")
        check(is_positive_int(self.subgoal_step), f"subgoal_step must be positive, got {self.subgoal_step!r}")
        self.policy.check_against(self)

    @property
    def n_subgoals(self) -> int:
        """Sub-goal clouds per condition (0 for goal conditioning)."""
        return self.horizon // self.subgoal_step if self.conditioning == "subgoal" else 0

    @classmethod
    def from_training(cls, policy: PolicyConfig, sampler) -> PolicySpec:
        """The spec of a policy trained on samples cut by ``sampler`` (a ``SamplerConfig``)."""
        return cls(policy, sampler.horizon, sampler.n_points, sampler.conditioning, sampler.subgoal_step)
