"""The layout of a policy training run: the shared run skeleton (``pinchbot.utils.training``) plus the
policy's own files.

::

    RUN_DIR/
      config.yaml          the resolved TrainConfig (every preset value filled in)
      policy.yaml          the PolicySpec: what load_policy needs (network, inference, sample shapes)
      normalizer.json      the action / cloud normalisation statistics
      model.safetensors    raw weights at the last checkpoint
      ema.safetensors      EMA weights at the last checkpoint (used for inference)
      run.json             {"step", "total_steps", "finished", "data", "data_fingerprint", ...}
      log.csv, tb/         training curves (CSV and TensorBoard)
      checkpoint/          what --resume needs, replaced atomically as a whole:
        model.safetensors, ema.safetensors, state.safetensors (optimiser, LR schedule, EMA, RNG states)

Everything is safetensors (``pinchbot.utils.checkpoint``): nothing is unpickled; a pickled file is
refused with a sentence naming it.
"""

from __future__ import annotations

from pathlib import Path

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
