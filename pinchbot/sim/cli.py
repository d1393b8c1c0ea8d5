"""Sub-commands of the simulator: ``collect`` (demonstrations) and ``render`` (pictures)."""

from __future__ import annotations

from pathlib import Path


def _floats_cm(text: str | None, flag: str) -> list[float] | None:
    """``"7,9.5"`` (cm) -> [0.07, 0.095] (m); None when the flag was not given."""
    if text is None:
        return None
    try:
        values = [float(v) / 100.0 for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"{flag} expects comma-separated numbers in cm, got {text!r}") from None
    if not values:
        raise ValueError(f"{flag} expects at least one number in cm, got {text!r}")
    return values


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
        _floats_cm(args.diameters_cm, "--diameters-cm"),
        _floats_cm(args.heights_cm, "--heights-cm"),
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
