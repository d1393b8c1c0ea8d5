"""How much two observations of one unchanged clay state differ: the floor under which a pinch's shape
change cannot be told from observation noise, for the oracle and for the simulated cameras.

For demonstrator bowls of 8, 10 and 12 cm, at the first pinch, half-way and at the end: the Chamfer
distance between two fused camera observations of the same state (different sensor-noise and
down-sampling seeds) and between two 2048-point oracle samplings of it.

Run: .venv/bin/python benchmarks/observation_floor.py
Measured (2026-12-15, 2-core machine): cameras 3.53 mm mean (2.73-4.16 mm, rising as the bowl forms),
oracle 3.90 mm mean (3.20-4.50 mm): fused clouds are voxel-thinned, so two of them differ a little less
than two random samplings (``pinchbot.metrics.SAMPLING_FLOOR_MM`` is the oracle's, 4.2 mm on bowls).
"""

from __future__ import annotations

import numpy as np

from pinchbot.metrics import chamfer_mm
from pinchbot.perception.pipeline import fuse
from pinchbot.sim.demonstrator import demonstrate
from pinchbot.sim.env import PinchPotEnv

CASES = ((0.08, 0.06, 101), (0.10, 0.065, 102), (0.12, 0.07, 103))  # (diameter m, height m, seed)


def main() -> None:
    cams, oracle = [], []
    for diameter, height, seed in CASES:
        ep = demonstrate(height_m=height, diameter_m=diameter, seed=seed)
        env = PinchPotEnv(observation="cameras")
        env.reset(seed=seed, options={"height_m": height})
        for k, a in enumerate(ep.actions):
            env.step(np.concatenate([a[:7], [0.0]]).astype(np.float32))
            if k not in (0, len(ep.actions) // 2, len(ep.actions) - 1):
                continue
            seen = [
                fuse(env.cameras.capture(env.world, seed=1000 + j), env.rig, env.n_points, seed=1000 + j)
                for j in range(2)
            ]
            sampled = [env.world.sample_surface(env.n_points, seed=50 + j) for j in range(2)]
            cams.append(chamfer_mm(*seen))
            oracle.append(chamfer_mm(*sampled))
            state = f"{diameter * 100:g} cm bowl after pinch {k + 1}"
            print(f"{state}: cameras {cams[-1]:.2f} mm, oracle {oracle[-1]:.2f} mm")
    for name, v in (("cameras", cams), ("oracle", oracle)):
        print(f"{name}: mean {np.mean(v):.2f} mm, range {np.min(v):.2f}-{np.max(v):.2f} mm")


if __name__ == "__main__":
    main()
