"""MPM clay speed and agreement: substeps/s and s/pinch at each resolution, the voxel clay's pinches/s
on the same pinch, CD between them, and MPM's own resolution floor, in one run.

The pinch: the first pinch of demonstration seed 0 (a 6 cm cylinder, 10 cm bowl), the ``base`` case
of ``pinchbot sim compare``. For each MPM grid spacing: particles, substeps, seconds (after a
warm-up that compiles the kernels), dense CD (8192 points) to the voxel result and to the finest
MPM result (the resolution floor: how far MPM's answer still moves with its own resolution).

Run: .venv/bin/python benchmarks/bench_mpm.py [--backend newton|own] [--device cpu|cuda]
     [--cells-mm 8,6,5,4] [--mach 0.03] [--voxel-push 4,5] [--json out.json]
--backend newton (default): NVIDIA Newton's implicit MPM (the [mpm] extra), Warp kernels on --device
cpu or cuda; its first run compiles Warp's kernels (minutes on CPU; cached in ~/.cache/warp), the
compile / warm-up time is printed. --backend own: the package's serial numba MLS-MPM, cpu only.
The machine may be shared: the ratios are measured in one process; the load average is printed.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cells-mm", default="8,6,5,4", help="MPM grid spacings in mm, coarse to fine")
    p.add_argument("--backend", choices=("newton", "own"), default="newton", help="MPM engine (newton)")
    p.add_argument("--mach", type=float, default=0.03, help="own backend: finger speed / wave speed (0.03)")
    p.add_argument("--device", default="cpu", help="cpu or cuda (newton backend; own runs on cpu only)")
    p.add_argument("--dense", type=int, default=8192, help="dense sample size for CD")
    p.add_argument(
        "--voxel-push",
        default="",
        help="also the dense CD to each MPM result of the voxel clay at these max_push_cells (e.g. 4,5)",
    )
    p.add_argument("--json", help="also write the figures to this JSON file")
    args = p.parse_args()
    if args.backend == "own" and args.device != "cpu":
        p.error(f"--device {args.device}: the own backend's kernels are serial numba CPU kernels; use cpu")
    if args.device != "cpu" and not args.device.startswith("cuda"):
        p.error(f"--device must be cpu or cuda[:N], got {args.device!r}")
    cells = sorted((float(c) / 1000 for c in args.cells_mm.split(",")), reverse=True)

    from pinchbot.metrics import SAMPLING_FLOOR_MM, chamfer_mm
    from pinchbot.sim.mpm.compare import default_cases, make_mpm_clay
    from pinchbot.sim.mpm.mls_mpm import MPMConfig
    from pinchbot.sim.mpm.newton_mpm import NewtonMPMConfig
    from pinchbot.sim.world import ClayWorld, SimConfig

    def config(cell_m, **kw):
        if args.backend == "own":
            return MPMConfig(cell_m=cell_m, mach=kw.get("mach", args.mach))
        return NewtonMPMConfig(cell_m=cell_m, device=args.device)

    case = default_cases("quick")[0]
    action = case.actions[0]

    # Voxel clay: the same pinch from a fresh cylinder, many times (reset excluded).
    w = ClayWorld()
    w.reset(case.height_m)
    w.pinch(action)  # compile
    times = []
    for _ in range(20):
        w.reset(case.height_m)
        t0 = time.perf_counter()
        w.pinch(action)
        times.append(time.perf_counter() - t0)
    voxel_s = float(np.median(times))
    voxel_dense = w.sample_surface(args.dense, seed=1)
    pushes = [int(v) for v in args.voxel_push.split(",") if v.strip()]
    push_dense = {}
    for push in pushes:
        wp = ClayWorld(SimConfig(max_push_cells=push))
        wp.reset(case.height_m)
        wp.pinch(action)
        push_dense[push] = wp.sample_surface(args.dense, seed=1)

    # Warm-up: compile the MPM kernels on a tiny run (a pinch at 10 mm).
    t0 = time.perf_counter()
    m = make_mpm_clay(config(0.01, mach=0.2))
    m.reset(case.height_m)
    m.pinch(action)
    compile_s = time.perf_counter() - t0

    rows, clouds = [], {}
    for cell in cells:
        m = make_mpm_clay(config(cell))
        m.reset(case.height_m)
        t0 = time.perf_counter()
        info = m.pinch(action)
        seconds = time.perf_counter() - t0
        clouds[cell] = m.sample_surface(args.dense, seed=1)
        rows.append(
            {
                "cell_mm": 1000 * cell,
                "particles": m.n_particles,
                "substeps": info["substeps"],
                "seconds_per_pinch": seconds,
                "substeps_per_s": info["substeps"] / seconds,
                "volume_change_pct": 100
                * info["volume_change_m3"]
                / (m.volume_m3() - info["volume_change_m3"]),
                "cd_dense_to_voxel_mm": chamfer_mm(clouds[cell], voxel_dense),
                "speedup_voxel": seconds / voxel_s,
            }
        )
        for push in pushes:
            rows[-1][f"cd_dense_to_voxel_push{push}_mm"] = chamfer_mm(clouds[cell], push_dense[push])
        print(
            f"MPM {1000 * cell:.1f} mm: {m.n_particles} particles, {info['substeps']} substeps, "
            f"{seconds:.1f} s/pinch ({info['substeps'] / seconds:.3g} substeps/s), "
            f"dense CD to voxel {rows[-1]['cd_dense_to_voxel_mm']:.2f} mm",
            flush=True,
        )
    finest = cells[-1]
    for row, cell in zip(rows, cells):
        row["cd_dense_to_finest_mpm_mm"] = chamfer_mm(clouds[cell], clouds[finest]) if cell != finest else 0.0
    load = os.getloadavg()
    print(
        f"\nvoxel clay: {voxel_s * 1000:.1f} ms/pinch ({1 / voxel_s:.1f} pinches/s); "
        f"MPM ({args.backend}, {args.device}) compile and warm-up {compile_s:.1f} s"
    )
    print(
        f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; "
        f"sampling floor {SAMPLING_FLOOR_MM['cd']} mm CD"
    )
    print(
        "| MPM cell mm | particles | substeps | s/pinch | substeps/s | CD to voxel mm "
        "| CD to finest MPM mm | x voxel |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['cell_mm']:.1f} | {r['particles']} | {r['substeps']} | {r['seconds_per_pinch']:.1f} | "
            f"{r['substeps_per_s']:.3g} | {r['cd_dense_to_voxel_mm']:.2f} | "
            f"{r['cd_dense_to_finest_mpm_mm']:.2f} | {r['speedup_voxel']:.0f} |"
        )
    for push in pushes:
        cds = ", ".join(f"{r['cell_mm']:.0f} mm: {r[f'cd_dense_to_voxel_push{push}_mm']:.2f}" for r in rows)
        print(f"voxel clay with max_push_cells={push}: dense CD to MPM [mm] {cds}")
    if len(rows) >= 2:
        ref = rows[-2]
        print(
            f"\nOne pinch in the voxel clay lands {ref['cd_dense_to_voxel_mm']:.1f} mm CD from MPM's at "
            f"{ref['cell_mm']:.0f} mm (MPM's own resolution floor: "
            f"{ref['cd_dense_to_finest_mpm_mm']:.1f} mm, {ref['cell_mm']:.0f} vs "
            f"{rows[-1]['cell_mm']:.0f} mm); "
            f"the voxel clay is {ref['speedup_voxel']:.0f} times faster."
        )
    if args.json:
        from pinchbot.utils.io import atomic_write_json

        atomic_write_json(
            args.json,
            {
                "backend": args.backend,
                "device": args.device,
                "voxel_seconds_per_pinch": voxel_s,
                "compile_s": compile_s,
                "rows": rows,
                "load": load,
            },
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
