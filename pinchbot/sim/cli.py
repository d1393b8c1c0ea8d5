"""Sub-commands of the simulator: ``collect`` (demonstrations) and ``render`` (pictures)."""

from __future__ import annotations

from pathlib import Path


def _floats_cm(text: str | None) -> list[float] | None:
    if not text:
        return None
    try:
        return [float(v) / 100.0 for v in text.split(",") if v.strip()]
    except ValueError as e:
        raise ValueError(f"expected comma-separated numbers in cm, got {text!r}") from e


def register(sub) -> None:
    p = sub.add_parser(
        "collect",
        help="run the scripted demonstrator and store the episodes (zarr)",
        description="Run the scripted demonstrator in the clay simulator and write the episodes to a zarr "
        "episode store (atomically: an interrupted collect leaves no store). Episode i uses seed S+i; its "
        "diameter and height cycle through --diameters / --heights, or are drawn uniformly (seeded).",
    )
    p.add_argument("--episodes", type=int, required=True, help="number of demonstrations")
    p.add_argument("--out", required=True, help="output store, e.g. demos.zarr")
    p.add_argument("--seed", type=int, default=0, help="seed of the first episode (default 0)")
    p.add_argument("--diameters", help="bowl diameters in cm, comma-separated (default: uniform 7-12)")
    p.add_argument("--heights", help="initial cylinder heights in cm, comma-separated (default: uniform 5-8)")
    p.add_argument("--workers", type=int, default=1, help="parallel processes (default 1)")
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
    r.add_argument("--diameter", type=float, default=10.0, help="bowl diameter [cm] for a new demonstration")
    r.add_argument("--height", type=float, default=6.0, help="cylinder height [cm] for a new demonstration")
    r.add_argument("--seed", type=int, default=0)
    r.set_defaults(func=_render)


def _collect(args) -> int:
    from pinchbot.sim.collect import collect_demonstrations

    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    path = collect_demonstrations(
        args.out,
        args.episodes,
        args.seed,
        _floats_cm(args.diameters),
        _floats_cm(args.heights),
        workers=args.workers,
        overwrite=args.overwrite,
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

        ep = demonstrate(args.height / 100, args.diameter / 100, args.seed)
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
