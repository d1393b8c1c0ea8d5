"""The layout of a policy training run: the shared run skeleton (``pinchbot.utils.training``) plus the
policy's own files.

::

    RUN_DIR/
      config.yaml          the resolved TrainConfig (every preset value filled in)
      policy.yaml          the PolicySpec: what load_policy needs (network, inference, sample shapes)
      normalizer.json      the action / cloud normalisation statistics
      model.safetensors    raw weights at the last checkpoint
      ema.safetensors      EMA weights at the last checkpoint (used for inference)
      run.json             {"step", "total_steps", "finished", "data", "data_fingerprint", "observation", ...}
      log.csv, tb/         training curves (CSV and TensorBoard)
      checkpoint/          what --resume needs, replaced atomically as a whole:
        model.safetensors, ema.safetensors, state.safetensors (optimiser, LR schedule, EMA, RNG states)

Everything is safetensors (``pinchbot.utils.checkpoint``): nothing is unpickled; a pickled file is
refused with a sentence naming it.
"""

from __future__ import annotations

from pathlib import Path

from pinchbot.data.store import EpisodeStore
from pinchbot.utils import training
from pinchbot.utils.tensorboard import TENSORBOARD  # noqa: F401  (every trainer's tb/)
from pinchbot.utils.training import (  # noqa: F401  (the run files every trainer shares)
    CHECKPOINT,
    CONFIG,
    LOG_CSV,
    RUN_INFO,
    STATE,
    read_run_info,
)

POLICY_SPEC = "policy.yaml"
NORMALIZER = "normalizer.json"
MODEL = "model.safetensors"
EMA = "ema.safetensors"


def load_checkpoint(run_dir: str | Path) -> tuple[dict, dict, dict]:
    """-> (raw weights, EMA weights, training state) of ``RUN_DIR/checkpoint``."""
    weights, state = training.load_checkpoint(run_dir)
    return weights[MODEL], weights[EMA], state


OBSERVATIONS = ("oracle", "cameras")


def training_observation(run_dir: str | Path) -> str | None:
    """What the run's training clouds were: "oracle" (samples of the true surface) or "cameras" (the
    fused camera clouds), from ``run.json``'s ``observation``, else from the store its ``data`` names
    when that store is still there; None when neither says."""
    info = read_run_info(run_dir) or {}
    if info.get("observation") in OBSERVATIONS:
        return info["observation"]
    data = info.get("data")
    if isinstance(data, str) and Path(data).is_dir():
        try:
            return EpisodeStore(data).observation
        except (ValueError, OSError):  # moved, damaged or being rewritten: unknown, not an error here
            return None
    return None


def check_observation(run_dir: str | Path, observation: str, allow: bool = False) -> str | None:
    """Refuse (ValueError) to run a policy on observations of another mode than it was trained on; with
    ``allow``, return the one-line warning instead. None when the modes agree or the run does not say."""
    trained = training_observation(run_dir)
    if trained is None or trained == observation:
        return None
    msg = f"{run_dir} was trained on {trained} observations, not {observation}"
    if not allow:
        raise ValueError(
            f"{msg}; observe with {trained} (--observation {trained}), or give --allow-other-observation "
            "to run it on these anyway"
        )
    return f"warning: {msg} (--allow-other-observation)"
