"""Sub-commands: ``metrics`` and ``eval`` (closed-loop evaluation on held-out goals)."""

from __future__ import annotations

import json


def register(sub) -> None:
    p = sub.add_parser(
        "metrics",
        help="CD, EMD and bowl diameters between two clouds",
        description="Compare two point clouds (.npy of shape (N, 3) in metres, or .ply) and print JSON "
        "with cd_mm, emd_mm, diameter_a_mm and diameter_b_mm. EMD needs clouds of equal size.",
    )
    p.add_argument("cloud_a", help="first cloud (.npy (N, 3) [m] or .ply)")
    p.add_argument("cloud_b", help="second cloud (.npy (N, 3) [m] or .ply)")
    p.set_defaults(func=_metrics)

    e = sub.add_parser(
        "eval",
        help="closed-loop evaluation of a policy on held-out goals (resumable)",
        description="Run a trained policy closed-loop in the simulator on goal bowls made by the "
        "demonstrator "
        "with held-out seeds (>= 17000), with collision projection unless --no-projection. Writes one JSON "
        "(+ .npz of clouds) per episode under OUT/episodes, a summary table (summary.md / .csv) and figures. "
        "Run the same command again to resume an interrupted evaluation.",
    )
    e.add_argument(
        "--policy",
        required=True,
        help="training run directory, or 'demonstrator' (the demonstrator's own result on each goal)",
    )
    e.add_argument("--out", required=True, help="output folder")
    e.add_argument(
        "--goals", default="8,10,12", help="goal diameters in cm, comma-separated (default 8,10,12)"
    )
    e.add_argument("--runs", type=int, default=3, help="episodes per goal (default 3)")
    e.add_argument(
        "--heights",
        default="0.055,0.065,0.075",
        help="initial cylinder heights in m; run r uses the (r mod len)-th (default 0.055,0.065,0.075)",
    )
    e.add_argument("--workers", type=int, default=1, help="parallel worker processes (default 1)")
    e.add_argument("--no-projection", action="store_true", help="execute the raw policy actions")
    e.add_argument("--margin-mm", type=float, default=None, help="projection margin in mm (default 15)")
    e.add_argument(
        "--start-step", type=int, default=None, help="first action index that may be projected (default 2)"
    )
    e.add_argument("--max-actions", type=int, default=100, help="action cap per episode (default 100)")
    e.add_argument(
        "--gamma-threshold", type=float, default=0.95, help="stop when gamma exceeds this (default 0.95)"
    )
    e.add_argument("--emd-every-step", action="store_true", help="also compute EMD after every action (slow)")
    e.add_argument("--device", default="cpu", help="torch device for the policy (default cpu)")
    e.add_argument(
        "--goal-cache",
        default=None,
        help="folder caching the goal demonstrations (default OUT/goals); share it between evaluations",
    )
    e.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    e.set_defaults(func=_eval)


def _metrics(args) -> int:
    from pinchbot.metrics import compare_clouds
    from pinchbot.utils.io import load_cloud

    a, b = load_cloud(args.cloud_a), load_cloud(args.cloud_b)
    result = compare_clouds(a, b, with_emd=len(a) == len(b))
    if len(a) != len(b):
        result["emd_mm"] = None
        result["note"] = f"EMD skipped: clouds have {len(a)} and {len(b)} points"
    print(json.dumps(result, indent=2))
    return 0


def _floats(text: str, what: str) -> tuple:
    try:
        return tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise ValueError(f"{what} must be comma-separated numbers, got {text!r}") from None


def _eval(args) -> int:
    from pathlib import Path

    from pinchbot.control.projection import ProjectionConfig
    from pinchbot.control.rollout import RolloutConfig
    from pinchbot.eval.runner import DEMONSTRATOR, EvalConfig, evaluate
    from pinchbot.eval.tables import eval_summary

    if args.policy != DEMONSTRATOR and not Path(args.policy).is_dir():
        raise FileNotFoundError(f"--policy {args.policy}: no such training run directory")
    proj = ProjectionConfig(enabled=not args.no_projection)
    if args.margin_mm is not None:
        proj.margin_m = args.margin_mm / 1000.0
    if args.start_step is not None:
        proj.start_step = args.start_step
    proj.__post_init__()
    cfg = EvalConfig(
        goals_cm=_floats(args.goals, "--goals"),
        runs=args.runs,
        heights_m=_floats(args.heights, "--heights"),
        workers=args.workers,
        device=args.device,
        rollout=RolloutConfig(
            gamma_threshold=args.gamma_threshold,
            max_actions=args.max_actions,
            emd_every_step=args.emd_every_step,
            projection=proj,
        ),
    )
    evaluate(args.policy, args.out, cfg, cache_dir=args.goal_cache)
    if not args.no_figures:
        from pinchbot.eval.plots import eval_figures

        for path in eval_figures(args.out):
            print(f"figure: {path}")
    print(eval_summary(args.out).markdown())
    print(f"results: {Path(args.out) / 'summary.md'}")
    return 0
