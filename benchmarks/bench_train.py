"""Training throughput of the demo's recipe, each speed-up on and off side by side in one process.

    .venv/bin/python benchmarks/bench_train.py [--rounds 7] [--steps-per-round 4] [--loss-samples 16000]
        [--data STORE] [--only 'NAME;NAME']

Every setting is the policy trainer itself (``pinchbot.policy.train.PolicyTrainer``: sampling, forward,
backward, fused AdamW, LR schedule, EMA) built from the demo's training config with a few overrides.
The settings' steps are interleaved (round r runs ``--steps-per-round`` steps of every setting in
turn), so a host whose speed drifts moves them alike; each setting's samples/s is the median over the
rounds with the min-max spread, and its ratio is to ``today`` (the trainer before the speed-ups:
fp32, eager, batch 16, one thread) measured in the same rounds.

With ``--loss-samples N`` each setting is then trained afresh for N samples (its own batch size: N /
batch steps, the schedule set for that many steps) and the mean training loss of its last fifth is
printed: a speed-up that learns less per sample shows there. Loss of the ``sample`` objective is on
another scale (the clean chunk, not the noise) and is not comparable with epsilon's.

Data: the episodes of ``--data STORE`` (e.g. a demo's ``data/demos.zarr``), else 20 synthetic
episodes. The settings and their overrides are in ``SETTINGS``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from pinchbot.config import load_config
from pinchbot.data.synthetic import synthetic_episode
from pinchbot.pipeline.budgets import FAST_RECIPE
from pinchbot.pipeline.demo import demo_budget
from pinchbot.policy.train import PolicyTrainer, TrainConfig, _data, apply_threads

# The trainer before this benchmark's speed-ups: the demo's recipe of 2026-12-21 as it trained (on top
# of today's demo config, so every field the new recipe changes is set back).
TODAY = (
    "policy.action_frame=polar",
    "policy.ring_direction=false",
    "policy.prediction_type=epsilon",
    "sampler.n_points=512",
    "train.steps=6000",
    "train.batch_size=16",
    "train.lr=5e-4",
    "train.precision=fp32",
    "train.compile=false",
    "train.threads=1",
)
RECIPE = FAST_RECIPE + ("train.precision=auto",)
# name -> overrides on top of TODAY (later ones win).
SETTINGS = {
    "today": (),
    "today, 2 threads": ("train.threads=2",),
    "bf16": ("train.precision=bf16",),
    "batch 64": ("train.batch_size=64", "train.lr=1e-3"),
    "batch 64, bf16": ("train.batch_size=64", "train.lr=1e-3", "train.precision=bf16"),
    "batch 64, bf16, 2 threads": (
        "train.batch_size=64",
        "train.lr=1e-3",
        "train.precision=bf16",
        "train.threads=2",
    ),
    "batch 64, compile": ("train.batch_size=64", "train.lr=1e-3", "train.compile=true"),
    "batch 64, bf16, compile": (
        "train.batch_size=64",
        "train.lr=1e-3",
        "train.precision=bf16",
        "train.compile=true",
    ),
    "batch 64, EMA every 4": ("train.batch_size=64", "train.lr=1e-3", "train.ema_every=4"),
    "batch 64, 256 points": ("train.batch_size=64", "train.lr=1e-3", "sampler.n_points=256"),
    "batch 128, bf16": ("train.batch_size=128", "train.lr=1.4e-3", "train.precision=bf16"),
    # The recipe the demo trains with now (pinchbot.pipeline.budgets.FAST_RECIPE).
    "recipe": RECIPE,
    "recipe, 2 threads": RECIPE + ("train.threads=2",),
    # The tables' other encoder (cpu-small PointBERT), for the cpu budget's plan.
    "PointBERT, today": ("policy.encoder.name=pointbert",),
    "PointBERT, bf16": ("policy.encoder.name=pointbert", "train.precision=bf16"),
    "PointBERT, recipe": RECIPE + ("policy.encoder.name=pointbert",),
    "PointBERT, recipe, fp32": RECIPE + ("policy.encoder.name=pointbert", "train.precision=fp32"),
    "PointBERT, recipe, 2 threads": RECIPE + ("policy.encoder.name=pointbert", "train.threads=2"),
}


def demo_overrides() -> list[str]:
    """The demo's training config (the fast recipe + the demo's termination)."""
    return list(demo_budget(quick=False).train_overrides)


def build(name: str, episodes, total_steps: int | None = None, extra=()):
    overrides = demo_overrides() + list(TODAY) + list(SETTINGS[name]) + list(extra)
    if total_steps is not None:
        overrides.append(f"train.steps={total_steps}")
    cfg = load_config(TrainConfig, "cpu-small", overrides)
    torch.manual_seed(cfg.train.seed)
    _, sampler = _data(cfg, episodes, "cpu", cfg.train.seed)
    return PolicyTrainer(cfg, sampler, cfg.train.steps), cfg


def throughput(names, episodes, rounds: int, per_round: int) -> dict:
    trainers, warm = {}, {}
    for name in names:
        trainer, cfg = build(name, episodes)
        apply_threads(cfg.train.threads)
        t0 = time.perf_counter()
        for _ in range(2):  # allocator, kernels, and compilation for a compiled setting
            trainer.step()
        warm[name] = time.perf_counter() - t0
        trainers[name] = (trainer, cfg)
        print(f"  built {name!r} (first 2 steps {warm[name]:.1f} s)", flush=True)
    rates = {name: [] for name in names}
    for r in range(rounds):
        for name in names:
            trainer, cfg = trainers[name]
            apply_threads(cfg.train.threads)
            t0 = time.perf_counter()
            for _ in range(per_round):
                trainer.step()
            rates[name].append(per_round * cfg.train.batch_size / (time.perf_counter() - t0))
        print(f"  round {r + 1}/{rounds} done", flush=True)
    return {name: (statistics.median(v), min(v), max(v), warm[name]) for name, v in rates.items()}


def loss_after(name: str, episodes, samples: int) -> float:
    cfg0 = load_config(TrainConfig, "cpu-small", demo_overrides() + list(TODAY) + list(SETTINGS[name]))
    steps = max(10, samples // cfg0.train.batch_size)
    trainer, cfg = build(name, episodes, total_steps=steps, extra=(f"train.warmup_steps={steps // 10}",))
    apply_threads(cfg.train.threads)
    losses = [float(trainer.step()) for _ in range(steps)]
    tail = losses[-max(1, steps // 5) :]
    return sum(tail) / len(tail)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--steps-per-round", type=int, default=4)
    ap.add_argument("--loss-samples", type=int, default=16000, help="0: skip the loss comparison")
    ap.add_argument("--data", default=None, help="an episode store (default: 20 synthetic episodes)")
    ap.add_argument("--only", default=None, help="';'-separated setting names (today is always run)")
    args = ap.parse_args()
    if args.data:
        from pinchbot.data.store import read_episodes

        episodes = read_episodes(args.data)
    else:
        episodes = [synthetic_episode(seed=i) for i in range(20)]
    names = list(SETTINGS)
    if args.only:
        wanted = [n.strip() for n in args.only.split(";")]
        unknown = [n for n in wanted if n not in SETTINGS]
        if unknown:
            raise SystemExit(f"bench_train: unknown setting(s) {unknown}; known: {list(SETTINGS)}")
        names = ["today"] + [n for n in wanted if n != "today"]
    print(f"torch {torch.__version__}, {torch.get_num_threads()} default threads; {len(episodes)} episodes")
    res = throughput(names, episodes, args.rounds, args.steps_per_round)
    base = res["today"][0]
    losses = {}
    if args.loss_samples:
        for name in names:
            t0 = time.perf_counter()
            losses[name] = loss_after(name, episodes, args.loss_samples)
            print(
                f"  loss after {args.loss_samples} samples, {name!r}: {losses[name]:.4f} "
                f"({time.perf_counter() - t0:.0f} s)",
                flush=True,
            )
    print(
        f"\n| setting | samples/s (median, min-max over {args.rounds} rounds) | x today | first 2 steps [s] "
        f"| loss after {args.loss_samples} samples |"
    )
    print("|---|---|---|---|---|")
    for name in names:
        med, lo, hi, warm = res[name]
        loss = f"{losses[name]:.4f}" if name in losses else ""
        print(f"| {name} | {med:.0f} ({lo:.0f}-{hi:.0f}) | {med / base:.2f} | {warm:.1f} | {loss} |")


if __name__ == "__main__":
    main()
