"""Simulator speed: pinches/s, a 30-pinch episode with observations, exact EMD, and the sampling floor.

Run: .venv/bin/python benchmarks/bench_sim.py   (prints figures; the machine is shared, so repeat)
     .venv/bin/python benchmarks/bench_sim.py --rotation   (also: how rotation-equivariant the clay is)
"""

from __future__ import annotations

import sys
import time

import numpy as np

from pinchbot.metrics import chamfer_mm, emd_mm
from pinchbot.sim.demonstrator import demonstrate
from pinchbot.sim.world import ClayWorld


def main() -> None:
    ep = demonstrate(0.06, 0.10, seed=0, n_points=64)
    actions = np.concatenate([ep.actions, ep.actions[: max(0, 30 - ep.length)]])[:30]
    world = ClayWorld()
    world.reset(0.06)
    world.pinch(actions[0])  # compile (numba caches to disk after the first run)

    world.reset(0.06)
    t = time.perf_counter()
    for a in actions:
        world.pinch(a)
    physics = time.perf_counter() - t

    world.reset(0.06)
    t = time.perf_counter()
    world.sample_surface(2048)
    for a in actions:
        world.pinch(a)
        world.sample_surface(2048)
    episode = time.perf_counter() - t

    a, b = world.sample_surface(2048, seed=1), world.sample_surface(2048, seed=2)
    t = time.perf_counter()
    emd = emd_mm(a, b)
    emd_s = time.perf_counter() - t
    floors = [
        (chamfer_mm(e.clouds[-1], world_sample), emd_mm(e.clouds[-1], world_sample))
        for e, world_sample in _resampled_goals()
    ]

    print(f"grid {world.shape} cells of {world.h * 1000:.1f} mm")
    n = len(actions)
    print(f"pinch physics only     : {n / physics:6.1f} pinches/s ({1000 * physics / n:.1f} ms each)")
    print(f"30-pinch episode + obs : {episode:6.2f} s ({n / episode:.1f} pinches/s incl. 2048-pt clouds)")
    print(f"exact EMD, 2048 vs 2048: {emd_s:6.2f} s")
    print(
        f"sampling floor (two 2048-pt samplings of one surface): CD {np.mean([f[0] for f in floors]):.2f} mm,"
        f" EMD {np.mean([f[1] for f in floors]):.2f} mm  (EMD of the pair above: {emd:.2f} mm)"
    )


def _resampled_goals():
    for d in (0.08, 0.10, 0.12):
        from pinchbot.sim.demonstrator import Demonstrator

        w = ClayWorld()
        e = Demonstrator().demonstrate(0.06, d, seed=1, world=w)
        yield e, w.sample_surface(2048, seed=123)


def rotation_fidelity(angles=(10.0, 134.0, 246.0), dense: int = 200_000) -> None:
    """A demonstration replayed as is and with its actions rotated by each angle: CD [mm] between the
    rotated original and the rotated replay after every pinch (dense samples; the floor is printed).
    Actions whose rotated Rz falls in the wrist's gap are clipped, so those steps are approximate."""
    from pinchbot.data.augmentation import rotate_actions, rotate_cloud_np
    from pinchbot.frames import in_rz_gap
    from pinchbot.metrics import chamfer_distance

    acts = demonstrate(0.06, 0.10, seed=3, n_points=64).actions.astype(np.float64)

    def replay(actions):
        w = ClayWorld()
        w.reset(0.06)
        out = []
        for k, a in enumerate(actions):
            w.pinch(a)
            out.append(w.sample_surface(dense, seed=1000 + k))
        return out, w

    original, world = replay(acts)
    floor = chamfer_distance(world.sample_surface(dense, seed=1), world.sample_surface(dense, seed=2)) * 1000
    print(f"rotated replay of a {len(acts)}-pinch demonstration ({dense} points; floor {floor:.2f} mm CD):")
    for angle in angles:
        rotated, _ = replay(rotate_actions(acts, angle))
        cd = [chamfer_distance(rotate_cloud_np(a, angle), b) * 1000 for a, b in zip(original, rotated)]
        gap = in_rz_gap(acts[:, 5] + angle)
        exact = int(np.argmax(gap)) if gap.any() else len(acts)
        print(
            f"  {angle:5.0f} deg: CD per step max {max(cd):.2f} mm (first {exact} pinches, exactly rotated:"
            f" max {max(cd[:exact], default=float('nan')):.2f} mm), after the last pinch {cd[-1]:.2f} mm"
        )


if __name__ == "__main__":
    main()
    if "--rotation" in sys.argv[1:]:
        rotation_fidelity()
