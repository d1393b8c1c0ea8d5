"""The layout of a training run directory, and its atomic checkpoints.

::

    RUN_DIR/
      config.yaml          the resolved TrainConfig (every preset value filled in)
      normalizer.json      the action / cloud normalisation statistics
      model.safetensors    raw weights at the last checkpoint       (meta: step)
      ema.safetensors      EMA weights at the last checkpoint (used for inference)
      run.json             {"step", "total_steps", "finished", "data"}
      log.csv, tb/         training curves (CSV and TensorBoard)
      checkpoint/          what --resume needs, replaced atomically as a whole:
        model.safetensors, ema.safetensors, state.pt (optimiser, LR schedule, EMA, RNG states)

Weights are safetensors only (``pinchbot.utils.checkpoint``). ``state.pt`` holds tensors and plain
numbers written by ``torch.save`` and is read with ``torch.load(weights_only=True)``, which refuses any
pickled code; a refused or corrupt file raises ValueError naming it.
"""

from __future__ import annotations

import json
from pathlib import Path

from pinchbot.utils.checkpoint import load_weights, save_weights
from pinchbot.utils.io import atomic_directory, atomic_write_bytes, atomic_write_json

CONFIG = "config.yaml"
NORMALIZER = "normalizer.json"
MODEL = "model.safetensors"
EMA = "ema.safetensors"
RUN_INFO = "run.json"
LOG_CSV = "log.csv"
TENSORBOARD = "tb"
CHECKPOINT = "checkpoint"
STATE = "state.pt"


def read_run_info(run_dir: str | Path) -> dict | None:
    path = Path(run_dir) / RUN_INFO
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from e


def write_run_info(run_dir: str | Path, info: dict) -> None:

    atomic_write_json(Path(run_dir) / RUN_INFO, info)


def save_checkpoint(run_dir: str | Path, raw: dict, ema: dict, state: dict, step: int) -> None:
    """Write ``checkpoint/`` atomically (all of it or none), then the top-level weight files."""
    import io

    import torch

    run_dir = Path(run_dir)
    buf = io.BytesIO()
    torch.save(state, buf)
    with atomic_directory(run_dir / CHECKPOINT) as tmp:
        save_weights(tmp / MODEL, raw, {"step": step, "weights": "raw"})
        save_weights(tmp / EMA, ema, {"step": step, "weights": "ema"})
        atomic_write_bytes(tmp / STATE, buf.getvalue())
    save_weights(run_dir / MODEL, raw, {"step": step, "weights": "raw"})
    save_weights(run_dir / EMA, ema, {"step": step, "weights": "ema"})


def load_checkpoint(run_dir: str | Path) -> tuple[dict, dict, dict]:
    """-> (raw weights, EMA weights, state dict) of ``RUN_DIR/checkpoint``; ValueError for pickled code."""
    import pickle

    import torch

    ckpt = Path(run_dir) / CHECKPOINT
    if not (ckpt / STATE).exists():
        raise FileNotFoundError(f"{ckpt}: no checkpoint to resume from (missing {STATE})")
    raw, _ = load_weights(ckpt / MODEL)
    ema, _ = load_weights(ckpt / EMA)
    try:
        state = torch.load(ckpt / STATE, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, AttributeError) as e:
        raise ValueError(
            f"{ckpt / STATE}: refused: not a plain tensor/number file (it may hold pickled code) ({e})"
        ) from e
    if not isinstance(state, dict) or "step" not in state:
        raise ValueError(f"{ckpt / STATE}: not a PinchBot training state (no 'step')")
    return raw, ema, state
