"""Simulator speed: pinches/s with 2048-point observations on two mixes of pinches, the numba compile
time, exact EMD, and the sampling floor.

The two mixes: the demonstrator's pinches (a seeded demonstration's first 30 actions replayed in a
``ClayWorld``, a 2048-point cloud after each), and random in-window pinches (deeper, tilted,
anywhere on the wall; ``random_pinch_actions``) stepped through ``gym.make("PinchPot-v0")``, which
also samples 2048 points and scores them against the goal after each pinch.

Run: .venv/bin/python benchmarks/bench_sim.py              (figures of this checkout)
     .venv/bin/python benchmarks/bench_sim.py --baseline REV [--rounds 3 --repeats 3]
         (this checkout against git revision REV of the package, in alternating subprocesses on the
         same machine: medians, ratios, the load average; first-pinch times with an empty numba cache
         (compile) and with a filled one)
     .venv/bin/python benchmarks/bench_sim.py --rotation   (also: how rotation-equivariant the clay is)
The machine may be shared: compare in one run (--baseline), not against figures from another time.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

N_PINCHES = 30
N_OBS_POINTS = 2048


def random_pinch_actions(rng: np.random.Generator, n: int, height_m: float = 0.06) -> np.ndarray:
    """n random in-window pinches (n, 8) on a cylinder of ``height_m``: anywhere from 0.3 to 1.4
    cylinder radii from the axis, 1-5 cm above the stage, Rx -10..40 deg, Ry -10..10 deg, Rz about
    tangential (+-20 deg), d 6-20 mm, gamma -1 (never stop)."""
    from pinchbot.frames import STAGE_CENTER_XY_M, STAGE_TOP_Z_M
    from pinchbot.sim.world import SimConfig, cylinder_radius_m

    r0 = cylinder_radius_m(height_m, SimConfig().volume_m3)
    phi = rng.uniform(0, 2 * np.pi, n)
    r = rng.uniform(0.3, 1.4, n) * r0
    return np.stack(
        [
            STAGE_CENTER_XY_M[0] + r * np.cos(phi),
            STAGE_CENTER_XY_M[1] + r * np.sin(phi),
            STAGE_TOP_Z_M + rng.uniform(0.01, 0.05, n),
            rng.uniform(-10, 40, n),
            rng.uniform(-10, 10, n),
            np.rad2deg(phi) + 90 + rng.normal(0, 20, n),
            rng.uniform(0.006, 0.02, n),
            np.full(n, -1.0),
        ],
        axis=-1,
    )


def _timed(fn) -> tuple[float, float]:
    """(wall s, process CPU s) of fn()."""
    w, c = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w, time.process_time() - c


def measure(repeats: int) -> dict:
    """Times [s] of the pinchbot on sys.path: the first pinch of the process (numba compile or cache
    load), then ``repeats`` times each: 30 demonstrator pinches without / with observations, and 30
    random pinches through PinchPot-v0. Each entry is a list of (wall, cpu) pairs."""
    import gymnasium as gym

    import pinchbot  # noqa: F401  (registers PinchPot-v0)
    from pinchbot.sim.demonstrator import demonstrate
    from pinchbot.sim.world import ClayWorld

    rand = random_pinch_actions(np.random.default_rng(0), N_PINCHES)
    world = ClayWorld()
    world.reset(0.06)
    first = _timed(lambda: (world.pinch(rand[0]), world.sample_surface(64)))
    ep = demonstrate(0.06, 0.10, seed=0, n_points=64)
    demo = np.concatenate([ep.actions, ep.actions[: max(0, N_PINCHES - ep.length)]])[:N_PINCHES]
    env = gym.make("PinchPot-v0")
    env.reset(seed=0)  # builds and caches the goal (a demonstration) outside the timing

    def physics():
        world.reset(0.06)
        for a in demo:
            world.pinch(a)

    def with_obs():
        world.reset(0.06)
        world.sample_surface(N_OBS_POINTS)
        for a in demo:
            world.pinch(a)
            world.sample_surface(N_OBS_POINTS)

    def env_steps():
        for a in rand:
            env.step(a)

    out = {"first_pinch": [first], "physics": [], "demo_obs": [], "random_env": []}
    for _ in range(repeats):
        out["physics"].append(_timed(physics))
        out["demo_obs"].append(_timed(with_obs))
        env.reset(seed=0)
        out["random_env"].append(_timed(env_steps))
    return out


def _child(package_dir: Path, repeats: int, cache_dir: str | None = None) -> dict:
    env = dict(os.environ, PYTHONPATH=str(package_dir))
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    cmd = [sys.executable, __file__, "--child", str(repeats)]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def compare(baseline_rev: str, rounds: int, repeats: int) -> None:
    """This checkout against ``baseline_rev``, alternating subprocesses; prints medians and ratios."""
    here = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory(prefix="bench_sim_") as tmp:
        base = Path(tmp) / "baseline"
        base.mkdir()
        archive = subprocess.run(
            ["git", "-C", str(here), "archive", baseline_rev, "pinchbot"], capture_output=True, check=True
        ).stdout
        subprocess.run(["tar", "-x", "-C", str(base)], input=archive, check=True)
        pkgs = {"baseline": base, "this": here}
        cold = {}
        for name, path in pkgs.items():  # empty numba caches: the first pinch compiles
            with tempfile.TemporaryDirectory(prefix="numba_cold_") as cache:
                cold[name] = _child(path, 0, cache)["first_pinch"][0][0]
        runs = {name: [] for name in pkgs}
        loads = [os.getloadavg()[0]]
        for r in range(rounds):
            for name in list(pkgs)[:: 1 if r % 2 == 0 else -1]:
                runs[name].append(_child(pkgs[name], repeats))
                loads.append(os.getloadavg()[0])
    print(f"baseline {baseline_rev} vs this checkout: {rounds} alternating rounds x {repeats} repeats")
    print(f"load average (1 min) during the run: {min(loads):.1f}-{max(loads):.1f} on {os.cpu_count()} cores")
    print("first pinch of a process [s]: empty numba cache (compile) / filled cache")
    for name in pkgs:
        warm = np.median([run["first_pinch"][0][0] for run in runs[name]])
        print(f"  {name:8s}: {cold[name]:6.2f} / {warm:5.2f}")
    rows = [
        ("physics", "demonstrator pinches, physics only"),
        ("demo_obs", "demonstrator pinches + 2048-pt obs"),
        ("random_env", "random pinches, PinchPot-v0 step"),
    ]
    head = "pinches/s (median; wall, and per CPU-second)"
    print(f"{head:44s} {'baseline':>17s} {'this':>17s} {'ratio':>12s}")
    for key, label in rows:
        rate = {}
        for name in pkgs:
            times = np.array([t for run in runs[name] for t in run[key]])
            rate[name] = N_PINCHES / np.median(times, axis=0)
        b, t = rate["baseline"], rate["this"]
        print(
            f"  {label:42s} {b[0]:7.1f} ({b[1]:6.1f}) {t[0]:7.1f} ({t[1]:6.1f})"
            f" {t[0] / b[0]:5.2f}x ({t[1] / b[1]:4.2f}x)"
        )


def main() -> None:
    from pinchbot.metrics import chamfer_mm, emd_mm
    from pinchbot.sim.demonstrator import demonstrate
    from pinchbot.sim.world import ClayWorld

    m = measure(repeats=3)
    world = ClayWorld()  # the EMD pair: two samplings of the bowl after the 30 demonstrator pinches
    world.reset(0.06)
    ep = demonstrate(0.06, 0.10, seed=0, n_points=64)
    for a in np.concatenate([ep.actions, ep.actions[: max(0, N_PINCHES - ep.length)]])[:N_PINCHES]:
        world.pinch(a)
    a, b = world.sample_surface(2048, seed=1), world.sample_surface(2048, seed=2)
    t = time.perf_counter()
    emd = emd_mm(a, b)
    emd_s = time.perf_counter() - t
    floors = [
        (chamfer_mm(e.clouds[-1], world_sample), emd_mm(e.clouds[-1], world_sample))
        for e, world_sample in _resampled_goals()
    ]

    def rate(key):
        return N_PINCHES / np.median([w for w, _ in m[key]])

    print(f"grid {world.shape} cells of {world.h * 1000:.1f} mm; load average {os.getloadavg()[0]:.1f}")
    print(f"first pinch of the process (numba cache load or compile): {m['first_pinch'][0][0]:.2f} s")
    physics = rate("physics")
    print(f"pinch physics only           : {physics:6.1f} pinches/s ({1000 / physics:.1f} ms each)")
    print(f"demonstrator pinches + obs   : {rate('demo_obs'):6.1f} pinches/s (incl. 2048-pt clouds)")
    print(f"random pinches, PinchPot-v0  : {rate('random_env'):6.1f} pinches/s (incl. 2048-pt clouds and CD)")
    print(f"exact EMD, 2048 vs 2048: {emd_s:6.2f} s")
    print(
        f"sampling floor (two 2048-pt samplings of one surface): CD {np.mean([f[0] for f in floors]):.2f} mm,"
        f" EMD {np.mean([f[1] for f in floors]):.2f} mm  (EMD of the pair above: {emd:.2f} mm)"
    )


def _resampled_goals():
    from pinchbot.sim.demonstrator import Demonstrator
    from pinchbot.sim.world import ClayWorld

    for d in (0.08, 0.10, 0.12):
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
    from pinchbot.sim.demonstrator import demonstrate
    from pinchbot.sim.world import ClayWorld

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
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", metavar="REV", help="compare with the package at this git revision")
    parser.add_argument("--rounds", type=int, default=3, help="alternating subprocess rounds (--baseline)")
    parser.add_argument("--repeats", type=int, default=3, help="repeats per subprocess (--baseline)")
    parser.add_argument("--rotation", action="store_true", help="also measure rotation fidelity")
    parser.add_argument("--child", type=int, metavar="REPEATS", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child is not None:
        print(json.dumps(measure(args.child)))
    elif args.baseline:
        compare(args.baseline, args.rounds, args.repeats)
    else:
        main()
    if args.rotation:
        rotation_fidelity()
