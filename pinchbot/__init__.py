"""PinchBot: long-horizon pinch pottery with goal-conditioned point-cloud diffusion policies.

``import pinchbot`` registers the Gymnasium environment ``PinchPot-v0`` (the built-in clay world).
"""

from __future__ import annotations

__version__ = "0.1.0"


def load_policy(run_dir, device: str = "cpu", seed: int = 0):
    """A ready policy (EMA weights, normaliser, config) from a training run directory."""
    from pinchbot.policy.loading import load_policy as _load

    return _load(run_dir, device=device, seed=seed)


def _register_envs() -> None:
    from gymnasium.envs.registration import register, registry

    if "PinchPot-v0" not in registry:
        register(id="PinchPot-v0", entry_point="pinchbot.sim.env:PinchPotEnv", max_episode_steps=None)


_register_envs()
