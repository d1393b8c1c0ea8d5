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

``--baseline DIR`` compares against another version of the package (DIR holds its ``pinchbot/``,
e.g. ``git worktree add /tmp/base main``): the same observations run in two worker processes, one
per version, strictly alternating, so load changes hit both alike; it prints both and the ratio.

Run: .venv/bin/python benchmarks/bench_perception.py [--repeats 5] [--baseline DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

STAGES = ("render", "deproject", "crop", "outliers", "icp", "downsample")
KEYS = (*STAGES, "oracle", "camera", "camera_cpu", "render_cpu", "oracle_cpu")


class Bench:
    """The clay states and one timed (oracle, camera) observation pair of a state."""

    def __init__(self):
        from pinchbot.perception.rig import default_rig
        from pinchbot.sim.cameras import SimCameras
        from pinchbot.sim.demonstrator import demonstrate
        from pinchbot.sim.world import ClayWorld

        self.rig = default_rig()
        ep = demonstrate(0.06, 0.10, seed=0, n_points=64)
        self.world = ClayWorld()
        self.world.reset(0.06, seed=0)
        self.states, self.pinch_s = [("cylinder", self.world.get_state())], []
        for k, a in enumerate(ep.actions, start=1):
            t = time.perf_counter()
            self.world.pinch(a)
            self.pinch_s.append(time.perf_counter() - t)
            if k in (8, 16, ep.length):
                self.states.append((f"after {k} pinches", self.world.get_state()))
        self.cams = SimCameras(self.rig, seed=0)
        self.observe(0, 0)  # warm-up: static stage renders are cached per camera pose, kernels compiled

    def observe(self, i: int, r: int) -> dict:
        """Seconds per stage of one oracle and one camera observation of state ``i`` (seed ``r``)."""
        from pinchbot.perception.pipeline import fuse_detailed

        world = self.world
        world.set_state(self.states[i][1])
        out = {}
        world._mesh = None  # the mesh is rebuilt after every pinch; time that in both
        t, c = time.perf_counter(), time.process_time()
        world.sample_surface(2048, seed=r)
        out["oracle"], out["oracle_cpu"] = time.perf_counter() - t, time.process_time() - c
        world._mesh = None
        t, c = time.perf_counter(), time.process_time()
        frames = self.cams.capture(world)
        out["render"], out["render_cpu"] = time.perf_counter() - t, time.process_time() - c
        fusion = fuse_detailed(frames, self.rig, seed=r)
        out["camera"], out["camera_cpu"] = time.perf_counter() - t, time.process_time() - c
        for s in STAGES[1:]:
            out[s] = fusion.timings_s.get(s, 0.0)
        out["points"] = sum(len(c.points_m) for c in fusion.clouds.values())
        return out


def report(label: str, results: list[list[dict]], names: list[str], pinch_ms: float) -> dict:
    """Print one version's medians; returns them (ms)."""
    flat = [x for per_state in results for x in per_state]
    med = {k: float(np.median([x[k] for x in flat])) * 1e3 for k in KEYS}
    print(f"{label}: {len(names)} clay states x {len(results[0])} observations, 5 cameras 640x480")
    for name, per_state in zip(names, results):
        ms = np.median([x["camera"] for x in per_state]) * 1e3
        print(f"  {name:<18} {per_state[0]['points']:>6} clay points, camera obs {ms:6.1f} ms")
    print("  per stage (median ms): " + ", ".join(f"{s} {med[s]:.1f}" for s in STAGES))
    print(
        f"  camera observation: {med['camera']:.1f} ms (target <= 250 ms)   "
        f"oracle observation: {med['oracle']:.1f} ms"
    )
    print(
        f"  CPU time per observation: camera {med['camera_cpu']:.1f} ms (render {med['render_cpu']:.1f}), "
        f"oracle {med['oracle_cpu']:.1f} ms"
    )
    print(f"  camera / oracle observation: {med['camera'] / med['oracle']:.1f}x")
    step_oracle, step_camera = pinch_ms + med["oracle"], pinch_ms + med["camera"]
    print(
        f"  demonstration step (pinch {pinch_ms:.0f} ms + observation): oracle {step_oracle:.0f} ms, "
        f"camera {step_camera:.0f} ms, ratio {step_camera / step_oracle:.2f}x (target <= 2x)"
    )
    return med


def child() -> None:
    """Worker of ``--baseline``: prepares the states, then answers "i r" lines with JSON timings."""
    bench = Bench()
    print(json.dumps({"names": [n for n, _ in bench.states], "pinch_s": bench.pinch_s}), flush=True)
    for line in sys.stdin:
        i, r = map(int, line.split())
        print(json.dumps(bench.observe(i, r)), flush=True)


def compare(baseline: Path, repeats: int) -> None:
    if not (baseline / "pinchbot").is_dir():
        raise SystemExit(f"--baseline {baseline}: no pinchbot/ package there")
    here = Path(__file__).resolve().parents[1]
    procs = {}
    for label, root in (("baseline", baseline.resolve()), ("this tree", here)):
        env = {**os.environ, "PYTHONPATH": str(root)}
        procs[label] = subprocess.Popen(
            [sys.executable, __file__, "--child"], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
            env=env,
        )  # fmt: skip
    heads = {k: json.loads(p.stdout.readline()) for k, p in procs.items()}
    names = heads["this tree"]["names"]
    results = {k: [[] for _ in names] for k in procs}
    for i in range(len(names)):
        for r in range(repeats):
            for k, p in procs.items():  # strictly alternating
                p.stdin.write(f"{i} {r}\n")
                p.stdin.flush()
                results[k][i].append(json.loads(p.stdout.readline()))
    for p in procs.values():
        p.stdin.close()
        p.wait()
    pinch_ms = float(np.median(heads["this tree"]["pinch_s"])) * 1e3
    med = {k: report(f"{k} ({'--baseline ' + str(baseline) if k == 'baseline' else here})", results[k], names,
                     pinch_ms) for k in procs}  # fmt: skip
    b, n = med["baseline"], med["this tree"]
    print(
        f"this tree / baseline: camera observation wall {n['camera'] / b['camera']:.2f}x, "
        f"CPU {n['camera_cpu'] / b['camera_cpu']:.2f}x (render {n['render_cpu'] / b['render_cpu']:.2f}x); "
        + ", ".join(f"{s} {n[s] / b[s]:.2f}x" for s in STAGES if b[s] > 0)
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="observations timed per clay state")
    parser.add_argument("--baseline", type=Path, help="a folder with another version's pinchbot/ to compare")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        return child()
    if args.baseline is not None:
        return compare(args.baseline, args.repeats)
    bench = Bench()
    names = [n for n, _ in bench.states]
    results = [[bench.observe(i, r) for r in range(args.repeats)] for i in range(len(names))]
    report("perception benchmark", results, names, float(np.median(bench.pinch_s)) * 1e3)


if __name__ == "__main__":
    main()
