"""Overfit benchmark: how closely a small policy fits two demonstrations when trained to convergence.

    .venv/bin/python benchmarks/overfit_policy.py [--objective diffusion|regression] [--steps 4000]
        [--frames radial,polar,world] [--states 3]

The recipe of tests/test_policy_overfit.py (tests/tiny_configs.py: OVERFIT_POLICY, two noise-free
demonstrations), trained ``--steps`` steps per action frame. Prints, per frame, the chunk error
(normalised units, ``pinchbot.policy.diagnostics.chunk_errors``) of the first ``--states`` states of
each demonstration and of all states, and the training time. The suite's test trains 1000 steps; at
4000 (about 4 minutes per frame on 2 idle cores) the diffusion policy's error on the first 3 states of
each demonstration in the radial frame falls below 0.1. States whose chunk crosses the polar frame's
+-180 deg seam or the world frame's Rz window edge show up as the larger errors of those frames.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from tiny_configs import OVERFIT_POLICY, overfit_demonstrations  # noqa: E402

from pinchbot.config import load_config  # noqa: E402
from pinchbot.policy.diagnostics import chunk_errors  # noqa: E402
from pinchbot.policy.loading import load_policy  # noqa: E402
from pinchbot.policy.train import TrainConfig, train_policy  # noqa: E402


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objective", default="diffusion", choices=["diffusion", "regression"])
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--frames", default="radial", help="comma-separated action frames")
    ap.add_argument("--states", type=int, default=3, help="leading states per demonstration (the test's)")
    args = ap.parse_args(argv)
    demos = overfit_demonstrations()
    print(f"demonstrations: {[ep.length for ep in demos]} actions; {args.objective}, {args.steps} steps")
    for frame in args.frames.split(","):
        cfg = load_config(
            TrainConfig,
            None,
            OVERFIT_POLICY
            + [
                f"policy.action_frame={frame}",
                f"policy.objective={args.objective}",
                f"train.steps={args.steps}",
                "train.batch_size=32",
                "train.lr=0.001",
                f"train.checkpoint_every={args.steps}",
            ],
        )
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            run = train_policy(cfg, demos, Path(tmp) / "run", progress=False)
            seconds = time.perf_counter() - t0
            policy = load_policy(run, seed=0)
            every = chunk_errors(policy, demos, cfg.sampler)
        lead = every[:, : args.states]
        worst = np.unravel_index(int(np.argmax(every)), every.shape)
        print(
            f"{frame:>6}: first {args.states} states max {lead.max():.3f} mean {lead.mean():.3f}; "
            f"all states max {every.max():.3f} (demo {worst[0]}, state {worst[1]}) mean {every.mean():.3f}; "
            f"train {seconds:.0f} s"
        )


if __name__ == "__main__":
    main()
