"""One demonstration (or rollout) in memory: the clouds before and after every pinch and the actions."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pinchbot.frames import PHYSICAL_ACTION_DIM


@dataclass
class Episode:
    """A trajectory of T pinches.

    clouds: (T+1, N, 3) float32 [m], robot base frame; ``clouds[t]`` is the state before action t and
        ``clouds[-1]`` the final state (the goal of a demonstration).
    actions: (T, 7) float32 ``[x, y, z, Rx, Ry, Rz, d]`` in physical units (m, deg); gamma is derived at
        training time (binary or progress).
    initial_height_m: height of the initial clay cylinder [m].
    goal_diameter_m: the requested bowl diameter (simulated demonstrations) or the measured one (real).
    seed: the seed that produced the episode (-1 if unknown).
    source: "sim" or "real".
    """

    clouds: np.ndarray
    actions: np.ndarray
    initial_height_m: float
    goal_diameter_m: float
    seed: int = -1
    source: str = "sim"
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        self.clouds = np.asarray(self.clouds, dtype=np.float32)
        self.actions = np.asarray(self.actions, dtype=np.float32)
        if self.clouds.ndim != 3 or self.clouds.shape[-1] != 3:
            raise ValueError(f"Episode.clouds must have shape (T+1, N, 3), got {self.clouds.shape}")
        if self.actions.ndim != 2 or self.actions.shape[-1] != PHYSICAL_ACTION_DIM:
            raise ValueError(f"Episode.actions must have shape (T, 7), got {self.actions.shape}")
        if len(self.clouds) != len(self.actions) + 1:
            raise ValueError(
                f"Episode needs one more cloud than actions, got {len(self.clouds)} clouds and "
                f"{len(self.actions)} actions"
            )
        if self.source not in ("sim", "real"):
            raise ValueError(f"Episode.source must be 'sim' or 'real', got {self.source!r}")
        if not (np.isfinite(self.clouds).all() and np.isfinite(self.actions).all()):
            raise ValueError("Episode holds NaN or inf values")

    @property
    def length(self) -> int:
        return len(self.actions)
