"""One training-run skeleton for every trainer (policy, encoder pre-training, steering).

A run folder holds, whatever the trainer::

    RUN_DIR/
      config.yaml      the resolved config (every preset value filled in); checked on resume
      run.json         {"format": "pinchbot-run", "step", "total_steps", "finished", ...provenance}
      log.csv          the trainer's curve (written before each checkpoint; a resume drops rows past it)
      checkpoint/      what a resume needs, replaced atomically as a whole:
        <weights>.safetensors ...   the trainer's weight files
        state.safetensors           optimiser, LR schedule, EMA, RNG states (``save_state``)

:class:`TrainingRun` owns that layout: creating or re-opening a run (refusing another config, or
another data fingerprint, by naming what differs), removing temporary files a killed process left,
writing checkpoints atomically and reading them back. :func:`train_steps` is the loop every trainer
shares: progress bar, periodic checkpoints, a checkpoint on Ctrl-C / SIGTERM at the step reached, and
a clear error (naming the step) when the loss stops being finite. :func:`lr_schedule` is the one LR
schedule builder (diffusers' schedules), :func:`pinchbot.utils.device.resolve_device` the one device
choice, :func:`plateau_step` the one plateau rule (where a loss log stops moving) and
:func:`training_status` where a run stopped and whether it got there. Each trainer keeps only its loss
and its data.
"""

from __future__ import annotations

import contextlib
import csv
import math
import os
import shutil
import signal
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pinchbot.config import ConfigError, load_config, save_config, to_dict
from pinchbot.utils.checkpoint import load_state, load_weights, save_state, save_weights
from pinchbot.utils.io import atomic_directory, atomic_write_json, read_json
from pinchbot.utils.lock import FolderLock

CONFIG = "config.yaml"
RUN_INFO = "run.json"
LOG_CSV = "log.csv"
CHECKPOINT = "checkpoint"
STATE = "state.safetensors"
LR_SCHEDULES = ("cosine", "linear", "constant", "constant_with_warmup", "warmup_cosine")
RUN_FORMAT = "pinchbot-run"  # run.json's marker: this package wrote the folder


def flat_dict(d: dict, prefix: str = "") -> dict:
    """{"a": {"b": 1}} -> {"a.b": 1}."""
    out = {}
    for k, v in d.items():
        out.update(flat_dict(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
    return out


class TrainingRun:
    """The run folder of one training job.

    ``TrainingRun(out, cfg, resume=True, may_change=("train.device",))``: a new folder gets
    ``config.yaml``; an existing one must hold the same config (fields in ``may_change`` excepted)
    and is an error without ``resume``. ``resuming`` says whether a checkpoint is there to continue from.
    """

    def __init__(self, out: str | Path, cfg, resume: bool = True, may_change: tuple = ()):
        self.out = Path(out)
        self.cfg = cfg
        # One trainer per folder: held while this object lives (the trainer's call), or until close().
        # The ranks of one distributed job (``accelerate launch``: RANK > 0) write under rank 0's lock.
        self.lock = FolderLock(self.out, "the run")
        if int(os.environ.get("RANK", "0") or 0) == 0:
            self.lock.acquire()
        self.exists = (self.out / CONFIG).exists()
        if self.exists:
            if not resume:
                raise ValueError(f"{self.out} already holds a training run; resume it or choose a new --out")
            saved = load_config(type(cfg), self.out / CONFIG)
            a, b = flat_dict(to_dict(saved)), flat_dict(to_dict(cfg))
            diff = [k for k in sorted(set(a) | set(b)) if k not in may_change and a.get(k) != b.get(k)]
            if diff:
                shown = ", ".join(f"{k}: {a.get(k)!r} -> {b.get(k)!r}" for k in diff[:6])
                raise ConfigError(
                    f"{self.out} holds a run with a different config ({shown}); resume it with the same "
                    "config or train into a new --out"
                )
        self.out.mkdir(parents=True, exist_ok=True)
        self.remove_leftovers()
        self.resuming = (self.out / CHECKPOINT / STATE).exists()

    def close(self) -> None:
        """Release the folder's lock (also done when the object is deleted or the process ends)."""
        self.lock.release()

    # ------------------------------------------------------------------ folder
    def remove_leftovers(self) -> None:
        """Remove the temporary files and folders (``.NAME.*.tmp``, ``.NAME.old``) a killed process left."""
        for p in list(self.out.glob(".*.tmp")) + list(self.out.glob(".*.old")):
            if p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)

    def write_config(self) -> None:
        save_config(self.cfg, self.out / CONFIG)

    def info(self) -> dict | None:
        return read_run_info(self.out)

    def write_info(self, info: dict) -> None:
        atomic_write_json(self.out / RUN_INFO, {"format": RUN_FORMAT, **info})

    def check_data(self, fingerprint: str, name: str) -> None:
        """Refuse to resume on other data than the run started with (by content, not by path)."""
        info = self.info() or {}
        saved = info.get("data_fingerprint")
        if self.exists and saved is not None and saved != fingerprint:
            raise ValueError(
                f"{self.out} was trained on other data ({info.get('data')}, fingerprint {saved[:12]}); "
                f"{name} (fingerprint {fingerprint[:12]}) differs: train into a new --out, or resume with "
                "the original data"
            )

    # ------------------------------------------------------------------ checkpoints
    def save_checkpoint(self, weights: dict[str, dict], state: dict, step: int, publish: tuple = ()) -> None:
        """Write ``checkpoint/`` atomically (all of it or none): each ``weights[name]`` as
        ``name`` (a .safetensors file name) and ``state`` as ``state.safetensors``; then copy the
        weight files named in ``publish`` to the top of the run folder (what users load)."""
        with atomic_directory(self.out / CHECKPOINT) as tmp:
            for name, tensors in weights.items():
                save_weights(tmp / name, tensors, {"step": step})
            save_state(tmp / STATE, state, {"step": step})
        for name in publish:
            save_weights(self.out / name, weights[name], {"step": step})

    def load_checkpoint(self) -> tuple[dict[str, dict], dict]:
        return load_checkpoint(self.out)


def load_checkpoint(run_dir: str | Path) -> tuple[dict[str, dict], dict]:
    """-> ({weight file name: tensors}, state) of ``RUN_DIR/checkpoint``; ValueError for anything but
    safetensors (a pickled file is refused, never unpickled)."""
    ckpt = Path(run_dir) / CHECKPOINT
    if not (ckpt / STATE).exists():
        raise FileNotFoundError(f"{ckpt}: no checkpoint to resume from (missing {STATE})")
    state, meta = load_state(ckpt / STATE)
    weights = {p.name: load_weights(p)[0] for p in sorted(ckpt.glob("*.safetensors")) if p.name != STATE}
    return weights, {**state, "step": int(meta["step"])}


def read_run_info(run_dir: str | Path) -> dict | None:
    """``run.json`` of a run folder, or None when there is none yet."""
    path = Path(run_dir) / RUN_INFO
    return read_json(path) if path.exists() else None


def read_loss_curve(run_dir: str | Path) -> tuple[list[int], list[float]]:
    """(steps, loss) of a run's ``log.csv``; two empty lists when it has none yet."""
    path = Path(run_dir) / LOG_CSV
    if not path.exists():
        return [], []
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r.get("loss") not in (None, "")]
    return [int(r["step"]) for r in rows], [float(r["loss"]) for r in rows]


def loss_plateau(steps: list[int], loss: list[float], window: int) -> tuple[float, float] | None:
    """(mean loss over the last ``window`` steps, its relative change from the ``window`` steps before):
    how much the curve still falls at the end (e.g. -0.03: 3 % lower). None for a shorter curve."""
    if not steps or steps[-1] < 2 * window:
        return None
    end = steps[-1]
    last = [v for s, v in zip(steps, loss) if s > end - window]
    before = [v for s, v in zip(steps, loss) if end - 2 * window < s <= end - window]
    mean_last, mean_before = sum(last) / len(last), sum(before) / len(before)
    return mean_last, mean_last / mean_before - 1.0


# The plateau rule of the policy trainer and of the tables: the loss has stopped moving when the mean of
# the last 1000 steps is within 2 % of the 1000 before.
PLATEAU_WINDOW_STEPS = 1000
PLATEAU_REL_TOL = 0.02


def plateau_step(rows, window: int = PLATEAU_WINDOW_STEPS, rel_tol: float = PLATEAU_REL_TOL) -> int | None:
    """The first logged step ``s`` (>= 2 * window) at which the loss has reached its plateau, or None.

    The rule: the mean loss over steps (s - window, s] lies within ``rel_tol`` of the mean over
    (s - 2 window, s - window], i.e. ``|last - before| <= rel_tol * |before|`` (the boundary counts as
    reached; a rise beyond ``rel_tol`` does not).

    rows: (step, loss) pairs as ``log.csv`` holds them (``_Logger`` of the policy trainer): steps
    strictly increasing, each loss the mean over the steps since the previous row (the first row's
    since step 0). A window mean weights each row by the steps of it that fall inside the window, so a
    checkpoint row written between two regular rows counts for its few steps only.
    window: in training steps; rel_tol: a fraction (0.02 = 2 %).
    """
    if isinstance(window, bool) or not isinstance(window, int) or window < 1:
        raise ValueError(f"plateau window must be a positive number of steps, got {window!r}")
    if not (isinstance(rel_tol, (int, float)) and math.isfinite(rel_tol) and rel_tol >= 0):
        raise ValueError(f"plateau rel_tol must be a finite fraction >= 0, got {rel_tol!r}")
    pairs = [(int(s), float(v)) for s, v in rows]
    if not pairs:
        return None
    steps = np.array([s for s, _ in pairs], dtype=np.int64)
    loss = np.array([v for _, v in pairs], dtype=np.float64)
    if steps[0] < 1 or np.any(np.diff(steps) <= 0):
        raise ValueError("loss log rows must have positive, strictly increasing steps")
    # The integral of the piecewise-constant loss from step 0: linear between row boundaries.
    bounds = np.concatenate([[0], steps]).astype(np.float64)
    integral = np.concatenate([[0.0], np.cumsum(loss * np.diff(bounds))])
    cand = steps[steps >= 2 * window].astype(np.float64)
    if cand.size == 0:
        return None
    at = np.interp
    last = (at(cand, bounds, integral) - at(cand - window, bounds, integral)) / window
    before = (at(cand - window, bounds, integral) - at(cand - 2 * window, bounds, integral)) / window
    hit = np.flatnonzero(np.abs(last - before) <= rel_tol * np.abs(before))
    return int(cand[hit[0]]) if hit.size else None


@dataclass(frozen=True)
class TrainingStatus:
    """Where a run's training ended and whether its loss reached the plateau (:func:`plateau_step`).

    step: the step the run stopped at (run.json); total_steps: its planned steps; finished: run.json's
    flag; plateau: the first plateau step up to ``step`` or None; change: the relative change of the
    last window's mean loss from the window before at ``step`` (:func:`loss_plateau`; -0.05: 5 %
    lower), None for a log shorter than two windows; window / rel_tol: the rule's parameters.
    """

    step: int
    total_steps: int | None
    finished: bool
    plateau: int | None
    change: float | None
    window: int = PLATEAU_WINDOW_STEPS
    rel_tol: float = PLATEAU_REL_TOL

    @property
    def reached(self) -> bool:
        return self.plateau is not None

    def text(self) -> str:
        """``4200 (plateau at 4200)``, ``6000 (no plateau: -4.8 % / 1000)``; `` unfinished`` appended
        for a run still training."""
        if self.reached:
            out = f"{self.step} (plateau at {self.plateau})"
        elif self.change is not None:
            out = f"{self.step} (no plateau: {100 * self.change:+.1f} % / {self.window})"
        else:
            out = f"{self.step} (no plateau)"
        return out if self.finished else out + " unfinished"


def training_status(
    run_dir: str | Path, window: int = PLATEAU_WINDOW_STEPS, rel_tol: float = PLATEAU_REL_TOL
) -> TrainingStatus | None:
    """The :class:`TrainingStatus` of a run folder from its ``run.json`` and ``log.csv``; None when
    the folder holds no run yet. A ``"plateau": {"window": W, "rel_tol": T}`` entry in run.json (the
    rule the trainer stopped by) overrides ``window`` / ``rel_tol``."""
    info = read_run_info(run_dir)
    if info is None:
        return None
    rule = info.get("plateau") if isinstance(info.get("plateau"), dict) else {}
    window = int(rule.get("window", window))
    rel_tol = float(rule.get("rel_tol", rel_tol))
    steps, loss = read_loss_curve(run_dir)
    step = int(info.get("step", steps[-1] if steps else 0))
    kept = [(s, v) for s, v in zip(steps, loss) if s <= step]
    end = loss_plateau([s for s, _ in kept], [v for _, v in kept], window)
    return TrainingStatus(
        step=step,
        total_steps=info.get("total_steps"),
        finished=bool(info.get("finished")),
        plateau=plateau_step(kept, window, rel_tol),
        change=None if end is None else end[1],
        window=window,
        rel_tol=rel_tol,
    )


def lr_schedule(optimizer, name: str, warmup_steps: int, total_steps: int):
    """The LR schedule of every trainer (a torch ``LambdaLR``; step it after each optimiser step).

    diffusers' schedules (``get_scheduler``: linear warm-up from 0, then ``name``), and
    ``warmup_cosine``: the warm-up's first step already trains at lr / warmup_steps and its last at lr,
    then cosine decay to 0 at ``total_steps`` (pre-training's schedule).
    """
    from diffusers.optimization import get_scheduler
    from torch.optim.lr_scheduler import LambdaLR

    if name not in LR_SCHEDULES:
        raise ConfigError(f"lr schedule must be one of {LR_SCHEDULES}, got {name!r}")
    if name == "warmup_cosine":

        def factor(step: int) -> float:
            if step < warmup_steps:
                return (step + 1) / warmup_steps
            t = (step - warmup_steps) / max(1, total_steps - warmup_steps)
            return 0.5 * (1.0 + math.cos(math.pi * min(1.0, t)))

        return LambdaLR(optimizer, factor)
    return get_scheduler(name, optimizer, num_warmup_steps=warmup_steps, num_training_steps=total_steps)


class _StopRequest:
    """Turns SIGINT / SIGTERM into a flag the loop reads after each step (main thread only)."""

    def __init__(self):
        self.signal: int | None = None
        self._old: dict = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.signal is not None:  # a second Ctrl-C: stop at once
            raise KeyboardInterrupt
        self.signal = signum

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        return False


def train_steps(
    step_fn,
    checkpoint_fn,
    start: int,
    stop: int,
    total: int,
    checkpoint_every: int,
    desc: str,
    progress: bool = True,
    stop_when=None,
) -> int:
    """Run ``loss = step_fn(step)`` for steps ``start+1 .. stop`` (``step`` counts finished steps),
    calling ``checkpoint_fn(step)`` every ``checkpoint_every`` steps and at ``stop``. ``stop_when``: a
    callable asked after each checkpoint; True ends the loop there (e.g. the loss reached its plateau).

    A non-finite loss raises ValueError naming the step (the last checkpoint is kept; nothing after it is
    written). Ctrl-C or SIGTERM finishes the current step, checkpoints it and raises KeyboardInterrupt.
    Returns the step reached.
    """
    from tqdm.auto import tqdm

    step = start
    bar = tqdm(total=total, initial=start, desc=desc, disable=not progress, dynamic_ncols=True)
    with _StopRequest() as stop_request, contextlib.closing(bar):
        while step < stop:
            loss = float(step_fn(step))
            if not math.isfinite(loss):
                raise ValueError(
                    f"{desc}: training diverged: the loss is {loss} at step {step + 1}; the run is kept at "
                    "its last checkpoint (lower the learning rate, or check the data)"
                )
            step += 1
            bar.update(1)
            bar.set_postfix(loss=f"{loss:.4f}", refresh=False)
            if step % checkpoint_every == 0 or step == stop:
                checkpoint_fn(step)
                if stop_when is not None and stop_when():
                    break
            if stop_request.signal is not None:
                if step % checkpoint_every and step != stop:
                    checkpoint_fn(step)
                raise KeyboardInterrupt(f"{desc}: interrupted; checkpoint written at step {step}")
    return step
