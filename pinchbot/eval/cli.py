"""Sub-commands: ``metrics`` and ``eval`` (closed-loop evaluation on held-out goals)."""

from __future__ import annotations

import json
import sys

from pinchbot.utils.units import cm_list_to_m, numbers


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
        "demonstrator with held-out seeds (>= 17000), with collision projection unless --no-projection. "
        "Writes one JSON (+ .npz of clouds) per episode under OUT/episodes, a summary table "
        "(summary.md / .csv), figures and report.html (every episode in 3D, self-contained). Run the "
        "same command again to resume an interrupted "
        "evaluation; a retrained policy at the same path is not mixed with the old results. Settings are "
        "an EvalConfig (pinchbot.eval.runner): --config FILE.yaml and trailing key=value overrides "
        "(e.g. rollout.projection.margin_m=0.01) set any field; the flags below are shortcuts.",
    )
    e.add_argument(
        "--policy",
        required=True,
        help="training run directory, or 'demonstrator' (the demonstrator's own result on each goal)",
    )
    e.add_argument("--out", required=True, help="output folder")
    e.add_argument("--config", default=None, help="a YAML file of EvalConfig fields (default: the defaults)")
    e.add_argument(
        "--goals",
        "--goals-cm",
        dest="goals",
        default=None,
        help="goal bowl diameters in cm, comma-separated, within 7-12 (default 8,10,12)",
    )
    e.add_argument("--runs", type=int, default=None, help="episodes per goal (default 3)")
    e.add_argument(
        "--heights",
        "--heights-cm",
        dest="heights",
        default=None,
        help="initial cylinder heights in cm (as for collect), within 5-8; run r uses the (r mod len)-th "
        "(default 5.5,6.5,7.5)",
    )
    e.add_argument("--workers", type=int, default=None, help="parallel worker processes (default 1)")
    e.add_argument("--no-projection", action="store_true", help="execute the raw policy actions")
    e.add_argument("--margin-mm", type=float, default=None, help="projection margin in mm (default 15)")
    e.add_argument(
        "--start-step", type=int, default=None, help="first action index that may be projected (default 2)"
    )
    e.add_argument("--max-actions", type=int, default=None, help="action cap per episode (default 100)")
    e.add_argument(
        "--gamma-threshold", type=float, default=None, help="stop when gamma exceeds this (default 0.95)"
    )
    e.add_argument("--emd-every-step", action="store_true", help="also compute EMD after every action (slow)")
    e.add_argument("--device", default=None, help="torch device for the policy (default cpu)")
    e.add_argument(
        "--goal-cache",
        default=None,
        help="folder caching the goal demonstrations (default OUT/goals); share it between evaluations",
    )
    e.add_argument(
        "--executor",
        choices=("local", "ray"),
        default="local",
        help="where episodes run: local processes (--workers) or a Ray cluster (pip install 'pinchbot[ray]'; "
        "its workers need the run folder and --out on a shared file system)",
    )
    e.add_argument("--address", help="Ray cluster to join (default: a local Ray instance)")
    e.add_argument(
        "--observation",
        choices=("oracle", "cameras"),
        default=None,
        help="what the policy sees: samples of the true clay surface (oracle, default) or the five "
        "simulated RGB-D cameras fused (cameras; the recorded metrics are then those of the camera cloud)",
    )
    e.add_argument(
        "--rig", default=None, help="camera rig file for --observation cameras (default: packaged)"
    )
    e.add_argument(
        "--allow-other-observation",
        action="store_true",
        help="evaluate a policy on another observation mode than it was trained on (refused otherwise)",
    )
    e.add_argument("--no-figures", action="store_true", help="skip the PNG figures and report.html")
    e.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="EvalConfig overrides")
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


def goal_and_height_lists(goals: str | None, heights: str | None) -> tuple[list | None, list | None]:
    """``--goals`` (cm) and ``--heights`` (cm) texts -> (goals [cm], heights [m]), None where not given."""
    goals_cm = None if goals is None else numbers(goals, "--goals")
    return goals_cm, cm_list_to_m(heights, "--heights")


def eval_overrides(args) -> list[str]:
    """The ``key=value`` overrides of an EvalConfig that the shortcut flags stand for."""
    out = []
    goals_cm, heights_m = goal_and_height_lists(args.goals, args.heights)
    if goals_cm is not None:
        out.append(f"goals_cm={goals_cm}")
    if heights_m is not None:
        out.append(f"heights_m={heights_m}")
    for flag, key in (
        ("observation", "observation"),
        ("rig", "rig"),
        ("runs", "runs"),
        ("workers", "workers"),
        ("device", "device"),
        ("max_actions", "rollout.max_actions"),
        ("gamma_threshold", "rollout.gamma_threshold"),
        ("start_step", "rollout.projection.start_step"),
    ):
        if getattr(args, flag) is not None:
            out.append(f"{key}={getattr(args, flag)}")
    if args.margin_mm is not None:
        out.append(f"rollout.projection.margin_m={args.margin_mm / 1000.0}")
    if args.no_projection:
        out.append("rollout.projection.enabled=false")
    if args.emd_every_step:
        out.append("rollout.emd_every_step=true")
    return out + list(args.overrides)


def _eval(args) -> int:
    from pathlib import Path

    from pinchbot.config import load_config
    from pinchbot.eval.html_report import write_eval_html
    from pinchbot.eval.plots import eval_figures
    from pinchbot.eval.runner import EvalConfig, evaluate
    from pinchbot.eval.tables import eval_summary
    from pinchbot.utils.executor import make_executor

    cfg = load_config(EvalConfig, args.config, eval_overrides(args))
    if args.policy != "demonstrator" and Path(args.policy).is_dir():
        from pinchbot.policy.run_dir import check_observation

        said = check_observation(args.policy, cfg.observation, args.allow_other_observation)
        if said:
            print(said, file=sys.stderr)
    executor = make_executor(args.executor, cfg.workers, args.address)
    evaluate(args.policy, args.out, cfg, cache_dir=args.goal_cache, executor=executor)
    table = eval_summary(args.out).markdown()
    if not args.no_figures:
        for path in eval_figures(args.out):
            print(f"figure: {path}")
        print(f"browsable report: {write_eval_html(args.out, table)}")
    print(table)
    print(f"results: {Path(args.out) / 'summary.md'}")
    return 0
