"""``load_policy(RUN_DIR)``: a ready ``PinchBotPolicy`` from a training run directory.

Reads ``policy.yaml`` (the ``PolicySpec``: what the policy needs at run time), ``normalizer.json`` and
the EMA weights (``ema.safetensors``; ``weights="raw"`` for the raw ones). Nothing of the training code
is needed. Only safetensors are read: a pickled checkpoint is refused with a sentence saying so.
Pre-trained encoder folders are not needed: the saved weights hold the fine-tuned encoder.
A steering run (``pinchbot steer --out``, :mod:`pinchbot.policy.steered`) loads as a ``SteeredPolicy``.
"""

from __future__ import annotations

from pathlib import Path

from pinchbot.config import load_config
from pinchbot.data.normalizer import Normalizer
from pinchbot.policy import run_dir as rd
from pinchbot.policy.config import PolicySpec
from pinchbot.policy.modeling import PolicyModel
from pinchbot.policy.policy import PinchBotPolicy
from pinchbot.policy.steered import is_steer_run, load_actor, steered_from_base
from pinchbot.utils.checkpoint import load_state_dict_checked, load_weights
from pinchbot.utils.device import resolve_device


def load_policy_spec(run_dir: str | Path) -> PolicySpec:
    """The ``PolicySpec`` saved in ``run_dir/policy.yaml``."""
    path = Path(run_dir) / rd.POLICY_SPEC
    if not path.exists():
        raise FileNotFoundError(f"{path}: no policy spec; is {run_dir} a `pinchbot train --out` directory?")
    return load_config(PolicySpec, path)


def load_policy(run_dir: str | Path, device: str = "cpu", seed: int = 0, weights: str = "ema"):
    """-> ``PinchBotPolicy`` on ``device`` with sampling seed ``seed``; weights "ema" or "raw"."""
    if weights not in ("ema", "raw"):
        raise ValueError(f"load_policy: weights must be 'ema' or 'raw', got {weights!r}")
    device = resolve_device(device)  # a device this machine lacks is the first thing to say
    run = Path(run_dir)
    if not run.is_dir():
        raise FileNotFoundError(f"{run}: no such run directory")
    spec = load_policy_spec(run)
    norm_path = run / rd.NORMALIZER
    if not norm_path.exists():
        raise FileNotFoundError(f"{norm_path}: no normaliser statistics in the run directory")
    try:
        normalizer = Normalizer.from_json(norm_path.read_text())
    except (ValueError, KeyError, TypeError, UnicodeDecodeError) as e:
        raise ValueError(f"{norm_path}: not a valid normaliser file ({e})") from None
    weight_path = run / (rd.EMA if weights == "ema" else rd.MODEL)
    if not weight_path.exists():
        raise FileNotFoundError(
            f"{weight_path}: no weights yet (the run has not reached its first checkpoint)"
        )
    state, _meta = load_weights(weight_path)
    model = PolicyModel(spec)
    load_state_dict_checked(model, state, what=str(weight_path))
    policy = PinchBotPolicy(model, normalizer, device=device, seed=seed)
    if is_steer_run(run):
        actor, steer = load_actor(run)
        return steered_from_base(policy, actor, steer["max_sigma"])
    return policy
