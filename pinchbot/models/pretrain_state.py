"""Resumable state of a pre-training run: the checkpoint (model + AdamW state) and the CSV log.

``checkpoint.safetensors`` holds ``model.<name>`` tensors, ``optim.<param index>.<state key>`` tensors
and, in its metadata, the step, the optimiser's param groups and any extra JSON-able ``state``.
``log.csv`` is rewritten atomically with every checkpoint, so it never runs ahead of it.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import torch

from pinchbot.utils.checkpoint import load_weights, save_weights
from pinchbot.utils.io import atomic_write_text

LOG_FIELDS = ("step", "train_cd_mm", "lr", "elapsed_s", "eval_cd_mm")


def save_checkpoint(out: Path, model, optimiser, step: int, state: dict, rows: list[dict]) -> None:
    tensors = {f"model.{k}": v for k, v in model.state_dict().items()}
    opt = optimiser.state_dict()
    for idx, st in opt["state"].items():
        for key, value in st.items():
            tensors[f"optim.{idx}.{key}"] = value if torch.is_tensor(value) else torch.tensor(value)
    save_weights(
        out / "checkpoint.safetensors", tensors, {"step": step, "param_groups": opt["param_groups"], **state}
    )
    write_log(out, rows)


def load_checkpoint(out: Path, model, optimiser) -> tuple[int, dict]:
    tensors, meta = load_weights(out / "checkpoint.safetensors")
    model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model.")}, strict=True)
    opt_state: dict = {}
    for k, v in tensors.items():
        if k.startswith("optim."):
            _, idx, key = k.split(".", 2)
            opt_state.setdefault(int(idx), {})[key] = v
    optimiser.load_state_dict({"state": opt_state, "param_groups": meta["param_groups"]})
    return int(meta["step"]), meta


def write_log(out: Path, rows: list[dict]) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=LOG_FIELDS)
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(out / "log.csv", buf.getvalue())


def read_log(out: Path, up_to_step: int) -> list[dict]:
    path = out / "log.csv"
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return [r for r in csv.DictReader(f) if int(r["step"]) <= up_to_step]
