"""Evaluation throughput: closed-loop episodes per hour, 1 and 2 workers; projection margin check.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_eval.py [--run RUN_DIR] [--episodes 4]
    .venv/bin/python benchmarks/bench_eval.py --margins      # how often each margin moves demo actions

Without ``--run`` a ``cpu-small`` PointNet policy (DDIM inference) is trained for a few steps on
four demonstrations into a temporary folder (the throughput does not depend on how well it is
trained, only on its size). Every episode runs exactly 25 actions (about a demonstration's length:
gamma threshold 0.999, cap 25), so the figures do not depend on when a half-trained policy stops.
Prints episodes per hour and seconds per action (planning and pinch + observation separately).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np


def small_policy(tmp: Path) -> Path:
    from pinchbot.config import load_config
    from pinchbot.policy.train import TrainConfig, train_policy
    from pinchbot.sim.demonstrator import demonstrate

    eps = [demonstrate(0.05 + 0.01 * i, 0.08 + 0.01 * i, seed=i) for i in range(4)]
    cfg = load_config(
        TrainConfig,
        "cpu-small",
        [
            "train.steps=5",
            "train.batch_size=4",
            "train.warmup_steps=1",
            "policy.encoder.name=pointnet",
            "policy.inference_scheduler=ddim",
            "policy.num_inference_steps=10",
        ],
    )
    return train_policy(cfg, eps, tmp / "run", progress=False)


def throughput(run: Path, episodes: int, workers: int, tmp: Path) -> dict:
    from pinchbot.control.rollout import RolloutConfig
    from pinchbot.eval.runner import EvalConfig, evaluate

    cfg = EvalConfig(
        goals_cm=(10.0,),
        runs=episodes,
        workers=workers,
        rollout=RolloutConfig(max_actions=25, gamma_threshold=0.999),
    )
    cache = tmp / "goals"
    # Goals first (demonstrations of the goals, cached), so only the closed-loop episodes are timed.
    evaluate(
        "demonstrator",
        tmp / f"warm{workers}",
        EvalConfig(goals_cm=(10.0,), runs=episodes, workers=1),
        cache_dir=cache,
        progress=False,
    )
    t0 = time.perf_counter()
    recs = evaluate(run, tmp / f"eval{workers}", cfg, cache_dir=cache, progress=False)
    wall = time.perf_counter() - t0
    n_actions = sum(r["n_actions"] for r in recs)
    plan = np.mean([s["planning_time_s"] for r in recs for s in r["steps"]])
    execute = np.mean([s["execution_time_s"] for r in recs for s in r["steps"]])
    return {
        "workers": workers,
        "episodes": len(recs),
        "wall_s": wall,
        "episodes_per_hour": 3600 * len(recs) / wall,
        "actions": n_actions,
        "s_per_action": wall / n_actions,
        "plan_s": plan,
        "pinch_s": execute,
    }


def margins() -> None:
    """Share of the demonstrator's actions (from the third on) each margin would move."""
    from pinchbot.control.projection import ProjectionConfig, project_action
    from pinchbot.sim.demonstrator import demonstrate

    eps = [
        demonstrate(h, d, seed=100 + i)
        for i, (h, d) in enumerate(
            [(0.05, 0.07), (0.08, 0.07), (0.065, 0.09), (0.065, 0.10), (0.05, 0.12), (0.08, 0.12)]
        )
    ]
    for reference in ("rim", "tcp"):
        for margin_mm in (2.5, 5, 7, 10, 12, 15, 20):
            cfg = ProjectionConfig(margin_m=margin_mm / 1000, reference=reference)
            fired, moved = 0, []
            total = 0
            for ep in eps:
                for t in range(cfg.start_step, ep.length):
                    res = project_action(np.append(ep.actions[t], -1.0), ep.clouds[t], t, cfg)
                    total += 1
                    if res.fired:
                        fired += 1
                        moved.append(1000 * np.linalg.norm(res.action[:2] - ep.actions[t, :2]))
            shift = f", mean shift {np.mean(moved):.1f} mm" if moved else ""
            print(
                f"reference={reference:4s} margin {margin_mm:4.1f} mm: moves {fired}/{total} "
                f"demonstrator actions ({100 * fired / total:.1f} %){shift}"
            )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", type=Path, help="a training run directory (default: train a small PointNet)")
    p.add_argument("--episodes", type=int, default=4, help="episodes per measurement (default 4)")
    p.add_argument("--margins", action="store_true", help="only the projection-margin check")
    args = p.parse_args()
    if args.margins:
        margins()
        return
    print(f"cores: {os.cpu_count()}  OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        run = args.run or small_policy(tmp)
        for workers in (1, 2):
            r = throughput(run, args.episodes, workers, tmp)
            print(
                f"workers={r['workers']}: {r['episodes']} episodes, {r['actions']} actions "
                f"in {r['wall_s']:.1f} s "
                f"-> {r['episodes_per_hour']:.0f} episodes/h, {r['s_per_action']:.2f} s/action "
                f"(planning {1000 * r['plan_s']:.0f} ms, pinch + observation {1000 * r['pinch_s']:.0f} ms)"
            )


if __name__ == "__main__":
    main()
