"""Synthetic episodes (no physics) for tests and benchmarks of the data pipeline.

Clouds are points on a shape that morphs from a clay cylinder (given height, constant volume) into
an open bowl of the given diameter around the stage centre; actions are pinches around the wall in
the ranges of the real demonstrations (docs/conventions.md [action]). Deterministic for a seed. Not a
simulator: use ``pinchbot.sim`` for physically meaningful data.
"""

from __future__ import annotations

import numpy as np

from pinchbot.data.episode import Episode
from pinchbot.frames import STAGE_CENTER_XY_M, STAGE_TOP_Z_M, wrap_rz_deg

CLAY_VOLUME_M3 = np.pi * 0.035**2 * 0.06  # a 7 cm wide, 6 cm tall cylinder


def _shape_points(rng, n: int, radius_m: float, height_m: float, opening: float) -> np.ndarray:
    """Points on a cylinder (opening 0) to an open bowl (opening 1): wall, floor and rim."""
    theta = rng.uniform(0, 2 * np.pi, n)
    u = rng.uniform(0, 1, n)
    part = rng.uniform(0, 1, n)
    inner = radius_m * (1 - 0.6 * opening)
    r = np.where(
        part < 0.6, radius_m * (1 + 0.15 * opening * u), np.sqrt(u) * np.where(part < 0.8, radius_m, inner)
    )
    z = np.where(part < 0.6, u * height_m, np.where(part < 0.8, 0.0, height_m * (1 - 0.8 * opening)))
    pts = np.stack(
        [
            STAGE_CENTER_XY_M[0] + r * np.cos(theta),
            STAGE_CENTER_XY_M[1] + r * np.sin(theta),
            STAGE_TOP_Z_M + z,
        ],
        axis=-1,
    )
    return (pts + rng.normal(0, 3e-4, pts.shape)).astype(np.float32)


def synthetic_episode(
    n_actions: int = 25, n_points: int = 2048, seed: int = 0, height_m: float = 0.06, diameter_m: float = 0.10
) -> Episode:
    """An ``Episode`` with ``n_actions`` pinches, (T+1, n_points, 3) clouds [m] and (T, 7) actions."""
    if n_actions < 1:
        raise ValueError(f"synthetic_episode: n_actions must be >= 1, got {n_actions}")
    rng = np.random.default_rng(seed)
    r0 = np.sqrt(CLAY_VOLUME_M3 / (np.pi * height_m))
    clouds = []
    for k in range(n_actions + 1):
        s = k / n_actions
        radius = (1 - s) * r0 + s * diameter_m / 2
        clouds.append(_shape_points(rng, n_points, radius, height_m * (1 - 0.3 * s), s))
    start = rng.uniform(-180, 180)
    direction = rng.choice([-1.0, 1.0])
    angles = start + direction * np.arange(n_actions) * rng.uniform(25, 40)
    radius = np.linspace(r0, diameter_m / 2, n_actions)
    a = np.deg2rad(angles)
    actions = np.stack(
        [
            STAGE_CENTER_XY_M[0] + radius * np.cos(a),
            STAGE_CENTER_XY_M[1] + radius * np.sin(a),
            rng.uniform(0.127, 0.160, n_actions),
            rng.uniform(-3.5, 40.0, n_actions),
            rng.uniform(-10.0, 11.0, n_actions),
            wrap_rz_deg(angles + 90.0),
            rng.uniform(0.008, 0.016, n_actions),
        ],
        axis=-1,
    )
    return Episode(
        clouds=np.stack(clouds),
        actions=actions.astype(np.float32),
        initial_height_m=height_m,
        goal_diameter_m=diameter_m,
        seed=seed,
        source="sim",
        info={"synthetic": True},
    )
