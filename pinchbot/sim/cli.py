"""Sub-commands of the simulator: ``collect`` (demonstrations), ``render`` (pictures), ``compare`` and
``calibrate`` (the voxel clay against the MPM continuum)."""

from __future__ import annotations

from pathlib import Path

from pinchbot.utils.units import cm_list_to_m


def register(sub) -> None:
    p = sub.add_parser(
        "collect",
        help="run the scripted demonstrator and store the episodes (zarr)",
        description="Run the scripted demonstrator in the clay simulator and write the episodes to a zarr "
        "episode store. Every finished episode is committed: an interrupted collect keeps them, and running "
        "the same command again resumes it (the result is the same store as an uninterrupted run). Episode i "
        "uses seed S+i; its diameter and height cycle through --diameters-cm / --heights-cm, or are drawn "
        "uniformly (seeded). --overwrite replaces only an episode store, never a folder with other files.",
    )
    p.add_argument("--episodes", type=int, required=True, help="number of demonstrations")
    p.add_argument("--out", required=True, help="output store, e.g. demos.zarr")
    p.add_argument("--seed", type=int, default=0, help="seed of the first episode (default 0)")
    p.add_argument(
        "--diameters-cm",
        "--diameters",
        dest="diameters_cm",
        help="bowl diameters in cm (7-12), comma-separated (default: uniform 7-12 cm)",
    )
    p.add_argument(
        "--heights-cm",
        "--heights",
        dest="heights_cm",
        help="initial cylinder heights in cm (5-8), comma-separated (default: uniform 5-8 cm)",
    )
    p.add_argument("--workers", type=int, default=1, help="parallel processes, >= 1 (default 1)")
    p.add_argument(
        "--executor",
        choices=("local", "ray"),
        default="local",
        help="where demonstrations run: local processes (--workers) or a Ray cluster (default local; "
        "ray needs pip install 'pinchbot[ray]'; its workers default to the cluster's CPUs)",
    )
    p.add_argument(
        "--address", help="Ray cluster to join (e.g. auto, ray://head:10001; default: a local Ray instance)"
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing store")
    p.add_argument(
        "--observation",
        choices=("oracle", "cameras"),
        default="oracle",
        help="store samples of the true clay surface (oracle, default) or what the five simulated RGB-D "
        "cameras see, fused (cameras; same actions, ~4x slower)",
    )
    p.add_argument("--rig", help="camera rig file for --observation cameras (default: the packaged rig)")
    p.add_argument(
        "--frames-out",
        help="with --observation cameras: also keep the raw RGB-D frames (PNG) in this folder, one "
        "recorded-frames folder per episode (replay them with `pinchbot perceive`)",
    )
    p.set_defaults(func=_collect)

    r = sub.add_parser(
        "render",
        help="PNG views of a clay state or a filmstrip of an episode",
        description="Render a cloud (.npy (N, 3) [m] or .ply) as a few views, or episode K of a store as a "
        "filmstrip of its pinches. Without input, renders a fresh demonstrator bowl.",
    )
    r.add_argument("source", nargs="?", help="cloud file or episode store (default: a new demonstration)")
    r.add_argument("--episode", type=int, default=0, help="episode index in a store (default 0)")
    r.add_argument("--out", default="render", help="output folder (default ./render)")
    r.add_argument(
        "--diameter-cm",
        "--diameter",
        dest="diameter_cm",
        type=float,
        default=10.0,
        help="bowl diameter in cm for a new demonstration (default 10)",
    )
    r.add_argument(
        "--height-cm",
        "--height",
        dest="height_cm",
        type=float,
        default=6.0,
        help="cylinder height in cm for a new demonstration (default 6)",
    )
    r.add_argument("--seed", type=int, default=0)
    r.set_defaults(func=_render)

    sim = sub.add_parser(
        "sim",
        help="the voxel clay against an MPM continuum: `sim compare`, `sim calibrate`",
        description="Cross-checks of the voxel clay against an elastoplastic MPM continuum (docs/mpm.md).",
    )
    sim_sub = sim.add_subparsers(dest="sim_command", metavar="SIM_COMMAND", required=True)
    c = sim_sub.add_parser(
        "compare",
        help="the voxel clay against an elastoplastic MPM continuum (same pinches, both backends)",
        description="Run single pinches (a demonstration's first pinch varied in d, Rx, z, position) and a "
        "short sequence (its first 3 pinches) in the voxel clay and in the MPM clay (docs/mpm.md); report "
        "CD / EMD between their results, wall thickness and height changes and volume, per case and "
        "summarised (compare.json), cross-sections side by side (compare.png) and the clouds (clouds.npz, "
        "read by `pinchbot sim calibrate`). MPM is slow on CPU: minutes per pinch at 5 mm; Warp compiles "
        "the newton backend's kernels on first use (minutes, cached in ~/.cache/warp).",
    )
    c.add_argument("--out", required=True, help="output folder")
    c.add_argument(
        "--cases",
        choices=("quick", "single", "sequence", "all"),
        default="all",
        help="which cases (default all)",
    )
    c.add_argument(
        "--backend",
        choices=("newton", "own"),
        default="newton",
        help="MPM engine: newton (NVIDIA Newton's implicit MPM, the [mpm] extra; default) or own (the "
        "package's explicit MLS-MPM, the reference implementation)",
    )
    c.add_argument("--device", default="cpu", help="newton backend: Warp device, cpu or cuda (default cpu)")
    c.add_argument("--cell-mm", type=float, default=5.0, help="MPM grid spacing in mm (2-10, default 5)")
    c.add_argument(
        "--mach",
        type=float,
        default=0.03,
        help="own backend: finger speed / wave speed (default 0.03, quasi-static; larger is faster and less "
        "accurate)",
    )
    c.add_argument("--height-cm", type=float, default=6.0, help="cylinder height in cm (default 6)")
    c.add_argument("--dense", type=int, default=8192, help="dense sample size for CD (default 8192)")
    c.add_argument("--seed", type=int, default=0, help="demonstration and sampling seed (default 0)")
    c.add_argument("--overwrite", action="store_true", help="replace an earlier comparison folder")
    c.set_defaults(func=_compare)

    k = sim_sub.add_parser(
        "calibrate",
        help="fit the voxel clay's free parameters to a `sim compare` run's MPM results",
        description="Grid-search the voxel clay's push distance (sim.max_push_cells) against the MPM results "
        "of a `pinchbot sim compare` folder: fitted on its train cases, checked on its test cases; prints "
        "the before/after table and writes calibrate.json into the folder.",
    )
    k.add_argument("folder", help="a `pinchbot sim compare` output folder")
    k.set_defaults(func=_calibrate)

    v = sub.add_parser(
        "view",
        help="Rerun recording (.rrd) of an episode's or a recording's camera images and clouds",
        description="Write a Rerun file (open it with `rerun FILE.rrd`) with the five camera images, the "
        "per-camera and fused clouds and the gripper's pinch pose over time, for a recorded-frames folder or "
        "episode K of an episode store (its states re-simulated and seen by the simulated cameras); "
        "--png keeps PNG renders.",
    )
    v.add_argument("source", help="recorded-frames folder or episode store (.zarr)")
    v.add_argument("--out", required=True, help="output .rrd file")
    v.add_argument("--rig", help="rig file (default: the recording's, or the packaged rig)")
    v.add_argument("--episode", type=int, default=0, help="episode index in a store (default 0)")
    v.add_argument("--png", help="also write one PNG per observation into this folder")
    v.add_argument("--frames-out", help="also save the simulated frames as a recorded-frames folder")
    v.add_argument("--max-steps", type=int, help="only the first N observations")
    v.set_defaults(func=_view)


def _collect(args) -> int:
    from pinchbot.sim.collect import collect_demonstrations
    from pinchbot.utils.executor import make_executor

    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    if args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    executor = make_executor(args.executor, args.workers, args.address)
    path = collect_demonstrations(
        args.out,
        args.episodes,
        args.seed,
        cm_list_to_m(args.diameters_cm, "--diameters-cm"),
        cm_list_to_m(args.heights_cm, "--heights-cm"),
        workers=args.workers,
        overwrite=args.overwrite,
        executor=executor,
        observation=args.observation,
        rig=args.rig,
        frames_dir=args.frames_out,
    )
    print(f"wrote {args.episodes} episodes ({args.observation} observations) to {path}")
    return 0


def _render(args) -> int:
    import numpy as np

    from pinchbot.sim.render import render_filmstrip, render_views

    out = Path(args.out)
    if args.source is None:
        from pinchbot.sim.demonstrator import demonstrate

        ep = demonstrate(args.height_cm / 100, args.diameter_cm / 100, args.seed)
    elif Path(args.source).suffix in (".npy", ".ply"):
        from pinchbot.utils.io import load_cloud

        cloud = load_cloud(args.source)
        print(render_views(cloud, out / f"{Path(args.source).stem}.png", Path(args.source).stem))
        return 0
    else:
        from pinchbot.data.store import EpisodeStore

        store = EpisodeStore(args.source)
        if not 0 <= args.episode < len(store):
            raise ValueError(f"--episode {args.episode} out of range: the store has {len(store)} episodes")
        ep = store.episode(args.episode)
    name = f"bowl_{ep.goal_diameter_m * 100:.0f}cm_seed{ep.seed}"
    titles = ["start"] + [f"after pinch {i + 1}" for i in range(ep.length)]
    print(render_views(ep.clouds[-1], out / f"{name}_final.png", f"{ep.goal_diameter_m * 100:.0f} cm bowl"))
    print(render_filmstrip(ep.clouds, out / f"{name}_filmstrip.png", titles))
    np.save(out / f"{name}_final.npy", ep.clouds[-1])
    return 0


COMPARE_MARKER = ("compare.json", {"format": "pinchbot-mpm-compare"})


def _compare(args) -> int:
    from pinchbot.sim.mpm.compare import compare, comparison_figure, default_cases, save_results
    from pinchbot.sim.mpm.mls_mpm import MPMConfig
    from pinchbot.sim.mpm.newton_mpm import NewtonMPMConfig, import_newton
    from pinchbot.utils.io import atomic_write_json, prepare_output

    if args.dense < 1:
        raise ValueError(f"--dense must be >= 1, got {args.dense}")
    if args.backend == "own":
        if args.device != "cpu":
            raise ValueError(f"--device {args.device}: the own backend's kernels run on the CPU only")
        config = MPMConfig(cell_m=args.cell_mm / 1000, mach=args.mach)
    else:
        try:
            import_newton()
        except ImportError as e:  # the [mpm] extra: one sentence naming it
            raise ValueError(str(e)) from None
        config = NewtonMPMConfig(cell_m=args.cell_mm / 1000, device=args.device)
    out = Path(args.out)
    prepare_output(out, overwrite=args.overwrite, marker=COMPARE_MARKER)
    cases = default_cases(args.cases, args.height_cm / 100, args.seed)
    report, results = compare(cases, config, n_dense=args.dense, seed=args.seed)
    out.mkdir(parents=True, exist_ok=True)
    save_results(results, out / "clouds.npz")
    comparison_figure(results, out / "compare.png", ("voxel clay", f"MPM ({report['mpm_backend']})"))
    atomic_write_json(out / "compare.json", report)
    s = report["summary"]
    print(
        f"{len(cases)} cases, MPM ({report['mpm_backend']}) {report['mpm_cell_mm']:.1f} mm vs voxel "
        f"{report['voxel_cell_mm']:.1f} mm: "
        f"CD {s['cd_mm_mean']:.2f} mm mean ({s['cd_mm_max']:.2f} max), EMD {s['emd_mm_mean']:.2f} mm, "
        f"dense CD {s['cd_dense_mm_mean']:.2f} mm; "
        f"MPM volume change <= {s['mpm_volume_change_pct_max']:.2f} %; voxel {s['speedup']:.0f}x faster"
    )
    print(f"wrote {out / 'compare.json'}, {out / 'compare.png'}, {out / 'clouds.npz'}")
    return 0


def _calibrate(args) -> int:
    from pinchbot.sim.mpm.calibrate import calibrate_push, format_table
    from pinchbot.utils.io import atomic_write_json, read_json

    folder = Path(args.folder)
    if not (folder / "compare.json").is_file() or not (folder / "clouds.npz").is_file():
        raise FileNotFoundError(
            f"{folder}: not a `pinchbot sim compare` folder (no compare.json / clouds.npz)"
        )
    result = calibrate_push(read_json(folder / "compare.json"), folder / "clouds.npz")
    print(format_table(result))
    atomic_write_json(folder / "calibrate.json", result)
    print(f"wrote {folder / 'calibrate.json'}")
    return 0


def _view(args) -> int:
    """Recorded frames as they are; a stored episode's states re-simulated and seen by the cameras."""
    from pinchbot.perception.rig import default_rig, load_rig

    src = Path(args.source)
    if not src.exists():
        raise FileNotFoundError(f"{src}: no such folder")
    try:
        from pinchbot.perception.viewer import view_observations

        if (src / "frames.json").exists():
            from pinchbot.perception.recording import Recording

            rec = Recording(src)
            rig = load_rig(args.rig) if args.rig else (rec.rig or default_rig())
            steps = ((rec.frames(k), None) for k in range(len(rec)))
        else:
            from pinchbot.data.store import EpisodeStore
            from pinchbot.sim.camera_episodes import episode_frames

            store = EpisodeStore(src)
            if not 0 <= args.episode < len(store):
                raise ValueError(
                    f"--episode {args.episode} out of range: the store has {len(store)} episodes"
                )
            rig = load_rig(args.rig) if args.rig else default_rig()
            steps = episode_frames(store.episode(args.episode), rig, max_steps=args.max_steps)
        path = view_observations(steps, rig, args.out, args.png, args.frames_out, args.max_steps)
    except ImportError as e:  # a missing extra (rerun-sdk: [viz]): one sentence naming it
        raise ValueError(str(e)) from None
    print(f"wrote {path} (open with: rerun {path})")
    return 0
