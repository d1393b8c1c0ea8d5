"""Training-sample throughput: the tensor sampler versus a per-file loader like the reference's.

Batches of 64 samples, 2048-point clouds, 2-degree rotation augmentation, goal conditioning and
binary gamma, 20 demonstrations of 21-31 pinches. The per-file loader reads what one sample needs
from the public layout (state cloud, goal cloud and the action files of the window, one .npy each)
and rotates and normalises in numpy, per sample, as the reference's Dataset does; the reference
itself even reads every cloud of the trajectory per sample ("whole trajectory" row).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_data.py [--batches 50] [--device cpu]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from pinchbot.data.augmentation import rotate_actions, rotate_cloud_np
from pinchbot.data.legacy import apply_reference_conventions, export_legacy
from pinchbot.data.normalizer import Normalizer
from pinchbot.data.sampler import SamplerConfig, TrainingSampler
from pinchbot.data.synthetic import synthetic_episode
from pinchbot.frames import HOME_ACTION


class PerFileLoader:
    """One .npy read per cloud (and per action) per sample, numpy per sample."""

    def __init__(self, root: Path, norm: Normalizer, horizon: int = 16, whole_trajectory: bool = False):
        self.dirs = sorted(root.glob("Trajectory*"), key=lambda p: int(p.name[10:]))
        self.lengths = [len(list(d.glob("action7d_unnormalized*.npy"))) for d in self.dirs]
        self.norm, self.h, self.whole = norm, horizon, whole_trajectory
        self.rng = np.random.default_rng(0)

    def sample(self):
        k = int(self.rng.integers(len(self.dirs)))
        d, T = self.dirs[k], self.lengths[k]
        t = int(self.rng.integers(T))
        angle = float(self.rng.integers(180)) * 2.0
        if self.whole:
            clouds = [np.load(d / f"unnormalized_pointcloud{j}.npy") for j in range(T + 1)]
            state, goal = clouds[t], clouds[T]
        else:
            state, goal = (
                np.load(d / f"unnormalized_pointcloud{t}.npy"),
                np.load(d / f"unnormalized_pointcloud{T}.npy"),
            )
        idx = np.minimum(np.arange(t, t + self.h), T - 1)
        acts = np.stack(
            [np.load(d / f"action7d_unnormalized{j}.npy") for j in np.unique(np.r_[idx, max(t - 1, 0)])]
        )
        acts = apply_reference_conventions(acts)
        lookup = {j: i for i, j in enumerate(np.unique(np.r_[idx, max(t - 1, 0)]))}
        chunk = rotate_actions(acts[[lookup[j] for j in idx]], angle)
        prev = rotate_actions(HOME_ACTION[:7].astype(np.float64) if t == 0 else acts[lookup[t - 1]], angle)
        gamma = np.where(idx == T - 1, 1.0, -1.0)[:, None]
        return {
            "state": self.norm.normalize_cloud(rotate_cloud_np(state, angle)).astype(np.float32),
            "goal": self.norm.normalize_cloud(rotate_cloud_np(goal, angle)).astype(np.float32),
            "action": np.concatenate([self.norm.normalize_action(chunk), gamma], 1).astype(np.float32),
            "prev_action": np.r_[self.norm.normalize_action(prev), -1.0].astype(np.float32),
        }

    def batch(self, b: int):
        samples = [self.sample() for _ in range(b)]
        return {k: np.stack([s[k] for s in samples]) for k in samples[0]}


def rate(fn, n_batches: int, batch: int) -> float:
    fn()  # warm-up
    t0 = time.perf_counter()
    for _ in range(n_batches):
        fn()
    return n_batches * batch / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, default=50)
    ap.add_argument("--batch-size", type=int, default=64)
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    import torch

    eps = [synthetic_episode(21 + (k % 11), n_points=2048, seed=k) for k in range(20)]
    norm = Normalizer.fit(eps, rotation_step_deg=2.0)
    b = args.batch_size
    with tempfile.TemporaryDirectory() as tmp:
        root = export_legacy(eps, Path(tmp) / "legacy")
        results = {}
        for cond in ("goal", "subgoal"):
            s = TrainingSampler(eps, norm, SamplerConfig(conditioning=cond), device=args.device)

            def step(s=s):
                out = s.sample_batch(b)
                if s.device.type == "cuda":
                    torch.cuda.synchronize()
                return out

            results[f"tensor sampler ({cond}, {args.device})"] = rate(step, args.batches, b)
        per_file = PerFileLoader(root, norm)
        results["per-file loader (state + goal + window actions)"] = rate(
            lambda: per_file.batch(b), max(args.batches // 5, 3), b
        )
        whole = PerFileLoader(root, norm, whole_trajectory=True)
        results["per-file loader (whole trajectory, as the reference)"] = rate(lambda: whole.batch(b), 3, b)
    base = results["per-file loader (state + goal + window actions)"]
    print(f"batch {b}, 2048 points, 2-degree rotation augmentation, torch threads {torch.get_num_threads()}")
    for name, r in results.items():
        print(f"{name:55s} {r:10.0f} samples/s   {r / base:7.1f}x per-file")


if __name__ == "__main__":
    main()
