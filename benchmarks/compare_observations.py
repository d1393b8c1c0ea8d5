"""A policy trained and evaluated on camera observations against the same recipe on oracle ones.

The demo's recipe (``pinchbot.pipeline.demo``: 20 demonstrations, pre-trained PointNet, cpu-small diffusion
policy, closed-loop evaluation on 8 / 10 / 12 cm goals, 3 episodes each, collision projection) run
twice into ``OUT/oracle`` and ``OUT/cameras``:

* the same 20 demonstrations (same actions); the camera run stores what the simulated rig sees of
  every state (``pinchbot.sim.camera_episodes.observe_episode``);
* one pre-trained encoder (its corpus does not depend on the demonstrations), shared;
* the camera policy is evaluated in ``PinchPot-v0(observation="cameras")`` (the evaluation budget's
  ``observation``); its records also hold ``final_true``, the true surface's final metrics.

Prints per run: final CD to goal on the observed cloud, on the true surface (an oracle sample of
the final clay, for the camera run), and the self-stop rate (episodes ended by the policy's gamma);
writes OUT/comparison.json. Both policies get the same goal clouds (oracle samples of the held-out
goal demonstrations' final states), and both CDs are measured to them. Each stage is cached in OUT,
so an interrupted run resumes; ``--oracle-from DEMO_DIR`` copies a finished ``pinchbot demo``
folder (only read) as the oracle side, so only the camera side is computed.

Run: .venv/bin/python benchmarks/compare_observations.py --out compare_out [--oracle-from DEMO_DIR]
(DEMO_DIR: a finished `pinchbot demo --observation oracle --out DEMO_DIR`; the demo's default is cameras)

Measured (2026-12-15, shared 2-core machine at load 8-12, OMP_NUM_THREADS=1, nice 5, oracle side
from a finished demo of main): observing the 20 demonstrations 12.4 min (2 workers), training
41.5 min (the oracle's took 12 min on a quieter machine); the results are in docs/perception.md.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np


def reuse_demo(src: Path, oracle_dir: Path, cameras_dir: Path) -> None:
    """Seed OUT/oracle with a finished demo folder's demonstrations, encoder, policy, evaluation and
    goals (copied: the demo folder is only read), and OUT/cameras with the same demonstrations,
    encoder and goals, so only the camera side is computed."""
    if not (src / "runs").is_dir() or not (src / "data" / "demos.zarr").is_dir():
        raise FileNotFoundError(f"{src} is not a finished demo folder (no runs/ or data/demos.zarr)")
    seen = (src / "observation.txt").read_text().strip() if (src / "observation.txt").exists() else "oracle"
    if seen != "oracle":
        raise ValueError(
            f"{src} is a demo on {seen} observations; the oracle side needs a "
            "`pinchbot demo --observation oracle` folder"
        )
    for name in ("data", "pretrain", "runs", "evals", "goals"):
        if (src / name).exists() and not (oracle_dir / name).exists():
            shutil.copytree(src / name, oracle_dir / name)
    for name in ("data", "pretrain", "goals"):
        if not (cameras_dir / name).exists():
            shutil.copytree(oracle_dir / name, cameras_dir / name)


def summarise(eval_dir: Path) -> dict:
    from pinchbot.eval.eval_dir import final_metrics

    recs = [json.loads(p.read_text()) for p in sorted((eval_dir / "episodes").glob("*.json"))]
    cd = [r["final"]["cd_mm"] for r in recs]
    true = [final_metrics(r)["cd_mm"] for r in recs]
    stops = [r["stop_reason"] == "gamma" for r in recs]
    return {
        "episodes": len(recs),
        "final_cd_observed_mm": float(np.mean(cd)),
        "final_cd_true_mm": float(np.mean(true)),
        "self_stop_rate": float(np.mean(stops)),
        "actions_mean": float(np.mean([r["n_actions"] for r in recs]))
        if recs and "n_actions" in recs[0]
        else None,
    }


def main() -> None:
    from dataclasses import replace

    from pinchbot.pipeline.budgets import Variant
    from pinchbot.pipeline.demo import demo_budget
    from pinchbot.pipeline.experiments import Experiment

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="compare_out")
    parser.add_argument("--workers", type=int, default=2, help="observation / evaluation processes")
    parser.add_argument("--oracle-from", type=Path, help="a finished demo folder to reuse as the oracle side")
    parser.add_argument("--stage", choices=("all", "train", "eval"), default="all")
    args = parser.parse_args()
    out = Path(args.out)
    budget = demo_budget(False)
    oracle = Experiment(out / "oracle", budget, workers=args.workers)
    cameras = Experiment(out / "cameras", replace(budget, observation="cameras"), workers=args.workers)
    if args.oracle_from is not None:
        reuse_demo(args.oracle_from, oracle.out, cameras.out)
    variant = Variant("pointnet")
    t0 = time.time()
    cameras.demos()
    print(f"camera demonstrations after {(time.time() - t0) / 60:.1f} min", flush=True)
    oracle.policy(variant)
    cameras.policy(variant)
    print(f"trained both in {(time.time() - t0) / 60:.1f} min", flush=True)
    if args.stage == "train":
        return
    results = {"oracle": summarise(oracle.evaluation(variant, projection=True))}
    results["cameras"] = summarise(cameras.evaluation(variant, projection=True))
    print(json.dumps(results, indent=2))
    o, c = results["oracle"], results["cameras"]
    print(
        f"camera policy final CD (true surface) {c['final_cd_true_mm']:.2f} mm vs oracle "
        f"{o['final_cd_true_mm']:.2f} mm "
        f"({100 * (c['final_cd_true_mm'] / o['final_cd_true_mm'] - 1):+.1f} %); "
        f"self-stop {c['self_stop_rate']:.0%} vs {o['self_stop_rate']:.0%}"
    )
    (out / "comparison.json").write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
