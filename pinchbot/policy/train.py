"""Training a PinchBot policy: ``train_policy(cfg, data, out_dir)`` and its config ``TrainConfig``.

AdamW (lr 1e-4, wd 1e-6; PyTorch's fused kernel: the cpu-small policy's training step, 4 M
parameters, spent an eighth of its CPU time in the multi-tensor AdamW), cosine schedule with 500 warm-up
steps (diffusers ``get_scheduler``), EMA of the weights (diffusers ``EMAModel``, its multi-tensor
update; warm-up power 0.75: decay = 1 - (1 + step) ** -0.75, capped at ``ema_max_decay``),
rotation augmentation on the fly (``TrainingSampler``), tqdm progress, CSV + TensorBoard logs and
atomic checkpoints (``pinchbot.policy.run_dir``). Runs through Hugging
Face Accelerate, so ``accelerate launch -m pinchbot.cli train ...`` (or ``accelerate launch
$(which pinchbot) train ...``) trains on several GPUs / nodes unchanged; on one CPU it runs as is.
``--resume`` continues from the last checkpoint with the same step, optimiser, LR schedule, EMA and
random-number states, so an interrupted run finishes exactly as an uninterrupted one would (on one
process; with several processes the other ranks' data streams are re-seeded from the step).
"""

from __future__ import annotations

import hashlib
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch
from accelerate import Accelerator
from diffusers.training_utils import EMAModel

from pinchbot.config import check, save_config
from pinchbot.data.normalizer import Normalizer
from pinchbot.data.sampler import SamplerConfig, TrainingSampler
from pinchbot.data.store import read_episodes
from pinchbot.models.encoders import load_pretrained_encoder
from pinchbot.policy import run_dir as rd
from pinchbot.policy.config import PolicyConfig, PolicySpec
from pinchbot.policy.modeling import PolicyModel
from pinchbot.utils.checkpoint import load_state_dict_checked
from pinchbot.utils.device import resolve_device
from pinchbot.utils.io import atomic_write_text
from pinchbot.utils.training import LR_SCHEDULES, TrainingRun, lr_schedule, train_steps


@dataclass
class TrainLoopConfig:
    """The optimisation loop.

    steps: optimiser steps in total (each of ``batch_size`` samples per process).
    epochs: when set, replaces ``steps`` by ceil(epochs * samples_per_epoch / (batch_size * processes)),
        an epoch being one sample per (episode, rotation copy), as in the reference (3600 per epoch for
        20 demonstrations x 180 rotations).
    batch_size: samples per step and process (reference 8).
    lr, weight_decay: AdamW (1e-4, 1e-6). lr_scheduler: diffusers schedule name ("cosine").
    warmup_steps: linear LR warm-up steps (500).
    ema_power: EMA warm-up power (0.75). ema_max_decay: the EMA decay's cap (0.9999).
    grad_clip_norm: clip the gradient norm to this value, or null for no clipping.
    checkpoint_every: steps between checkpoints (a killed run loses at most this many steps).
    log_every: steps between CSV / TensorBoard rows (mean loss since the last row).
    seed: seeds weights, data order, rotations, diffusion noise.
    device: "auto" (GPU when Accelerate finds one), "cpu" or "cuda".
    """

    OVERRULED_BY: ClassVar[dict] = {"steps": "epochs"}  # an override of steps with epochs set: an error

    steps: int = 1000
    epochs: float | None = None
    batch_size: int = 8
    lr: float = 1e-4
    weight_decay: float = 1e-6
    lr_scheduler: str = "cosine"
    warmup_steps: int = 500
    ema_power: float = 0.75
    ema_max_decay: float = 0.9999
    grad_clip_norm: float | None = None
    checkpoint_every: int = 1000
    log_every: int = 10
    seed: int = 0
    device: str = "auto"

    def __post_init__(self):
        check(_pos_int(self.steps), f"train.steps must be a positive integer, got {self.steps!r}")
        check(
            self.epochs is None or self.epochs > 0,
            f"train.epochs must be positive or null, got {self.epochs!r}",
        )
        check(
            _pos_int(self.batch_size), f"train.batch_size must be a positive integer, got {self.batch_size!r}"
        )
        check(self.lr > 0, f"train.lr must be positive, got {self.lr!r}")
        check(self.weight_decay >= 0, f"train.weight_decay must be >= 0, got {self.weight_decay!r}")
        check(
            self.lr_scheduler in LR_SCHEDULES,
            f"train.lr_scheduler must be one of {LR_SCHEDULES}, got {self.lr_scheduler!r}",
        )
        check(
            isinstance(self.warmup_steps, int) and self.warmup_steps >= 0,
            f"train.warmup_steps must be an integer >= 0, got {self.warmup_steps!r}",
        )
        check(self.ema_power > 0, f"train.ema_power must be positive, got {self.ema_power!r}")
        check(
            0.0 <= self.ema_max_decay < 1.0,
            f"train.ema_max_decay must be in [0, 1), got {self.ema_max_decay!r}",
        )
        check(
            self.grad_clip_norm is None or self.grad_clip_norm > 0,
            f"train.grad_clip_norm must be positive or null, got {self.grad_clip_norm!r}",
        )
        check(
            _pos_int(self.checkpoint_every),
            f"train.checkpoint_every must be a positive integer, got {self.checkpoint_every!r}",
        )
        check(_pos_int(self.log_every), f"train.log_every must be a positive integer, got {self.log_every!r}")
        check(
            isinstance(self.seed, int) and self.seed >= 0,
            f"train.seed must be an integer >= 0, got {self.seed!r}",
        )
        check(
            self.device in ("auto", "cpu", "cuda"),
            f"train.device must be 'auto', 'cpu' or 'cuda', got {self.device!r}",
        )

    def total_steps(self, samples_per_epoch: int, n_processes: int = 1) -> int:
        if self.epochs is None:
            return self.steps
        return max(1, math.ceil(self.epochs * samples_per_epoch / (self.batch_size * n_processes)))


@dataclass
class TrainConfig:
    """Everything a run needs: ``sampler`` (data / variant), ``policy`` (network), ``train`` (loop).

    The presets ``paper`` and ``cpu-small`` are YAML files in ``pinchbot/configs``;
    ``load_config(TrainConfig, "cpu-small", ["sampler.guidance=progress"])`` builds one.
    """

    sampler: SamplerConfig = field(default_factory=SamplerConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    train: TrainLoopConfig = field(default_factory=TrainLoopConfig)

    def __post_init__(self):
        self.policy.check_against(self.sampler)

    def spec(self) -> PolicySpec:
        """What the trained policy needs at run time (written to ``RUN_DIR/policy.yaml``)."""
        return PolicySpec.from_training(self.policy, self.sampler)


def _pos_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value > 0


def _episodes(data):
    if isinstance(data, (str, Path)):
        return read_episodes(data), str(data)
    episodes = list(data)
    return episodes, f"<{len(episodes)} episodes in memory>"


def data_fingerprint(episodes) -> str:
    """A hash of what the policy learns from (every cloud and action, the goals' meta), not of a path."""
    h = hashlib.sha256()
    for ep in episodes:
        for arr in (ep.clouds, ep.actions):
            a = np.ascontiguousarray(np.asarray(arr, dtype=np.float32))
            h.update(str(a.shape).encode())
            h.update(a.tobytes())
    return h.hexdigest()


def train_policy(
    cfg: TrainConfig,
    data_path,
    out_dir,
    resume: bool = True,
    progress: bool = True,
    stop_after_steps: int | None = None,
) -> Path:
    """Train into ``out_dir`` and return it.

    data_path: an episode store (PATH.zarr) or a list of ``Episode``. resume: continue the run already
    in ``out_dir`` (same config and same data required); a finished run is returned as is. Without
    resume an existing run is an error. stop_after_steps: checkpoint and return after this many steps of
    this call (for time-boxed jobs); run again to continue. A non-finite loss stops with a ValueError
    naming the step; Ctrl-C / SIGTERM checkpoints the step reached, then raises KeyboardInterrupt.
    """
    out = Path(out_dir)
    run = TrainingRun(out, cfg, resume=resume, may_change=("train.device",))
    info = run.info()
    if run.exists and info and info.get("finished"):
        return out
    episodes, data_name = _episodes(data_path)
    if not episodes:
        raise ValueError(f"{data_name}: no episodes to train on")
    fingerprint = data_fingerprint(episodes)
    run.check_data(fingerprint, data_name)
    tc = cfg.train
    accelerator = Accelerator(cpu=resolve_device(tc.device, "train.device") == "cpu")
    device, rank, main = accelerator.device, accelerator.process_index, accelerator.is_main_process

    torch.manual_seed(tc.seed)
    normalizer = (
        Normalizer.from_json((out / rd.NORMALIZER).read_text())
        if (out / rd.NORMALIZER).exists()
        else Normalizer.fit(
            episodes, rotation_step_deg=cfg.sampler.rotation_step_deg, action_frame=cfg.policy.action_frame
        )
    )
    sampler = TrainingSampler(
        episodes,
        normalizer,
        cfg.sampler,
        device=device,
        seed=tc.seed,
        canonical=cfg.policy.canonical_rotation,
        ring_direction=cfg.policy.ring_direction,
    )
    samples_per_epoch = len(episodes) * sampler.n_rotations
    total = tc.total_steps(samples_per_epoch, accelerator.num_processes)

    model = PolicyModel(cfg.spec()).to(device)
    if cfg.policy.pretrained and not run.resuming:
        load_pretrained_encoder(model.encoder, cfg.policy.pretrained, cfg.policy.encoder)
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=tc.lr, weight_decay=tc.weight_decay, fused=True)
    schedule = lr_schedule(optimizer, tc.lr_scheduler, tc.warmup_steps, total)
    ema = EMAModel(
        model.parameters(), decay=tc.ema_max_decay, use_ema_warmup=True, power=tc.ema_power, foreach=True
    )
    g_data = torch.Generator().manual_seed(tc.seed * 7919 + 1 + rank)
    g_noise = torch.Generator(device=device).manual_seed(tc.seed * 7919 + 2 + rank)

    step = 0
    if run.resuming:
        weights, state = run.load_checkpoint()
        load_state_dict_checked(model, weights[rd.MODEL], what=f"{out / rd.CHECKPOINT / rd.MODEL}")
        optimizer.load_state_dict(state["optimizer"])
        schedule.load_state_dict(state["lr_scheduler"])
        ema.load_state_dict(state["ema"])
        ema.to(device)
        step = int(state["step"])
        rng = state["rng"]
        torch.set_rng_state(rng["torch"])
        if rank == 0:
            g_data.set_state(rng["data"])
            g_noise.set_state(rng["noise"].to(g_noise.get_state().device))
        else:
            g_data.manual_seed(tc.seed * 7919 + 1 + rank + 104729 * step)
            g_noise.manual_seed(tc.seed * 7919 + 2 + rank + 104729 * step)
    elif main:
        run.write_config()
        save_config(cfg.spec(), out / rd.POLICY_SPEC)
        atomic_write_text(out / rd.NORMALIZER, normalizer.to_json() + "\n")
    info = {
        "step": step,
        "total_steps": total,
        "finished": False,
        "data": (info or {}).get("data", data_name),
        "data_fingerprint": fingerprint,
        "episodes": len(episodes),
        "samples_per_epoch": samples_per_epoch,
    }
    if main:
        run.write_info(info)

    model, optimizer = accelerator.prepare(model, optimizer)
    unwrapped = accelerator.unwrap_model(model)
    logger = _Logger(out, step, enabled=main)

    def checkpoint(at_step: int) -> None:
        accelerator.wait_for_everyone()
        if not main:
            return
        raw = {k: v.detach().clone() for k, v in unwrapped.state_dict().items()}
        ema.store(unwrapped.parameters())
        ema.copy_to(unwrapped.parameters())
        ema_state = {k: v.detach().clone() for k, v in unwrapped.state_dict().items()}
        ema.restore(unwrapped.parameters())
        state = {
            "optimizer": optimizer.state_dict(),
            "lr_scheduler": schedule.state_dict(),
            "ema": ema.state_dict(),
            "rng": {"torch": torch.get_rng_state(), "data": g_data.get_state(), "noise": g_noise.get_state()},
        }
        logger.row(at_step, schedule.get_last_lr()[0], time.perf_counter() - t0)
        # The log first: killed in between, it runs ahead of the checkpoint (a resume drops those rows
        # and logs them again), never behind it (rows up to the checkpoint would be lost for good).
        logger.flush()
        run.save_checkpoint({rd.MODEL: raw, rd.EMA: ema_state}, state, at_step, publish=(rd.MODEL, rd.EMA))
        run.write_info({**info, "step": at_step, "finished": at_step >= total})

    def one_step(at_step: int) -> float:
        model.train()
        batch = sampler.sample_batch(tc.batch_size, generator=g_data)
        loss = model(batch, generator=g_noise)
        accelerator.backward(loss)
        if tc.grad_clip_norm is not None:
            accelerator.clip_grad_norm_(params, tc.grad_clip_norm)
        optimizer.step()
        schedule.step()
        optimizer.zero_grad(set_to_none=True)
        ema.step(unwrapped.parameters())
        loss_value = float(loss.detach())
        logger.add(loss_value)
        if progress and main and at_step + 1 == step + ESTIMATE_AFTER_STEPS and stop_at > at_step + 1:
            rate = ESTIMATE_AFTER_STEPS / (time.perf_counter() - t0)
            left = _minutes((stop_at - at_step - 1) / rate)
            print(f"train {out.name}: {rate:.2f} steps/s, about {left} left", flush=True)
        if (at_step + 1) % tc.log_every == 0:
            logger.row(at_step + 1, schedule.get_last_lr()[0], time.perf_counter() - t0)
        return loss_value

    stop_at = total if stop_after_steps is None else min(total, step + int(stop_after_steps))
    if progress and main:
        how = f"train.epochs={tc.epochs}" if tc.epochs is not None else "train.steps"
        print(
            f"train {out.name}: {total} steps planned ({how}; batch {tc.batch_size} x "
            f"{accelerator.num_processes} process(es)); this call runs steps {step + 1}..{stop_at}"
        )
    t0 = time.perf_counter()
    try:
        train_steps(
            one_step,
            checkpoint,
            start=step,
            stop=stop_at,
            total=total,
            checkpoint_every=tc.checkpoint_every,
            desc=f"train {out.name}",
            progress=progress and main,
        )
    finally:
        logger.close()
    return out


ESTIMATE_AFTER_STEPS = 20  # the wall-time estimate is printed after this many steps


def _minutes(seconds: float) -> str:
    return f"{seconds / 60:.1f} min" if seconds < 5400 else f"{seconds / 3600:.1f} h"


class _Logger:
    """Mean loss per ``log_every`` steps to ``log.csv`` and TensorBoard (main process only).

    On resume, CSV rows and TensorBoard events past the resumed step (written after the last
    checkpoint of a killed run) are dropped, so the curves have no duplicates.
    """

    def __init__(self, out: Path, step: int, enabled: bool):
        self.enabled, self.losses, self.path = enabled, [], out / rd.LOG_CSV
        self.writer = None
        if not enabled:
            return
        rows = self.path.read_text().splitlines()[1:] if self.path.exists() else []
        kept = [r for r in rows if r and int(r.split(",")[0]) <= step]
        atomic_write_text(self.path, "\n".join(["step,loss,lr,elapsed_s", *kept]) + "\n")
        self.file = open(self.path, "a")  # noqa: SIM115 (kept open for the run, closed in close())
        try:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(out / rd.TENSORBOARD), purge_step=step)
        except ImportError:  # tensorboard is a dependency, but the CSV log is enough to train
            self.writer = None

    def add(self, loss: float) -> None:
        self.losses.append(loss)

    def row(self, step: int, lr: float, elapsed_s: float) -> None:
        if not self.enabled or not self.losses:
            return
        mean = sum(self.losses) / len(self.losses)
        self.losses = []
        self.file.write(f"{step},{mean:.6g},{lr:.6g},{elapsed_s:.2f}\n")
        if self.writer is not None:
            self.writer.add_scalar("train/loss", mean, step)
            self.writer.add_scalar("train/lr", lr, step)

    def flush(self) -> None:
        if self.enabled:
            self.file.flush()
            if self.writer is not None:
                self.writer.flush()

    def close(self) -> None:
        if self.enabled:
            self.file.close()
            if self.writer is not None:
                self.writer.close()
