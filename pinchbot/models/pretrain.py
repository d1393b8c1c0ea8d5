"""Reconstruction pre-training of a point-cloud encoder (paper Sec. IV-A), resumable.

The encoder (DP3 PointNet or PointBERT) and a fully connected decoder are trained to reconstruct the
input cloud under the Chamfer distance. Shapes come from a SOURCE (``pinchbot.models.sources``),
brought to the policy's scale and normalisation. Every step's batch is drawn from a generator seeded
by (seed, step), so an interrupted run resumed from its checkpoint repeats the uninterrupted one.

Output folder (the shared run skeleton of ``pinchbot.utils.training``, plus the encoder):
    config.yaml             the PretrainConfig
    run.json                step, total steps, finished
    checkpoint/             model.safetensors + state.safetensors (AdamW, LR schedule), written
                            atomically every ``checkpoint_every`` steps
    log.csv                 step, train CD [mm], lr, elapsed [s], held-out CD [mm] (when evaluated)
    tb/                     the same curves for TensorBoard: train/cd_mm, train/lr, heldout/cd_mm
    encoder.safetensors     the encoder's weights, + encoder.json (its EncoderConfig): what the policy loads
    metrics.json            held-out reconstruction CD [mm] before and after training, and more

CD is reported in mm at the physical scale: normalised units * 1000 / REFERENCE_CLOUD_SCALE.
"""

from __future__ import annotations

import csv
import io
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from pinchbot.config import check, from_dict, load_config
from pinchbot.frames import REFERENCE_CLOUD_SCALE
from pinchbot.models.chamfer import chamfer_distance_batched
from pinchbot.models.decoder import Autoencoder, ReconstructionDecoder
from pinchbot.models.encoders import EncoderConfig, build_encoder, count_parameters, save_encoder
from pinchbot.models.sources import fixed_eval_set, open_source, parse_source, sample_batch
from pinchbot.utils.device import resolve_device
from pinchbot.utils.io import atomic_write_json, atomic_write_text, read_json
from pinchbot.utils.tensorboard import tensorboard_writer
from pinchbot.utils.training import CONFIG, LOG_CSV, TrainingRun, load_checkpoint, lr_schedule, train_steps

MM_PER_UNIT = 1000.0 / REFERENCE_CLOUD_SCALE
# Fields that may change between a run and its resumption (they do not change what is learned).
RESUMABLE_CHANGES = ("checkpoint_every", "log_every", "eval_every", "device")
MODEL = "model.safetensors"  # the autoencoder's weights inside checkpoint/
METRICS = "metrics.json"
LOG_FIELDS = ("step", "train_cd_mm", "lr", "elapsed_s", "eval_cd_mm")


@dataclass
class PretrainConfig:
    """Reconstruction pre-training.

    encoder: the EncoderConfig to pre-train.
    data: training SOURCE ("builtin[:seed=S,n=N,clay=F]", a ShapeNet55 folder, or a mesh folder).
    eval_data: held-out SOURCE; None = the test split of a ShapeNet55 ``data``, else a built-in corpus
        of another seed (``builtin:seed=<seed + 1000>``).
    steps, batch_size, lr, weight_decay, warmup_steps: AdamW with linear warm-up then cosine decay to 0
        (the shared ``lr_schedule("warmup_cosine")``).
    n_points: points per input cloud; decoder_points / decoder_hidden: the decoder's output and width.
    loss: "chamfer" (Euclidean, as the metric) or "chamfer_squared".
    grad_clip: gradient-norm clip (0 = off).
    eval_shapes: size of the held-out set; eval_every: also evaluate every this many steps (0 = only at
        the start and the end). checkpoint_every / log_every: in steps.
    size_min_m, size_max_m: physical size range [m] shapes are scaled to (largest extent).
    seed: initialisation and data seed. device: "cpu", "cuda" or "auto".
    """

    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    data: str = "builtin"
    eval_data: str | None = None
    steps: int = 2000
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 100
    n_points: int = 2048
    decoder_points: int = 1024
    decoder_hidden: int = 1024
    loss: str = "chamfer"
    grad_clip: float = 1.0
    eval_shapes: int = 64
    eval_every: int = 0
    checkpoint_every: int = 200
    log_every: int = 10
    size_min_m: float = 0.05
    size_max_m: float = 0.13
    seed: int = 0
    device: str = "auto"

    def __post_init__(self):
        if isinstance(self.encoder, dict):
            self.encoder = from_dict(EncoderConfig, self.encoder, "encoder.")
        for name in (
            "steps",
            "batch_size",
            "n_points",
            "decoder_points",
            "decoder_hidden",
            "eval_shapes",
            "checkpoint_every",
            "log_every",
        ):
            value = getattr(self, name)
            check(
                isinstance(value, int) and value > 0,
                f"pretrain.{name} must be a positive integer, got {value!r}",
            )
        check(self.warmup_steps >= 0, f"pretrain.warmup_steps must be >= 0, got {self.warmup_steps}")
        check(self.eval_every >= 0, f"pretrain.eval_every must be >= 0, got {self.eval_every}")
        check(self.lr > 0, f"pretrain.lr must be positive, got {self.lr}")
        check(self.weight_decay >= 0, f"pretrain.weight_decay must be >= 0, got {self.weight_decay}")
        check(self.grad_clip >= 0, f"pretrain.grad_clip must be >= 0 (0 = off), got {self.grad_clip}")
        check(
            self.loss in ("chamfer", "chamfer_squared"),
            f"pretrain.loss must be 'chamfer' or 'chamfer_squared', got {self.loss!r}",
        )
        check(
            0 < self.size_min_m <= self.size_max_m,
            f"pretrain.size_min_m/size_max_m need 0 < min <= max, got {self.size_min_m}, {self.size_max_m}",
        )
        check(
            self.device in ("auto", "cpu", "cuda"),
            f"pretrain.device must be auto, cpu or cuda, got {self.device!r}",
        )
        if self.encoder.name == "pointbert":
            need = max(self.encoder.num_group, self.encoder.group_size)
            check(
                self.n_points >= need,
                f"pretrain.n_points ({self.n_points}) must be >= {need} for this PointBERT",
            )

    def resolved_eval_data(self) -> str:
        if self.eval_data is not None:
            return self.eval_data
        target, opts = parse_source(self.data)
        if target == "builtin":
            seed = int(opts.get("seed", 0)) + 1000
            return f"builtin:seed={seed},n={self.eval_shapes},clay={opts.get('clay', 0.25)}"
        return self.data  # a ShapeNet55 folder's test split, or the same mesh folder


def build_autoencoder(cfg: PretrainConfig) -> Autoencoder:
    encoder = build_encoder(cfg.encoder)
    return Autoencoder(
        encoder, ReconstructionDecoder(encoder.out_dim, cfg.decoder_points, cfg.decoder_hidden)
    )


@torch.no_grad()
def evaluate_reconstruction(model: Autoencoder, clouds: torch.Tensor, chunk: int = 16) -> dict:
    """Held-out CD [mm] of reconstructions against their inputs (normalised clouds (S, N, 3)).

    ``cd_mm``: mean over shapes. ``cd_mm_shuffled``: each shape against the reconstruction of another
    shape (a roll by one); when the embedding carries the shape, ``cd_mm`` is well below it.
    """
    was_training = model.training
    model.eval()
    recon = torch.cat([model(clouds[i : i + chunk]) for i in range(0, len(clouds), chunk)])
    model.train(was_training)
    cd = torch.cat(
        [
            chamfer_distance_batched(recon[i : i + chunk], clouds[i : i + chunk])
            for i in range(0, len(clouds), chunk)
        ]
    )
    rolled = recon.roll(1, dims=0)
    cd_shuffled = torch.cat(
        [
            chamfer_distance_batched(rolled[i : i + chunk], clouds[i : i + chunk])
            for i in range(0, len(clouds), chunk)
        ]
    )
    return {
        "cd_mm": float(cd.mean()) * MM_PER_UNIT,
        "cd_mm_shuffled": float(cd_shuffled.mean()) * MM_PER_UNIT,
    }


def _write_log(out: Path, rows: list[dict]) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=LOG_FIELDS)
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(out / LOG_CSV, buf.getvalue())


def _read_log(out: Path, up_to_step: int) -> list[dict]:
    if not (out / LOG_CSV).exists():
        return []
    with open(out / LOG_CSV, newline="") as f:
        return [r for r in csv.DictReader(f) if int(r["step"]) <= up_to_step]


@dataclass
class _Pretraining:
    """One pre-training run as its stages build it (``pretrain``: set-up, data, model, loop, finish)."""

    cfg: PretrainConfig
    run: TrainingRun
    device: torch.device
    train_source: object = None
    eval_source: object = None
    eval_clouds: torch.Tensor | None = None
    model: Autoencoder | None = None
    optimiser: torch.optim.Optimizer | None = None
    schedule: object = None
    start: int = 0  # the step training starts from (a resumed run's checkpoint)
    before: dict = field(default_factory=dict)  # held-out CD of the untrained autoencoder
    train_seconds: float = 0.0  # training time before this session (a resumed run's)
    rows: list = field(default_factory=list)  # log.csv
    tb: object = None  # the TensorBoard writer (None without tensorboard)

    @property
    def out(self) -> Path:
        return self.run.out

    def write_info(self, step: int, finished: bool = False) -> None:
        cfg = self.cfg
        self.run.write_info({"step": step, "total_steps": cfg.steps, "finished": finished, "data": cfg.data})

    def log(self, row: dict) -> None:
        """A log.csv row; its numbers also to TensorBoard (train/cd_mm, train/lr, heldout/cd_mm)."""
        self.rows.append(row)
        if self.tb is None:
            return
        for key, tag in (("train_cd_mm", "train/cd_mm"), ("lr", "train/lr"), ("eval_cd_mm", "heldout/cd_mm")):
            if row.get(key, "") != "":
                self.tb.add_scalar(tag, float(row[key]), row["step"])


def pretrain(
    cfg: PretrainConfig,
    out_dir: str | Path,
    resume: bool = True,
    progress: bool = True,
    stop_at: int | None = None,
) -> dict:
    """Pre-train ``cfg.encoder`` by reconstruction; write the output folder; return the metrics dict.

    resume=True continues from the run's checkpoint (the config must match, except
    ``RESUMABLE_CHANGES``) and returns an already finished run's metrics without training; resume=False
    refuses a folder that already holds a run. ``stop_at``: stop after this step as if interrupted
    (checkpoint written, no metrics). The run folder is the shared skeleton's
    (``pinchbot.utils.training``): a non-finite loss stops with an error naming the step, Ctrl-C
    checkpoints the step reached. The curves also go to TensorBoard (``tb/``).
    """
    job = _set_up(cfg, Path(out_dir), resume)
    if isinstance(job, dict):  # finished before
        return job
    try:
        _data(job)
        _model(job)
        end = cfg.steps if stop_at is None else min(cfg.steps, stop_at)
        session_seconds = _loop(job, end, progress)
        if end < cfg.steps:
            return {"finished": False, "step": end}
        return _finish(job, session_seconds)
    finally:
        if job.tb is not None:
            job.tb.close()


def _set_up(cfg: PretrainConfig, out: Path, resume: bool) -> _Pretraining | dict:
    """The run folder (a finished run's metrics instead, when there is nothing left to do), the device."""
    run = TrainingRun(out, cfg, resume=resume, may_change=RESUMABLE_CHANGES)
    if run.exists and (out / METRICS).exists():
        metrics = read_json(out / METRICS)
        if metrics.get("finished") and metrics.get("steps") == cfg.steps:
            return metrics
    run.write_config()
    return _Pretraining(cfg, run, resolve_device(cfg.device, "pretrain.device"))


def _data(job: _Pretraining) -> None:
    """The training source and the fixed held-out set (normalised clouds on the device)."""
    cfg = job.cfg
    job.train_source = open_source(cfg.data, split="train")
    job.eval_source = open_source(cfg.resolved_eval_data(), split="test")
    clouds = fixed_eval_set(
        job.eval_source,
        cfg.eval_shapes,
        cfg.n_points,
        seed=cfg.seed + 12345,
        size_range_m=(cfg.size_min_m, cfg.size_max_m),
    )
    job.eval_clouds = torch.from_numpy(clouds).to(job.device)


def _model(job: _Pretraining) -> None:
    """The seeded autoencoder, AdamW and its schedule; restored from the checkpoint when resuming,
    else evaluated untrained (the "before" of the metrics); the log and TensorBoard opened."""
    cfg = job.cfg
    torch.manual_seed(cfg.seed)
    job.model = build_autoencoder(cfg).to(job.device)
    job.optimiser = torch.optim.AdamW(job.model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    job.schedule = lr_schedule(job.optimiser, "warmup_cosine", cfg.warmup_steps, cfg.steps)
    if job.run.resuming:
        weights, state = job.run.load_checkpoint()
        job.model.load_state_dict(weights[MODEL], strict=True)
        job.optimiser.load_state_dict(state["optimizer"])
        job.schedule.load_state_dict(state["lr_scheduler"])
        job.start, job.before, job.train_seconds = state["step"], state["before"], state["train_seconds"]
        job.rows = _read_log(job.out, job.start)
        job.tb = tensorboard_writer(job.out, job.start)
    else:
        job.before = evaluate_reconstruction(job.model, job.eval_clouds)
        job.tb = tensorboard_writer(job.out)
        job.log(
            {
                "step": 0,
                "train_cd_mm": "",
                "lr": "",
                "elapsed_s": 0.0,
                "eval_cd_mm": round(job.before["cd_mm"], 4),
            }
        )
    job.write_info(job.start)


def _loop(job: _Pretraining, end: int, progress: bool) -> float:
    """Steps ``start+1 .. end`` on the shared loop (``train_steps``); -> this session's seconds.

    Every step's batch comes from a generator seeded by (seed, step) and torch is re-seeded per step,
    so a resumed run repeats the uninterrupted one."""
    cfg, model = job.cfg, job.model
    size_range = (cfg.size_min_m, cfg.size_max_m)
    model.train()
    t0 = time.perf_counter() - job.train_seconds
    session_t0 = time.perf_counter()

    def one_step(step: int) -> float:
        rng = np.random.default_rng([cfg.seed, step])
        torch.manual_seed(cfg.seed * 1_000_003 + step)
        batch = torch.from_numpy(
            sample_batch(job.train_source, cfg.batch_size, cfg.n_points, rng, size_range)
        ).to(job.device)
        lr = job.schedule.get_last_lr()[0]
        loss = chamfer_distance_batched(model(batch), batch, squared=cfg.loss == "chamfer_squared").mean()
        job.optimiser.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        job.optimiser.step()
        job.schedule.step()
        done = step + 1
        eval_cd = ""
        if cfg.eval_every and done % cfg.eval_every == 0 and done < cfg.steps:
            eval_cd = round(evaluate_reconstruction(model, job.eval_clouds)["cd_mm"], 4)
        loss_value = float(loss.detach())
        if done % cfg.log_every == 0 or eval_cd != "" or done == end:
            train_cd = loss_value * (MM_PER_UNIT if cfg.loss == "chamfer" else MM_PER_UNIT**2)
            job.log(
                {
                    "step": done,
                    "train_cd_mm": round(train_cd, 4),
                    "lr": f"{lr:.3g}",
                    "elapsed_s": round(time.perf_counter() - t0, 2),
                    "eval_cd_mm": eval_cd,
                }
            )
        return loss_value

    def checkpoint(step: int) -> None:
        job.train_seconds = time.perf_counter() - t0
        state = {
            "optimizer": job.optimiser.state_dict(),
            "lr_scheduler": job.schedule.state_dict(),
            "before": job.before,
            "train_seconds": job.train_seconds,
        }
        _write_log(
            job.out, job.rows
        )  # before the checkpoint: a kill in between leaves it ahead (dropped on resume)
        if job.tb is not None:
            job.tb.flush()
        job.run.save_checkpoint({MODEL: model.state_dict()}, state, step)
        job.write_info(step)

    train_steps(
        one_step,
        checkpoint,
        start=job.start,
        stop=end,
        total=cfg.steps,
        checkpoint_every=cfg.checkpoint_every,
        desc=f"pretrain {cfg.encoder.name}-{cfg.encoder.preset}",
        progress=progress,
    )
    return time.perf_counter() - session_t0


def _finish(job: _Pretraining, session_seconds: float) -> dict:
    """The held-out CD after training, the log's last row, the encoder files and metrics.json."""
    cfg, model = job.cfg, job.model
    after = evaluate_reconstruction(model, job.eval_clouds)
    job.log(
        {
            "step": cfg.steps,
            "train_cd_mm": "",
            "lr": "",
            "elapsed_s": round(job.train_seconds, 2),
            "eval_cd_mm": round(after["cd_mm"], 4),
        }
    )
    _write_log(job.out, job.rows)
    save_encoder(model.encoder, cfg.encoder, job.out, {"pretrain_steps": cfg.steps, "data": cfg.data})
    trained_steps = cfg.steps - job.start
    metrics = {
        "finished": True,
        "encoder": cfg.encoder.name,
        "preset": cfg.encoder.preset,
        "encoder_parameters": count_parameters(model.encoder),
        "steps": cfg.steps,
        "data": job.train_source.describe,
        "eval_data": job.eval_source.describe,
        "eval_shapes": int(len(job.eval_clouds)),
        "n_points": cfg.n_points,
        "cd_mm_before": job.before["cd_mm"],
        "cd_mm_after": after["cd_mm"],
        "cd_mm_shuffled_after": after["cd_mm_shuffled"],
        "train_seconds": job.train_seconds,
        "steps_per_second": trained_steps / session_seconds if trained_steps else None,
        "device": str(job.device),
    }
    atomic_write_json(job.out / METRICS, metrics)
    job.write_info(cfg.steps, finished=True)
    return metrics


def evaluate_pretrained(out_dir: str | Path, source: str, n_shapes: int | None = None) -> dict:
    """Held-out CD [mm] on another SOURCE of a finished run in ``out_dir``, against its untrained start.

    Rebuilds the autoencoder from ``pretrain.json``; "before" is the same seeded initialisation the
    run started from. Uses the source's test split (ShapeNet55) or all of it (builtin, meshes).
    """
    out = Path(out_dir)
    cfg = load_config(PretrainConfig, out / CONFIG)
    device = resolve_device(cfg.device, "pretrain.device")
    clouds = fixed_eval_set(
        open_source(source, split="test"),
        n_shapes or cfg.eval_shapes,
        cfg.n_points,
        seed=cfg.seed + 12345,
        size_range_m=(cfg.size_min_m, cfg.size_max_m),
    )
    clouds = torch.from_numpy(clouds).to(device)
    torch.manual_seed(cfg.seed)
    model = build_autoencoder(cfg).to(device)
    before = evaluate_reconstruction(model, clouds)
    weights, _ = load_checkpoint(out)
    model.load_state_dict(weights[MODEL], strict=True)
    after = evaluate_reconstruction(model, clouds)
    return {
        "source": source,
        "eval_shapes": len(clouds),
        "cd_mm_before": before["cd_mm"],
        "cd_mm_after": after["cd_mm"],
        "cd_mm_shuffled_after": after["cd_mm_shuffled"],
    }
