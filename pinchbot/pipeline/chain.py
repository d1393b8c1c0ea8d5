"""The whole experiment chain in one command: ``pinchbot experiment all --out DIR [--budget cpu]``.

Tables III, I and II, both figures and the claims table, one after the other in one folder (each
step reuses what the earlier ones cached). Before anything runs, the plan of the whole chain is
printed: every item still to do and, at a budget whose speeds were measured, the upper-bound estimate
of the total wall time against the budget's limit (:data:`CHAIN_LIMIT_S`: the ``cpu`` budget's
chain is meant to finish within 3 hours on 2 idle cores from an empty folder).
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

from pinchbot.pipeline.budgets import BUDGETS, table1_spec, table3_spec
from pinchbot.pipeline.experiments import Experiment, format_minutes, record_run, run_experiment
from pinchbot.utils.lock import FolderLock

CHAIN = ("table3", "table1", "table2", "fig-shapes", "fig-tsne", "claims")
# The wall-time limit of a budget's whole chain on 2 idle cores, from an empty folder [s].
CHAIN_LIMIT_S = {"cpu": 3 * 3600.0}
# Tables II, the two figures and the claims from cached results (measured at the cpu budget: Table II
# 8 s, fig-shapes 12 s, fig-tsne 40 s; the claims table well under a second).
REPORTS_S = 60.0


def chain_plan(exp: Experiment, jobs: int = 1) -> tuple[list[str], float | None]:
    """The chain's items still to do and the upper-bound estimate of its wall time [s] (None where
    the budget's speeds were not measured): Table III's rows on the 10 cm goal and Table I's on the
    budget's goals, shared policies and episodes counted once, plus the reports."""
    lines, seconds = exp.plan_parts([(table3_spec(), (10.0,)), (table1_spec(), None)], jobs)
    if seconds is not None:
        lines.append(f"table II, both figures and the claims from the cache (~{format_minutes(REPORTS_S)})")
        seconds += REPORTS_S
    return lines, seconds


def chain_plan_text(exp: Experiment, jobs: int = 1, limit_s: float | None = None) -> str:
    """The plan as printed: its items, and the total against the limit (default the budget's
    :data:`CHAIN_LIMIT_S`) where both exist."""
    lines, seconds = chain_plan(exp, jobs)
    head = f"plan of the chain ({', '.join(CHAIN)}): {len(lines)} items"
    if seconds is not None:
        head += f", about {format_minutes(seconds)} at most on 2 idle cores"
        head += f" ({jobs} policies trained at a time)" if jobs > 1 else ""
        limit = CHAIN_LIMIT_S.get(exp.budget.name) if limit_s is None else limit_s
        if limit is not None:
            name, over = exp.budget.name, format_minutes(abs(seconds - limit))
            head += (
                f": within the {name} budget's {format_minutes(limit)} limit"
                if seconds <= limit
                else f": OVER the {name} budget's {format_minutes(limit)} limit by {over}"
            )
    return head + "".join(f"\n    {x}" for x in lines)


def run_chain(
    out: str | Path,
    budget: str = "cpu",
    workers: int | None = None,
    device: str | None = None,
    observation: str | None = None,
    jobs: int = 1,
    plan_only: bool = False,
) -> list[Path]:
    """Print the chain's plan, then (unless ``plan_only``) run every experiment of :data:`CHAIN` in
    ``out``; returns the paths written. The chain's wall time is kept in ``out/experiments.json``
    under ``all``, beside each step's."""
    if budget not in BUDGETS:
        raise ValueError(f"budget must be one of {sorted(BUDGETS)}, got {budget!r}")
    b = BUDGETS[budget] if device is None else replace(BUDGETS[budget], device=device)
    b = b if observation is None else replace(b, observation=observation)
    with FolderLock(out, "the experiment folder"):  # one writer for the whole chain, not per step
        exp = Experiment(Path(out), b, workers=workers)
        exp.say(chain_plan_text(exp, jobs))
        if plan_only:
            return []
        t0, paths = time.time(), []
        for name in CHAIN:
            paths += run_experiment(
                name, out, budget=budget, workers=workers, device=device, observation=observation, jobs=jobs
            )
        record_run(exp, "all", time.time() - t0, paths)
        return paths
