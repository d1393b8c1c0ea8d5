"""Evaluation goals: final states of demonstrator runs with held-out seeds, cached on disk.

Seed scheme (documented so evaluation never sees a training demonstration): training collections
use seeds below ``EVAL_SEED_BASE`` (``pinchbot collect --seed S`` numbers episodes S, S+1, ...;
the experiments collect from seed 0). The goal of run ``r`` (0 <= r < 100) for a ``D`` mm bowl is
demonstrated with seed ``EVAL_SEED_BASE + 100 * D + r`` (e.g. 10 cm, run 2: 10_000 + 10_000 + 2 =
20_002), so every (diameter, run) pair has its own seed, all >= 17_000 for the 7-12 cm range.
The initial cylinder of run ``r`` is ``heights_m[r % len(heights_m)]`` tall, and the evaluation
episode starts from a cylinder of the same height (the goal is then reachable with the same clay).

The "demonstrator" baseline re-demonstrates the same goal with seed ``goal_seed + DEMONSTRATOR_OFFSET``
(a different human-like run towards the same diameter from the same cylinder).
"""

from __future__ import annotations

import io
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pinchbot.data.episode import Episode
from pinchbot.sim.demonstrator import demonstrate
from pinchbot.utils.io import atomic_write_bytes

EVAL_SEED_BASE = 10_000
DEMONSTRATOR_OFFSET = 500_000
MAX_RUNS = 100


@dataclass(frozen=True)
class GoalSpec:
    """One evaluation goal: diameter [cm], run index, initial height [m] and demonstrator seed."""

    diameter_cm: float
    run: int
    height_m: float
    seed: int

    @property
    def name(self) -> str:
        return f"goal{round(self.diameter_cm * 10):03d}mm_run{self.run}"


def goal_seed(diameter_cm: float, run: int, seed_base: int = EVAL_SEED_BASE) -> int:
    """The held-out demonstrator seed of run ``run`` for a ``diameter_cm`` goal (see module doc)."""
    if not 0 <= run < MAX_RUNS:
        raise ValueError(f"run must be in [0, {MAX_RUNS}), got {run}")
    return int(seed_base + 100 * round(diameter_cm * 10) + run)


def goal_specs(goals_cm, runs: int, heights_m, seed_base: int = EVAL_SEED_BASE) -> list[GoalSpec]:
    """All (goal, run) pairs of an evaluation, in a fixed order."""
    if runs < 1 or runs > MAX_RUNS:
        raise ValueError(f"runs must be in [1, {MAX_RUNS}], got {runs}")
    if not heights_m:
        raise ValueError("heights_m must name at least one initial cylinder height")
    for d in goals_cm:
        if not 7.0 <= float(d) <= 12.0:
            raise ValueError(
                f"goal diameter {d} cm is outside 7-12 cm (the demonstrator makes 7-12 cm bowls)"
            )
    return [
        GoalSpec(float(d), r, float(heights_m[r % len(heights_m)]), goal_seed(float(d), r, seed_base))
        for d in goals_cm
        for r in range(runs)
    ]


def demonstration(
    height_m: float, diameter_cm: float, seed: int, cache_dir: str | Path | None = None
) -> Episode:
    """``demonstrate(height_m, diameter_cm / 100, seed)``, cached as ``.npz`` in ``cache_dir``."""
    path = None
    if cache_dir is not None:
        path = (
            Path(cache_dir)
            / f"demo_h{round(height_m * 1e4):04d}_d{round(diameter_cm * 10):03d}mm_s{seed}.npz"
        )
        if path.exists():
            try:
                with np.load(path) as z:
                    return Episode(
                        clouds=z["clouds"],
                        actions=z["actions"],
                        initial_height_m=float(z["height_m"]),
                        goal_diameter_m=float(z["diameter_m"]),
                        seed=int(z["seed"]),
                    )
            except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
                pass  # a damaged cache file (the zip's CRC, a truncation): demonstrate again and replace it

    ep = demonstrate(height_m=height_m, diameter_m=diameter_cm / 100.0, seed=seed)
    if path is not None:
        buf = io.BytesIO()
        np.savez(
            buf,
            clouds=ep.clouds,
            actions=ep.actions,
            height_m=height_m,
            diameter_m=diameter_cm / 100.0,
            seed=seed,
        )
        atomic_write_bytes(path, buf.getvalue())
    return ep


def goal_episode(spec: GoalSpec, cache_dir: str | Path | None = None) -> Episode:
    """The reference demonstration of a goal; its last cloud is the goal, its states the sub-goals."""
    return demonstration(spec.height_m, spec.diameter_cm, spec.seed, cache_dir)
