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

import contextlib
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
from pinchbot.data.store import EpisodeStore
from pinchbot.models.encoders import load_pretrained_encoder
from pinchbot.policy import run_dir as rd
from pinchbot.policy.config import PolicyConfig, PolicySpec
from pinchbot.policy.modeling import PolicyModel
from pinchbot.utils.checkpoint import load_state_dict_checked
from pinchbot.utils.device import resolve_device
from pinchbot.utils.io import atomic_write_text
from pinchbot.utils.malloc import MALLOC_MODES, set_malloc
from pinchbot.utils.tensorboard import tensorboard_writer
from pinchbot.utils.training import (
    LR_SCHEDULES,
    PLATEAU_REL_TOL,
    PLATEAU_WINDOW_STEPS,
    TrainingRun,
    lr_schedule,
    plateau_step,
    read_loss_curve,
    train_steps,
)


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
    stop_at_plateau: end the run (finished) at the first checkpoint where the loss has reached its
        plateau (``pinchbot.utils.training.plateau_step``: the mean loss of the last ``plateau_window``
        steps within ``plateau_rel_tol`` of the window before; 1000 steps and 2 %), or at ``steps``,
        whichever comes first.

    How the steps are computed (the same optimisation; docs/training.md has the measurements):
    precision: "auto" (bf16 autocast on a CPU that computes bf16 natively: AVX-512 BF16 or AMX; fp32
        elsewhere, and on GPUs until ``benchmarks/gpu_check.py`` has measured bf16 there), "bf16" or
        "fp32". bf16 autocasts the forward pass; the weights, gradients and optimiser stay fp32.
    compile: "auto" (``AUTO_COMPILE``), true or false: ``torch.compile`` of the encoder and the U-Net.
    threads: torch's intra-op threads for the run: "auto" (as the process has them: torch's default,
        ``OMP_NUM_THREADS``, or what ``pinchbot experiment --jobs`` gives each job) or a positive integer.
    ema_every: update the EMA every this many steps (1: every step).
    malloc: "keep" (default: freed buffers stay in the process's heap for the next step, 1.2-1.7x on
        this CPU; ``pinchbot.utils.malloc``, glibc only, elsewhere nothing to set) or "system" (the C
        library's defaults). The run's process keeps the setting.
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
    stop_at_plateau: bool = False
    plateau_window: int = PLATEAU_WINDOW_STEPS
    plateau_rel_tol: float = PLATEAU_REL_TOL
    precision: str = "auto"
    compile: bool | str = "auto"
    threads: int | str = "auto"
    ema_every: int = 1
    malloc: str = "keep"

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
        check(
            isinstance(self.stop_at_plateau, bool),
            f"train.stop_at_plateau must be true or false, got {self.stop_at_plateau!r}",
        )
        check(
            _pos_int(self.plateau_window),
            f"train.plateau_window must be a positive integer, got {self.plateau_window!r}",
        )
        check(self.plateau_rel_tol >= 0, f"train.plateau_rel_tol must be >= 0, got {self.plateau_rel_tol!r}")
        check(
            self.precision in PRECISIONS,
            f"train.precision must be one of {PRECISIONS}, got {self.precision!r}",
        )
        check(
            self.compile in (True, False, "auto"),
            f"train.compile must be true, false or 'auto', got {self.compile!r}",
        )
        check(
            self.threads == "auto" or _pos_int(self.threads),
            f"train.threads must be 'auto' or a positive integer, got {self.threads!r}",
        )
        check(_pos_int(self.ema_every), f"train.ema_every must be a positive integer, got {self.ema_every!r}")
        check(self.malloc in MALLOC_MODES, f"train.malloc must be one of {MALLOC_MODES}, got {self.malloc!r}")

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


PRECISIONS = ("auto", "bf16", "fp32")
# The fields that say how the steps are computed, not what is learned: a resume may change them.
HOW_FIELDS = ("train.device", "train.precision", "train.compile", "train.threads", "train.malloc")
# torch.compile on the CPU: ~10 % faster steps for 4-6 minutes of compilation (docs/training.md): off.
AUTO_COMPILE = False


def cpu_has_bf16() -> bool:
    """Whether this CPU computes bf16 natively (AVX-512 BF16 or AMX tiles; Linux's /proc/cpuinfo)."""
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return any(f in flags.split() for f in ("avx512_bf16", "amx_bf16"))


def resolve_precision(precision: str, device) -> str:
    """``train.precision`` -> "bf16" or "fp32" on ``device`` ("auto": bf16 where it is native)."""
    if precision != "auto":
        return precision
    # Measured on the CPU only (docs/training.md); on a GPU it stays fp32 until benchmarks/gpu_check.py
    # has measured bf16 there (train.precision=bf16 asks for it).
    return "bf16" if torch.device(device).type == "cpu" and cpu_has_bf16() else "fp32"


def resolve_compile(compile_: bool | str, device) -> bool:
    """``train.compile`` -> whether to ``torch.compile`` the encoder and U-Net ("auto": ``AUTO_COMPILE``)."""
    return AUTO_COMPILE if compile_ == "auto" else bool(compile_)


def apply_threads(threads: int | str) -> int:
    """Set torch's intra-op threads for ``train.threads`` ("auto": leave them as they are); -> the
    threads in use."""
    if threads != "auto":
        torch.set_num_threads(int(threads))
    return torch.get_num_threads()


def read_loss_rows(run_dir) -> list[tuple[int, float]]:
    """(step, loss) rows of a run's ``log.csv`` (the plateau rule's input)."""
    return list(zip(*read_loss_curve(run_dir)))


def _pos_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value > 0


def _episodes(data):
    """-> (episodes, a name for them, the store's observation mode or None for episodes in memory)."""
    if isinstance(data, (str, Path)):
        store = EpisodeStore(data)
        return store.episodes(), str(data), store.observation
    episodes = list(data)
    return episodes, f"<{len(episodes)} episodes in memory>", None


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

    The stages: ``_open_run`` (the folder, the data, the device), ``_data`` (normaliser and sampler),
    ``PolicyTrainer`` (model, optimiser, schedule, EMA, random streams: one ``step()``), ``_restore``
    (a resumed run's state), ``_loop`` (the shared loop with logs and checkpoints).
    """
    opened = _open_run(cfg, data_path, out_dir, resume)
    if opened is None:
        return Path(out_dir)
    out, run, info, episodes, accelerator = (
        opened.out,
        opened.run,
        opened.info,
        opened.episodes,
        opened.accelerator,
    )
    tc = cfg.train
    if tc.stop_at_plateau and accelerator.num_processes > 1:
        raise ValueError(
            "train.stop_at_plateau is decided on the main process only: train with one process, or "
            "without the plateau stop"
        )
    threads = apply_threads(tc.threads)
    malloc = set_malloc(tc.malloc)
    torch.manual_seed(tc.seed)
    normalizer, sampler = _data(cfg, episodes, accelerator.device, tc.seed, out / rd.NORMALIZER)
    samples_per_epoch = len(episodes) * sampler.n_rotations
    total = tc.total_steps(samples_per_epoch, accelerator.num_processes)
    trainer = PolicyTrainer(
        cfg, sampler, total, accelerator, pretrained=None if run.resuming else cfg.policy.pretrained
    )
    step = _restore(trainer, run) if run.resuming else 0
    if not run.resuming and accelerator.is_main_process:
        run.write_config()
        save_config(cfg.spec(), out / rd.POLICY_SPEC)
        atomic_write_text(out / rd.NORMALIZER, normalizer.to_json() + "\n")
    info = {
        **{k: v for k, v in (info or {}).items() if k in ("data", "plateau_step", "observation")},
        "step": step,
        "total_steps": total,
        "finished": False,
        "data": (info or {}).get("data", opened.data_name),
        "data_fingerprint": opened.fingerprint,
        "episodes": len(episodes),
        # How the training clouds were observed ("oracle" | "cameras"; eval and run refuse the other).
        **({"observation": opened.observation} if opened.observation else {}),
        "samples_per_epoch": samples_per_epoch,
        "speed": {
            "precision": trainer.precision,
            "compile": trainer.compiled,
            "threads": threads,
            "malloc": malloc,
        },
    }
    if tc.stop_at_plateau:
        info["plateau"] = {"window": tc.plateau_window, "rel_tol": tc.plateau_rel_tol}
    if accelerator.is_main_process:
        run.write_info(info)
    stop_at = total if stop_after_steps is None else min(total, step + int(stop_after_steps))
    _loop(trainer, run, info, step, stop_at, total, progress)
    return out


@dataclass
class _Opened:
    """``_open_run``'s result."""

    out: Path
    run: TrainingRun
    info: dict | None
    episodes: list
    accelerator: Accelerator
    data_name: str
    fingerprint: str
    observation: str | None  # the store's observation mode; None for episodes handed in memory


def _open_run(cfg: TrainConfig, data_path, out_dir, resume: bool):
    """Set-up: the run folder (refusing another config or other data), the episodes and the device;
    None when the run in ``out_dir`` is already finished."""
    out = Path(out_dir)
    run = TrainingRun(out, cfg, resume=resume, may_change=HOW_FIELDS)
    info = run.info()
    if run.exists and info and info.get("finished"):
        return None
    episodes, data_name, observation = _episodes(data_path)
    if not episodes:
        raise ValueError(f"{data_name}: no episodes to train on")
    fingerprint = data_fingerprint(episodes)
    run.check_data(fingerprint, data_name)
    accelerator = Accelerator(cpu=resolve_device(cfg.train.device, "train.device") == "cpu")
    return _Opened(out, run, info, episodes, accelerator, data_name, fingerprint, observation)


def _data(cfg: TrainConfig, episodes, device, seed: int, normalizer_file: Path | None = None):
    """Data: the normaliser (read from ``normalizer_file`` when it exists: a resumed run's own; else
    fitted on the episodes) and the sampler."""
    normalizer = (
        Normalizer.from_json(normalizer_file.read_text())
        if normalizer_file is not None and normalizer_file.exists()
        else Normalizer.fit(
            episodes, rotation_step_deg=cfg.sampler.rotation_step_deg, action_frame=cfg.policy.action_frame
        )
    )
    sampler = TrainingSampler(
        episodes,
        normalizer,
        cfg.sampler,
        device=device,
        seed=seed,
        canonical=cfg.policy.canonical_rotation,
        ring_direction=cfg.policy.ring_direction,
    )
    return normalizer, sampler


class PolicyTrainer:
    """The model stage and one optimisation step, shared by ``train_policy`` and
    ``benchmarks/bench_train.py``.

    ``PolicyTrainer(cfg, sampler, total_steps, accelerator=None)`` builds the network (loading the
    pre-trained encoder when ``pretrained`` is a folder), fused AdamW, the LR schedule, the EMA and the
    seeded data / noise streams; ``step()`` samples a batch, computes the loss (under bf16 autocast
    with fp32 master weights when ``precision`` resolves to bf16), back-propagates, clips, steps the
    optimiser and the schedule, and updates the EMA every ``train.ema_every`` steps. Returns the loss.
    """

    def __init__(self, cfg: TrainConfig, sampler, total_steps: int, accelerator=None, pretrained=None):
        tc = cfg.train
        self.cfg, self.tc, self.sampler = cfg, tc, sampler
        self.accelerator = accelerator or Accelerator(cpu=True)
        device, rank = self.accelerator.device, self.accelerator.process_index
        self.device, self.rank = device, rank
        model = PolicyModel(cfg.spec()).to(device)
        if pretrained:
            load_pretrained_encoder(model.encoder, pretrained, cfg.policy.encoder)
        self.params = [p for p in model.parameters() if p.requires_grad]
        optimizer = torch.optim.AdamW(self.params, lr=tc.lr, weight_decay=tc.weight_decay, fused=True)
        self.schedule = lr_schedule(optimizer, tc.lr_scheduler, tc.warmup_steps, total_steps)
        self.ema = EMAModel(
            model.parameters(), decay=tc.ema_max_decay, use_ema_warmup=True, power=tc.ema_power, foreach=True
        )
        self.g_data = torch.Generator().manual_seed(tc.seed * 7919 + 1 + rank)
        self.g_noise = torch.Generator(device=device).manual_seed(tc.seed * 7919 + 2 + rank)
        self.precision = resolve_precision(tc.precision, device)
        self.compiled = resolve_compile(tc.compile, device)
        if self.compiled:
            # In place (Module.compile): the parameters keep their names, so checkpoints do not change.
            # The batch size is fixed for a run, so the graphs are static; the noise is drawn outside them.
            model.encoder.compile(dynamic=False)
            model.unet.compile(dynamic=False)
        self.model, self.optimizer = self.accelerator.prepare(model, optimizer)
        self.unwrapped = self.accelerator.unwrap_model(self.model)
        self.steps_done = 0

    def autocast(self):
        """bf16 autocast on the run's device, or nothing (fp32)."""
        if self.precision == "bf16":
            return torch.autocast(self.device.type, dtype=torch.bfloat16)
        return contextlib.nullcontext()

    def step(self) -> torch.Tensor:
        tc = self.tc
        self.model.train()
        batch = self.sampler.sample_batch(tc.batch_size, generator=self.g_data)
        with self.autocast():
            loss = self.model(batch, generator=self.g_noise)
        self.accelerator.backward(loss)
        if tc.grad_clip_norm is not None:
            self.accelerator.clip_grad_norm_(self.params, tc.grad_clip_norm)
        self.optimizer.step()
        self.schedule.step()
        self.optimizer.zero_grad(set_to_none=True)
        self.steps_done += 1
        if self.steps_done % tc.ema_every == 0:
            self.ema.step(self.unwrapped.parameters())
        return loss.detach()

    def weights(self) -> dict[str, dict]:
        """{model.safetensors: raw weights, ema.safetensors: EMA weights} (detached copies)."""
        raw = {k: v.detach().clone() for k, v in self.unwrapped.state_dict().items()}
        self.ema.store(self.unwrapped.parameters())
        self.ema.copy_to(self.unwrapped.parameters())
        ema_state = {k: v.detach().clone() for k, v in self.unwrapped.state_dict().items()}
        self.ema.restore(self.unwrapped.parameters())
        return {rd.MODEL: raw, rd.EMA: ema_state}

    def state(self) -> dict:
        return {
            "optimizer": self.optimizer.state_dict(),
            "lr_scheduler": self.schedule.state_dict(),
            "ema": self.ema.state_dict(),
            "rng": {
                "torch": torch.get_rng_state(),
                "data": self.g_data.get_state(),
                "noise": self.g_noise.get_state(),
            },
        }


def _restore(trainer: PolicyTrainer, run: TrainingRun) -> int:
    """A resumed run's weights, optimiser, schedule, EMA and random streams; -> the step reached."""
    weights, state = run.load_checkpoint()
    load_state_dict_checked(
        trainer.unwrapped, weights[rd.MODEL], what=f"{run.out / rd.CHECKPOINT / rd.MODEL}"
    )
    trainer.optimizer.load_state_dict(state["optimizer"])
    trainer.schedule.load_state_dict(state["lr_scheduler"])
    trainer.ema.load_state_dict(state["ema"])
    trainer.ema.to(trainer.device)
    step = int(state["step"])
    trainer.steps_done = step
    rng, seed, rank = state["rng"], trainer.tc.seed, trainer.rank
    torch.set_rng_state(rng["torch"])
    if rank == 0:
        trainer.g_data.set_state(rng["data"])
        trainer.g_noise.set_state(rng["noise"].to(trainer.g_noise.get_state().device))
    else:
        trainer.g_data.manual_seed(seed * 7919 + 1 + rank + 104729 * step)
        trainer.g_noise.manual_seed(seed * 7919 + 2 + rank + 104729 * step)
    return step


def _loop(
    trainer: PolicyTrainer, run: TrainingRun, info: dict, step: int, stop_at: int, total: int, progress
):
    """The loop: ``train_steps`` with CSV / TensorBoard rows, checkpoints, the plateau stop and a
    wall-time estimate after the first steps."""
    tc, out, accelerator = trainer.tc, run.out, trainer.accelerator
    main = accelerator.is_main_process
    logger = _Logger(out, step, enabled=main)
    plateau = {"step": info.get("plateau_step")}

    def checkpoint(at_step: int) -> None:
        accelerator.wait_for_everyone()
        if not main:
            return
        logger.row(at_step, trainer.schedule.get_last_lr()[0], time.perf_counter() - t0)
        # The log first: killed in between, it runs ahead of the checkpoint (a resume drops those rows
        # and logs them again), never behind it (rows up to the checkpoint would be lost for good).
        logger.flush()
        if tc.stop_at_plateau and plateau["step"] is None:
            plateau["step"] = plateau_step(read_loss_rows(out), tc.plateau_window, tc.plateau_rel_tol)
        stopped = plateau["step"] is not None and tc.stop_at_plateau
        run.save_checkpoint(trainer.weights(), trainer.state(), at_step, publish=(rd.MODEL, rd.EMA))
        extra = {"plateau_step": plateau["step"]} if plateau["step"] is not None else {}
        run.write_info({**info, **extra, "step": at_step, "finished": at_step >= total or stopped})

    def one_step(at_step: int) -> float:
        loss_value = float(trainer.step())
        logger.add(loss_value)
        if progress and main and at_step + 1 == step + ESTIMATE_AFTER_STEPS and stop_at > at_step + 1:
            rate = ESTIMATE_AFTER_STEPS / (time.perf_counter() - t0)
            left = _minutes((stop_at - at_step - 1) / rate)
            print(f"train {out.name}: {rate:.2f} steps/s, about {left} left", flush=True)
        if (at_step + 1) % tc.log_every == 0:
            logger.row(at_step + 1, trainer.schedule.get_last_lr()[0], time.perf_counter() - t0)
        return loss_value

    if progress and main:
        how = f"train.epochs={tc.epochs}" if tc.epochs is not None else "train.steps"
        speed = info["speed"]
        print(
            f"train {out.name}: {total} steps planned ({how}; batch {tc.batch_size} x "
            f"{accelerator.num_processes} process(es); {speed['precision']}"
            f"{', compiled' if speed['compile'] else ''}, {speed['threads']} thread(s)); "
            f"this call runs steps {step + 1}..{stop_at}"
            + (
                f"; it stops at the loss plateau ({tc.plateau_rel_tol:.0%} / {tc.plateau_window} steps)"
                if tc.stop_at_plateau
                else ""
            )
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
            stop_when=(lambda: plateau["step"] is not None) if tc.stop_at_plateau else None,
        )
    finally:
        logger.close()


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
        self.writer = tensorboard_writer(out, step)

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
