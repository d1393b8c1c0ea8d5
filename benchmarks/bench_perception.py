"""Perception speed: render + fuse five 640x480 RGB-D frames per observation, split by stage.

For clay states along a 10 cm demonstration (cylinder, after 8 and 16 pinches, final) it times,
interleaved in one process so machine load hits all alike:

* oracle observation: 2048 area-uniform samples of the true surface (``ClayWorld.sample_surface``);
* camera observation: ``SimCameras.capture`` (render) + ``fuse_detailed`` (deproject, crop,
  outliers, ICP, downsample), per stage;
* one pinch of the simulator, to put both in the cost of a demonstration step.

Target (issue 14): <= 250 ms per camera observation on the 2-core machine, so that a camera-observed
demonstration costs at most twice an oracle one. The machine is shared: wall times grow with the
load, so the process CPU time of an observation is printed too (close to the wall time the same
work takes on an idle machine; Open3D's ray casting may use both cores, which counts twice), and the
ratios to the oracle observation measured in between.

Run: .venv/bin/python benchmarks/bench_perception.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from pinchbot.perception.pipeline import fuse_detailed
from pinchbot.perception.rig import default_rig
from pinchbot.sim.cameras import SimCameras
from pinchbot.sim.demonstrator import demonstrate
from pinchbot.sim.world import ClayWorld

STAGES = ("render", "deproject", "crop", "outliers", "icp", "downsample")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="observations timed per clay state")
    args = parser.parse_args()
    rig = default_rig()
    ep = demonstrate(0.06, 0.10, seed=0, n_points=64)
    world = ClayWorld()
    world.reset(0.06, seed=0)
    states, pinch_s = [("cylinder", world.get_state())], []
    for k, a in enumerate(ep.actions, start=1):
        t = time.perf_counter()
        world.pinch(a)
        pinch_s.append(time.perf_counter() - t)
        if k in (8, 16, ep.length):
            states.append((f"after {k} pinches", world.get_state()))
    cams = SimCameras(rig, seed=0)
    cams.capture(world)  # warm-up: the static stage renders are cached per camera pose
    rows, total = [], {s: [] for s in (*STAGES, "oracle", "camera", "camera_cpu", "oracle_cpu")}
    for name, state in states:
        world.set_state(state)
        for r in range(args.repeats):
            world._mesh = None  # the mesh is rebuilt after every pinch; time that in both
            t, c = time.perf_counter(), time.process_time()
            world.sample_surface(2048, seed=r)
            total["oracle"].append(time.perf_counter() - t)
            total["oracle_cpu"].append(time.process_time() - c)
            world._mesh = None
            t, c = time.perf_counter(), time.process_time()
            frames = cams.capture(world)
            t_render = time.perf_counter() - t
            fusion = fuse_detailed(frames, rig, seed=r)
            t_all = time.perf_counter() - t
            total["camera_cpu"].append(time.process_time() - c)
            total["render"].append(t_render)
            for s in STAGES[1:]:
                total[s].append(fusion.timings_s.get(s, 0.0))
            total["camera"].append(t_all)
        n = sum(len(c.points_m) for c in fusion.clouds.values())
        rows.append(
            f"  {name:<18} {n:>6} clay points, "
            f"camera obs {np.median(total['camera'][-args.repeats :]) * 1e3:6.1f} ms"
        )
    med = {k: float(np.median(v)) * 1e3 for k, v in total.items()}
    pinch_ms = float(np.median(pinch_s)) * 1e3
    print(f"perception benchmark: {len(states)} clay states x {args.repeats} observations, 5 cameras 640x480")
    print("\n".join(rows))
    print("per stage (median ms): " + ", ".join(f"{s} {med[s]:.1f}" for s in STAGES))
    print(
        f"camera observation: {med['camera']:.1f} ms (target <= 250 ms)   "
        f"oracle observation: {med['oracle']:.1f} ms"
    )
    print(f"CPU time per observation: camera {med['camera_cpu']:.1f} ms, oracle {med['oracle_cpu']:.1f} ms")
    print(f"camera / oracle observation: {med['camera'] / med['oracle']:.1f}x")
    step_oracle, step_camera = pinch_ms + med["oracle"], pinch_ms + med["camera"]
    print(
        f"demonstration step (pinch {pinch_ms:.0f} ms + observation): oracle {step_oracle:.0f} ms, "
        f"camera {step_camera:.0f} ms, ratio {step_camera / step_oracle:.2f}x (target <= 2x)"
    )


if __name__ == "__main__":
    main()
