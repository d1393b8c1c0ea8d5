"""The C allocator's settings (``train.malloc``) against the training step, one fresh process per try.

    .venv/bin/python benchmarks/bench_malloc.py [--setting 'recipe, 2 threads'] [--tries 3] [--steps 30]

``pinchbot.utils.malloc.set_malloc`` changes the whole process for good, so the two modes cannot be
interleaved in one process as ``bench_train.py`` interleaves its settings: each try runs "system" and
then "keep" in a new interpreter each, ``--tries`` times in turn, and prints samples/s, minor page
faults per step and the share of the wall time spent in the kernel. The setting is one of
``bench_train.SETTINGS`` (the step is the trainer's own, on 20 synthetic episodes).
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path


def one(mode: str, setting: str, steps: int) -> dict:
    """Run in the child: ``steps`` steps of ``setting`` under ``mode``; -> the figures."""
    sys.path.insert(0, str(Path(__file__).parent))
    from bench_train import build

    from pinchbot.data.synthetic import synthetic_episode
    from pinchbot.policy.train import apply_threads
    from pinchbot.utils.malloc import set_malloc

    in_effect = set_malloc(mode)
    trainer, cfg = build(setting, [synthetic_episode(seed=i) for i in range(20)])
    apply_threads(cfg.train.threads)
    for _ in range(3):
        trainer.step()
    r0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
    for _ in range(steps):
        trainer.step()
    wall, r1 = time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_SELF)
    return {
        "malloc": in_effect,
        "samples_per_s": steps * cfg.train.batch_size / wall,
        "faults_per_step": (r1.ru_minflt - r0.ru_minflt) / steps,
        "kernel_share": (r1.ru_stime - r0.ru_stime) / wall,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--setting", default="recipe, 2 threads", help="a bench_train.SETTINGS name")
    ap.add_argument("--tries", type=int, default=3)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(one(args.child, args.setting, args.steps)))
        return
    runs = {"system": [], "keep": []}
    for t in range(args.tries):
        for mode in runs:
            cmd = [sys.executable, __file__, "--child", mode, "--setting", args.setting]
            cmd += ["--steps", str(args.steps)]
            out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
            runs[mode].append(json.loads(out.strip().splitlines()[-1]))
            r = runs[mode][-1]
            print(
                f"  try {t + 1} {mode:6s} (in effect: {r['malloc']}): {r['samples_per_s']:.0f} samples/s, "
                f"{r['faults_per_step']:.0f} faults/step, kernel {r['kernel_share']:.0%}",
                flush=True,
            )
    base = statistics.median(r["samples_per_s"] for r in runs["system"])
    print(f"\n{args.setting!r}, {args.steps} steps a try, median of {args.tries} tries:")
    print("| train.malloc | samples/s (median, min-max) | x system | minor faults / step | kernel share |")
    print("|---|---|---|---|---|")
    for mode, rs in runs.items():
        v = [r["samples_per_s"] for r in rs]
        med = statistics.median(v)
        print(
            f"| {mode} | {med:.0f} ({min(v):.0f}-{max(v):.0f}) | {med / base:.2f} | "
            f"{statistics.median(r['faults_per_step'] for r in rs):.0f} | "
            f"{statistics.median(r['kernel_share'] for r in rs):.0%} |"
        )


if __name__ == "__main__":
    main()
