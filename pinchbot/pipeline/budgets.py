"""Budgets and variants of the paper's experiments: how much of the protocol to run, and which policies.

A :class:`Variant` is one policy of the paper (a point in the variant switches, each a config value);
a :class:`Budget` is how much of the protocol to run (demonstrations, training steps, episodes).
The table specs say which variants make which rows of Tables I-III.
"""

from __future__ import annotations

from dataclasses import dataclass

from pinchbot.config import read_yaml_source
from pinchbot.frames import EVAL_HEIGHTS_M

ENCODER_LABELS = {"pointbert": "PointBERT", "pointnet": "DP3 PointNet"}
ENCODERS = ("pointbert", "pointnet")


@dataclass(frozen=True)
class Budget:
    """How much of the protocol to run.

    n_demos: training demonstrations (heights 5-8 cm, diameters 7-12 cm, seeds 0..n_demos-1).
    train_preset / train_overrides: the policy training config (``pinchbot.config`` preset + key=value).
    encoder_preset: encoder sizes (small | paper); pretrain_steps: reconstruction pre-training steps;
    pretrain_overrides: ((PretrainConfig field, value), ...) for the pre-training run.
    runs / goals_cm: evaluation episodes per goal and the goals (paper: 3 x 8, 10, 12 cm).
    heights_m: initial cylinder heights of the evaluation [m]; run r starts from heights_m[r % len].
    max_actions: the loop's cap. workers: evaluation processes. device: training device.
    tsne_rotation_step_deg / tsne_max_points: augmentation step of the T-SNE clouds and a subsample cap.
    note: a caveat printed in the caption of every table of this budget.
    observation: what the evaluated policies see ("oracle" surface samples or the "cameras" pipeline).
    """

    name: str
    n_demos: int
    train_preset: str
    train_overrides: tuple = ()
    encoder_preset: str = "small"
    pretrain_steps: int = 300
    pretrain_overrides: tuple = ()
    runs: int = 2
    goals_cm: tuple = (8.0, 10.0, 12.0)
    heights_m: tuple = EVAL_HEIGHTS_M
    max_actions: int = 60
    workers: int = 2
    device: str = "cpu"
    tsne_rotation_step_deg: float = 30.0
    tsne_max_points: int = 1500
    note: str = ""  # said in the caption of every table this budget writes
    observation: str = "oracle"  # what evaluated policies see: "oracle" or "cameras"


def _pretrain_preset(name: str = "pretrain-cpu-small") -> tuple:
    """The pre-training preset's fields (but the encoder and steps, which the budget sets)."""
    return tuple((k, v) for k, v in read_yaml_source(name).items() if k not in ("encoder", "steps"))


# Episodes per table cell: 9 runs per goal, run r starting from the r % 3-th of the evaluation's
# three cylinder heights (5.5 / 6.5 / 7.5 cm): the paper's 3 runs x 3 initial heights.
CELL_RUNS = 9
# The cpu budget's cells: 18 runs per goal (6 per initial height, each with its own goal seed), paired
# across rows like the 9 (the first 9 are the same episodes, so a 9-run folder is extended, not redone):
# at 80 % power the paired test resolves differences of 1.16 paired standard deviations with 9 pairs, 0.72
# with 18 (pinchbot.eval.stats.detectable_difference).
CPU_CELL_RUNS = 18


# The training recipe on top of the cpu-small preset (docs/training.md): polar-step with the ring
# direction, the clean-chunk objective (DP3's), batch 64 at lr 1e-3, bf16 autocast where the CPU has
# it; the demo trains it for 4000 steps, the cpu budget's tables for CPU_RECIPE_STEPS.
def recipe(steps: int) -> tuple[str, ...]:
    """The recipe's overrides for ``steps`` steps of batch 64."""
    return (
        "policy.action_frame=polar-step",
        "policy.ring_direction=true",
        "policy.prediction_type=sample",
        f"train.steps={steps}",
        "train.batch_size=64",
        "train.lr=1e-3",
        "train.checkpoint_every=500",
    )


FAST_RECIPE = recipe(4000)
# Ten policies (Tables I-III) at 2 a time: PointBERT trains at ~100 samples/s of batch 64 per job, so
# 2500 steps (160k samples, 1.7x the batch-16 budget's 96k) keep the chain inside its 3 hours.
CPU_RECIPE_STEPS = 2500

BUDGETS = {
    "tiny": Budget(
        "tiny",
        n_demos=4,
        train_preset="cpu-small",
        train_overrides=("train.steps=20", "train.batch_size=4", "train.warmup_steps=5"),
        pretrain_steps=10,
        pretrain_overrides=(("eval_shapes", 8), ("batch_size", 8)),
        runs=1,
        goals_cm=(10.0,),
        max_actions=12,
        workers=1,
        tsne_rotation_step_deg=90.0,
        tsne_max_points=300,
    ),
    "small": Budget(
        "small",
        n_demos=10,
        train_preset="cpu-small",
        # cpu-small networks, 40 steps at batch 8 (~0.5 s/step PointNet, ~2 s/step PointBERT on an
        # idle 2-core machine): 10 policies for Tables I + III in about half an hour. Far from
        # converged: it checks the whole pipeline; method comparisons need the paper budget.
        train_overrides=(
            "train.steps=40",
            "train.batch_size=8",
            "train.warmup_steps=5",
            "train.checkpoint_every=20",
        ),
        pretrain_steps=100,
        pretrain_overrides=(("eval_shapes", 16), ("batch_size", 16)),
        runs=CELL_RUNS,
        max_actions=30,
        workers=2,
        note="a pipeline check (40 training steps per policy, far from converged): its comparisons do "
        "not test the method; use --budget cpu",
    ),
    # Every policy of Tables I-III trained with the recipe until its loss plateau (train.stop_at_plateau:
    # the last 1000 steps' mean within 2 % of the 1000 before) or CPU_RECIPE_STEPS, whichever comes first
    # (the paper's objective and frame are the `paper` budget's), 18 episodes per cell.
    "cpu": Budget(
        "cpu",
        n_demos=20,
        train_preset="cpu-small",
        train_overrides=recipe(CPU_RECIPE_STEPS) + ("train.stop_at_plateau=true",),
        pretrain_steps=300,
        pretrain_overrides=_pretrain_preset(),
        runs=CPU_CELL_RUNS,
        max_actions=60,
        workers=2,
    ),
    "paper": Budget(
        "paper",
        n_demos=20,
        train_preset="paper",
        encoder_preset="paper",
        pretrain_steps=20000,
        runs=CELL_RUNS,
        max_actions=100,
        workers=8,
        device="cuda",
        tsne_rotation_step_deg=2.0,
        tsne_max_points=20000,
    ),
}


@dataclass(frozen=True)
class Variant:
    """One policy of the paper: a point in the variant switches (a config value each)."""

    encoder: str
    guidance: str = "binary"
    conditioning: str = "goal"
    objective: str = "diffusion"
    pretrained: bool = True

    @property
    def name(self) -> str:
        pre = "pretrained" if self.pretrained else "scratch"
        return f"{self.encoder}-{self.guidance}-{self.conditioning}-{self.objective}-{pre}"


TABLE1_VARIANTS = (
    ("Binary Pred.", dict()),
    ("Cont. Guid.", dict(guidance="progress")),
    ("Sub-Goal", dict(conditioning="subgoal")),
)
# Table III rows: (label, variant switches, projection on)
TABLE3_ROWS = (
    ("Pretraining", dict(), True),
    ("No pretraining", dict(pretrained=False), True),
    ("No col. proj.", dict(), False),
    ("Regression", dict(objective="regression"), True),
)


def table1_spec() -> list[tuple]:
    """Table I / II rows: ((encoder label, variant label), Variant, projection on)."""
    return [
        ((ENCODER_LABELS[e], label), Variant(e, **sw), True)
        for e in ENCODERS
        for label, sw in TABLE1_VARIANTS
    ]


def table3_spec() -> list[tuple]:
    """Table III rows: ((encoder label, ablation label), Variant, projection on)."""
    return [
        ((ENCODER_LABELS[e], label), Variant(e, **sw), proj)
        for e in ENCODERS
        for label, sw, proj in TABLE3_ROWS
    ]


def variant_overrides(v: Variant, budget: Budget) -> list[str]:
    """The training-config overrides that select a variant (field names of ``TrainConfig``)."""
    return [
        f"policy.encoder.name={v.encoder}",
        f"policy.encoder.preset={budget.encoder_preset}",
        f"policy.objective={v.objective}",
        f"sampler.guidance={v.guidance}",
        f"sampler.conditioning={v.conditioning}",
        f"train.device={'cpu' if budget.device == 'cpu' else 'auto'}",
    ]
