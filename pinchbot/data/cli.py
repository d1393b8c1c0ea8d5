"""Sub-commands: ``import-legacy``, ``import-lerobot`` and ``dataset info|show|verify|export``
(``collect``: ``pinchbot.sim.cli``)."""

from __future__ import annotations

import json


def register(sub) -> None:
    p = sub.add_parser(
        "import-legacy",
        help="convert a public PinchBot dataset folder (TrajectoryK/*.npy) into an episode store",
        description="Read SRC_DIR/TrajectoryK/unnormalized_pointcloudJ.npy (J = 0..T) and "
        "action7d_unnormalizedJ.npy (J = 0..T-1), apply the reference's Rz window and Rx step, and write "
        "a zarr episode store. Reports what was read per trajectory; a malformed trajectory is an error "
        "naming the file, or skipped with a warning under --skip-bad.",
    )
    p.add_argument("src_dir", help="folder holding Trajectory0, Trajectory1, ...")
    p.add_argument("--out", required=True, help="output store (PATH.zarr)")
    p.add_argument("--skip-bad", action="store_true", help="skip malformed trajectories with a warning")
    p.add_argument("--source", choices=("real", "sim"), default="real", help="source recorded per episode")
    p.add_argument(
        "--n-points", type=int, default=2048, help="points per cloud required (0 = any, but equal)"
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace an existing episode store at --out (never the source folder or other files)",
    )
    p.set_defaults(func=_import_legacy)
    lr = sub.add_parser(
        "import-lerobot",
        help="convert a LeRobot v3.0 point-cloud dataset into an episode store",
        description="Read a LeRobot v3.0 dataset folder whose frames hold observation.pointcloud (N, 3) "
        "[m] and a 7-value action (as `pinchbot dataset export --format lerobot` writes) and write an "
        "episode store. A dataset of images or depth only is refused: fuse it into clouds first.",
    )
    lr.add_argument("src_dir", help="LeRobot dataset folder (holding meta/info.json)")
    lr.add_argument("--out", required=True, help="output store (PATH.zarr)")
    lr.add_argument(
        "--source", choices=("real", "sim"), default="real", help="source where the data say none"
    )
    lr.add_argument("--overwrite", action="store_true", help="replace an existing episode store at --out")
    lr.set_defaults(func=_import_lerobot)

    d = sub.add_parser(
        "dataset",
        help="inspect, check or export an episode store (info, show, verify, export)",
        description="Inspect a PinchBot episode store (zarr).",
    )
    dsub = d.add_subparsers(dest="dataset_command", metavar="ACTION")
    info = dsub.add_parser(
        "info",
        help="episodes, lengths, diameters and action ranges",
        description="Print episodes, lengths, goal diameters and action ranges of a store (of an "
        "interrupted collect: its finished episodes).",
    )
    info.add_argument("path", help="episode store (PATH.zarr)")
    info.add_argument("--json", action="store_true", help="print the summary as JSON")
    info.set_defaults(func=_info)
    show = dsub.add_parser(
        "show",
        help="PNG of one episode's clouds and actions",
        description="Plot one episode's clouds (top and side views) and actions to a PNG.",
    )
    show.add_argument("path", help="episode store (PATH.zarr)")
    show.add_argument("--episode", type=int, default=0, help="episode index K (default 0)")
    show.add_argument("--out", default=None, help="PNG path (default: episode_K.png beside the store)")
    show.set_defaults(func=_show)
    verify = dsub.add_parser(
        "verify",
        help="check every chunk of every array against the store's checksums",
        description="Read every chunk of every array of a store and check its size and CRC-32 against the "
        "manifest written with it, that it decompresses, and that the values are finite. Exit 0 when the "
        "store is intact; otherwise a one-line error naming the array and the chunk (exit 2).",
    )
    verify.add_argument("path", help="episode store (PATH.zarr)")
    verify.set_defaults(func=_verify)
    export = dsub.add_parser(
        "export",
        help="write a store as a LeRobot v3.0 dataset (point clouds as observation.pointcloud)",
        description="Write a complete episode store as a LeRobot v3.0 dataset folder (meta/info.json, "
        "stats, tasks, episodes; data/chunk-*/file-*.parquet), one frame per observed state with "
        "observation.pointcloud (N, 3) [m], observation.state and action; docs/datasets.md. "
        "`pinchbot import-lerobot` reads it back bit-identically.",
    )
    export.add_argument("path", help="episode store (PATH.zarr)")
    export.add_argument("--format", choices=("lerobot",), default="lerobot", help="output format")
    export.add_argument("--out", required=True, help="output folder")
    export.add_argument("--overwrite", action="store_true", help="replace an earlier export at --out")
    export.set_defaults(func=_export)
    d.set_defaults(func=lambda args: (d.print_help(), 2)[1])


def _import_legacy(args) -> int:
    from pinchbot.data.legacy import import_legacy

    reports = import_legacy(
        args.src_dir,
        args.out,
        skip_bad=args.skip_bad,
        n_points=args.n_points or None,
        source=args.source,
        overwrite=args.overwrite,
    )
    ok = [r for r in reports if "skipped" not in r]
    print(
        f"wrote {args.out}: {len(ok)} trajectories, {sum(r['actions'] for r in ok)} actions"
        + (f"; skipped {len(reports) - len(ok)}" if len(ok) < len(reports) else "")
    )
    return 0


def _info(args) -> int:
    from pinchbot.data.store import EpisodeStore

    s = EpisodeStore(args.path, partial=True).summary()
    if args.json:
        print(json.dumps(s, indent=2))
        return 0
    print(
        f"{s['path']}: {s['episodes']} episodes, {s['actions']} actions, {s['n_points']} points per cloud, "
        f"sources {s['sources']}"
    )
    if not s["complete"]:
        why = s["being_written"] or "an interrupted collect; run the same command again to resume it"
        print(f"INCOMPLETE: {s['episodes']} of {s['planned_episodes']} episodes ({why})")
    print(f"lengths: min {s['length_min']}, mean {s['length_mean']:.1f}, max {s['length_max']}")
    d = [x * 100 for x in s["goal_diameter_m"]]
    h = [x * 100 for x in s["initial_height_m"]]
    print(
        f"goal diameter [cm]: {min(d):.2f} .. {max(d):.2f}; initial height [cm]: {min(h):.2f} .. {max(h):.2f}"
    )
    print("action ranges:")
    for name, lo, hi in zip(s["action_names"], s["action_min"], s["action_max"]):
        print(f"  {name:7s} {lo:10.4f} .. {hi:10.4f}")
    return 0


def _show(args) -> int:
    from pathlib import Path

    from pinchbot.data.plots import plot_episode
    from pinchbot.data.store import EpisodeStore

    store = EpisodeStore(args.path)
    if not 0 <= args.episode < len(store):
        raise ValueError(f"--episode {args.episode} out of range: {args.path} holds {len(store)} episodes")
    out = args.out or str(Path(args.path).with_name(f"{Path(args.path).stem}_episode_{args.episode}.png"))
    plot_episode(store.episode(args.episode), out, title=f"{Path(args.path).name} episode {args.episode}")
    print(f"wrote {out}")
    return 0


def _verify(args) -> int:
    from pinchbot.data.store import verify_store

    r = verify_store(args.path)
    state = "complete" if r["complete"] else f"INCOMPLETE ({r['being_written'] or 'an interrupted collect'})"
    how = "size, CRC-32 and values" if r["checksums"] else "presence and values (no checksums: version 1)"
    print(f"{r['path']}: OK, {r['episodes']} episodes, {state}; {r['chunks_checked']} chunks checked ({how})")
    return 0


def _export(args) -> int:
    from pinchbot.data.lerobot import export_lerobot

    info = export_lerobot(args.path, args.out, overwrite=args.overwrite)
    print(
        f"wrote {args.out}: LeRobot {info['codebase_version']}, {info['total_episodes']} episodes, "
        f"{info['total_frames']} frames"
    )
    return 0


def _import_lerobot(args) -> int:
    from pinchbot.data.lerobot import import_lerobot
    from pinchbot.data.store import EpisodeStore

    import_lerobot(args.src_dir, args.out, overwrite=args.overwrite, source=args.source)
    s = EpisodeStore(args.out).summary()
    print(f"wrote {args.out}: {s['episodes']} episodes, {s['actions']} actions")
    return 0
