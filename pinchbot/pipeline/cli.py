"""Sub-commands of the paper pipeline: ``demo`` (end to end), ``experiment`` (one table or figure),
``steer-compare``, and ``run`` (a policy on the robot towards the evaluation's goals, recorded like an
evaluation: it joins the robot layer and the evaluation's goals and records, hence here)."""

from __future__ import annotations

import sys
from pathlib import Path

EXPERIMENTS = ("table1", "table2", "table3", "fig-shapes", "fig-tsne", "scaling", "claims", "all")


def register(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="end-to-end demo: demonstrations, pre-training, policy, closed-loop evaluation, report",
        description="Collect demonstrations in the clay simulator, pre-train an encoder, train a cpu-small "
        "goal-conditioned diffusion policy, evaluate it closed-loop on unseen 7-12 cm goals (18 episodes) "
        "with collision projection, and write a report. The policy sees the simulated five-camera "
        "rig's fused clouds (--observation oracle: exact surface samples). About 20 minutes on 2 cores "
        "(about 4 less with oracle observations; --quick: 3 minutes, a smoke run of every stage). Run it "
        "again to reuse what finished.",
    )
    p.add_argument("--out", default="demo_out", help="output folder (default ./demo_out)")
    p.add_argument("--quick", action="store_true", help="smoke run of every stage (about 3 minutes)")
    p.add_argument(
        "--workers", type=int, default=None, help="evaluation processes (default 2; 1 with --quick)"
    )
    _observation_arg(p, default="cameras")  # = pipeline.demo.DEMO_OBSERVATION (no import at start-up)
    p.add_argument(
        "--update-readme",
        metavar="README",
        default=None,
        help="afterwards, rewrite the result paragraph of README (the block between its demo-result "
        "markers) from this demo's summary",
    )
    p.set_defaults(func=_demo)

    x = sub.add_parser(
        "experiment",
        help="reproduce a table or figure of the paper in simulation (trains what it needs, resumable)",
        description="NAME: table1 (encoder x {binary, progress, sub-goal} x goals 8/10/12), "
        "table2 (# actions), "
        "table3 (10 cm ablation: pre-training, no pre-training, no collision projection, regression), "
        "fig-shapes (final shapes), fig-tsne (T-SNE of demonstration embeddings), scaling (the demo's "
        "recipe with --demos N demonstrations, on 8-12 cm goals, vs N), claims (the paper's claims of "
        "Tables I-III tested on the evaluations in OUT, with each comparison's detectable difference and "
        "verdict: OUT/tables/claims.md|json; reads only), all (table3, table1, table2, fig-shapes, "
        "fig-tsne and claims in turn, after one plan of the whole chain). Everything (data, "
        "pre-trained encoders, policies, evaluations) is cached under OUT and reused by later runs and by "
        "the other experiments. --budget small fits a 2-core CPU (<= 45 min per experiment); paper is "
        "the full protocol for a GPU.",
    )
    x.add_argument("name", choices=EXPERIMENTS)
    x.add_argument(
        "--update-readme",
        metavar="README",
        default=None,
        help="claims only: also rewrite README's claims block (between its claims markers) with the "
        "summary by finding, the folder's budget and the chain's recorded wall time",
    )
    x.add_argument("--out", required=True, help="experiment folder (shared by all experiments)")
    x.add_argument(
        "--budget",
        default="small",
        choices=("small", "cpu", "paper", "tiny"),
        help="small (a <= 45 min pipeline check on a CPU, default), cpu (every policy trained like the demo, "
        "18 episodes per cell; `all --plan` estimates the chain), paper (GPU), "
        "tiny (smoke test)",
    )
    x.add_argument("--workers", type=int, default=None, help="evaluation workers (default: the budget's)")
    x.add_argument(
        "--plan",
        action="store_true",
        help="print the plan (what is not cached yet, with its time estimate) and exit",
    )
    x.add_argument("--device", default=None, help="training device (default: the budget's)")
    x.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="policies trained at a time, each in its own process with cores/JOBS torch threads "
        "(default 1; 2 on a 2-core CPU is faster)",
    )
    x.add_argument(
        "--demos",
        default=None,
        help="scaling: comma-separated numbers of demonstrations (default 10,20,50); use --budget cpu",
    )
    _observation_arg(x)
    x.add_argument(
        "--goals",
        default=None,
        help="evaluation goal diameters in cm, comma-separated, anywhere within 7-12 (default: the "
        "budget's, 8,10,12; table3 uses the first, default 10)",
    )
    x.add_argument(
        "--heights",
        default=None,
        help="initial cylinder heights in cm, comma-separated, within 5-8; run r uses the (r mod len)-th "
        "(default 5.5,6.5,7.5)",
    )
    x.set_defaults(func=_experiment)

    c = sub.add_parser(
        "steer-compare",
        help="base vs steered policy on held-out goals, also outside 7-12 cm (same episodes, paired)",
        description="Run each policy on the same held-out goals (the demonstrator's runs with the "
        "evaluation seeds, its plan extrapolated outside 7-12 cm) through the evaluation's episode code; "
        "writes OUT/NAME/episodes/*.json (resumable) and OUT/steering.md: final CD, diameter error, "
        "self-stop rate and # actions per goal, and steered - base on final CD against the sampling floor.",
    )
    c.add_argument("--policy", required=True, help="base policy run directory")
    c.add_argument(
        "--steered", nargs="*", default=[], help="steering run directories (`pinchbot steer --out`)"
    )
    c.add_argument("--goals", type=float, nargs="+", default=[6.0], help="goal diameters in cm, 6-13")
    c.add_argument("--runs", type=int, default=9, help="episodes per goal (heights 5.5/6.5/7.5 cm in turn)")
    c.add_argument("--out", required=True, help="comparison folder")
    c.set_defaults(func=_steer_compare)

    r = sub.add_parser(
        "run",
        help="run a policy closed-loop on the robot (franka or sim), recorded like pinchbot eval",
        description="Run a trained policy on the robot through the one rollout loop (collision projection "
        "unless --no-projection), every action checked by the safety limits before anything moves. Writes "
        "OUT/episodes/<name>.json / .npz in the evaluation records' layout, plus per pinch the safety "
        "decision, the commanded waypoints and timings; OUT/robot/<name>/ journals every step (cloud, camera "
        "frames). Ctrl-C stops the robot and opens the gripper; the same command resumes the episode. "
        "With --robot sim and --goal DIAMETER_CM the episode is the one `pinchbot eval` runs for that goal, "
        "run and height.",
    )
    r.add_argument("--robot", required=True, choices=("franka", "sim"))
    r.add_argument("--policy", required=True, help="training run directory")
    r.add_argument(
        "--goal",
        required=True,
        help="goal cloud (.npy (N, 3) [m] or .ply), or a bowl diameter in cm (7-12: the evaluation goal)",
    )
    r.add_argument("--rig", default=None, help="rig file (cameras); required with --robot franka")
    r.add_argument("--out", required=True, help="output folder")
    r.add_argument("--dry-run", action="store_true", help="plan, check, print and record; move nothing")
    r.add_argument("--config", default=None, help="robot preset or YAML (default robot-<ROBOT>)")
    r.add_argument("--run", type=int, default=0, help="evaluation run index for a diameter goal (default 0)")
    r.add_argument(
        "--height-cm",
        "--height",
        dest="height_cm",
        type=float,
        default=6.0,
        help="cylinder height in cm (as for collect and eval; default 6)",
    )
    r.add_argument("--seed", type=int, default=0, help="env / policy seed for a goal file (default 0)")
    r.add_argument("--max-actions", type=int, default=100, help="action cap (default 100)")
    r.add_argument("--gamma-threshold", type=float, default=0.95, help="stop when gamma exceeds this")
    r.add_argument("--no-projection", action="store_true", help="execute the raw policy actions")
    r.add_argument("--margin-mm", type=float, default=None, help="projection margin in mm (default 15)")
    r.add_argument("--device", default="cpu", help="torch device for the policy (default cpu)")
    r.add_argument(
        "--allow-other-observation",
        action="store_true",
        help="run a policy on another observation mode (oracle / cameras) than it was trained on",
    )
    r.add_argument(
        "--goal-cache", default=None, help="folder caching goal demonstrations (default OUT/goals)"
    )
    r.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="robot config overrides")
    r.set_defaults(func=_run)


def _steer_compare(args) -> int:
    from pinchbot.pipeline.steering import compare_steering

    policies = {"base": args.policy}
    for run in args.steered:
        name = Path(run).name
        if name in policies:
            raise ValueError(
                f"--steered {run}: another policy is already named {name!r} (rows take folder names)"
            )
        policies[name] = run
    summary = compare_steering(policies, args.out, goals_cm=tuple(args.goals), runs=args.runs)
    print((Path(args.out) / "steering.md").read_text())
    return 0 if summary["rows"] else 2


def _observation_arg(parser, default: str = "oracle") -> None:
    parser.add_argument(
        "--observation",
        default=default,
        choices=("oracle", "cameras"),
        help="what the policy is trained and evaluated on: oracle surface samples or the simulated "
        "five-camera rig's fused clouds (the demonstrations are observed through it; slower, see "
        f"docs/perception.md); default {default}; one folder holds one mode",
    )


def _demo(args) -> int:
    from pinchbot.pipeline.demo import run_demo

    if args.update_readme:  # before the demo's half hour of work, not after it
        from pinchbot.pipeline.demo_report import check_readme

        check_readme(args.update_readme)
    summary = run_demo(args.out, args.quick, args.workers, observation=args.observation)
    print(summary["table_markdown"])
    print(summary["verdict"])
    if args.update_readme:
        from pinchbot.pipeline.demo_report import update_readme

        print(f"result paragraph written to {update_readme(args.update_readme, summary)}")
    print(f"report: {summary['report']}")
    for p in summary["figures"]:
        print(f"figure: {p}")
    return 0


def _experiment(args) -> int:
    if args.jobs < 1 or (args.workers is not None and args.workers < 1):  # before any plan or work
        bad = "--jobs" if args.jobs < 1 else "--workers"
        raise ValueError(f"{bad} must be >= 1, got {args.jobs if bad == '--jobs' else args.workers}")
    if args.update_readme and args.name != "claims":
        raise ValueError(f"--update-readme goes with `experiment claims`, not `experiment {args.name}`")
    from pinchbot.eval.cli import goal_and_height_lists
    from pinchbot.pipeline.experiments import run_experiment

    goals_cm, heights_m = goal_and_height_lists(args.goals, args.heights)
    demos = None
    if args.demos:
        try:
            demos = [int(n) for n in args.demos.split(",")]
        except ValueError:
            raise ValueError(f"--demos must be comma-separated integers, got {args.demos!r}") from None
    if args.name == "scaling":
        from dataclasses import replace

        from pinchbot.pipeline.budgets import BUDGETS
        from pinchbot.pipeline.scaling import DEFAULT_DEMOS, run_scaling

        budget = (
            BUDGETS[args.budget] if args.device is None else replace(BUDGETS[args.budget], device=args.device)
        )
        budget = replace(budget, observation=args.observation)
        paths = run_scaling(args.out, budget, demos or DEFAULT_DEMOS, workers=args.workers)
        print((Path(args.out) / "tables" / "scaling.md").read_text())
        for p in paths:
            print(p)
        return 0
    if args.name == "all":
        from pinchbot.pipeline.chain import run_chain

        paths = run_chain(
            args.out,
            budget=args.budget,
            workers=args.workers,
            device=args.device,
            observation=args.observation,
            jobs=args.jobs,
            plan_only=args.plan,
        )
        for p in paths:
            print(p)
        return 0
    paths = run_experiment(
        args.name,
        args.out,
        budget=args.budget,
        workers=args.workers,
        device=args.device,
        observation=args.observation,
        goals_cm=goals_cm,
        heights_m=heights_m,
        jobs=args.jobs,
        plan_only=args.plan,
        readme=args.update_readme,
    )
    for p in paths:
        print(p)
    return 0


def _episode_spec(args, policy):
    """EpisodeSpec for ``--goal`` and the sub-goal schedule the policy needs (or None)."""
    from pinchbot.control.subgoals import SubgoalSchedule
    from pinchbot.eval.goals import goal_episode, goal_specs
    from pinchbot.eval.sources import policy_subgoal_spec
    from pinchbot.robot.build import height_m
    from pinchbot.robot.run import MIN_GOAL_POINTS, EpisodeSpec
    from pinchbot.utils.io import load_cloud

    sub = policy_subgoal_spec(policy)
    try:
        diameter = float(args.goal)
    except ValueError:
        diameter = None
    if diameter is None:
        goal = load_cloud(args.goal)
        if len(goal) < MIN_GOAL_POINTS:
            raise ValueError(
                f"--goal {args.goal}: a goal cloud of {len(goal)} point(s); at least {MIN_GOAL_POINTS} are "
                "needed to describe a bowl"
            )
        if sub:
            raise ValueError("a sub-goal policy needs a goal demonstration: give --goal as a diameter in cm")
        name = f"{Path(args.goal).stem}_seed{args.seed}"
        return EpisodeSpec(name, goal, height_m(args), args.seed, args.seed), None
    spec = goal_specs((diameter,), args.run + 1, (height_m(args),))[args.run]
    ep = goal_episode(spec, args.goal_cache or Path(args.out) / "goals")
    es = EpisodeSpec(
        spec.name,
        ep.clouds[-1],
        spec.height_m,
        spec.seed,
        spec.seed,
        goal_cm=spec.diameter_cm,
        run=spec.run,
        goal_seed=spec.seed,
        goal_demo_actions=len(ep.actions),
        subgoals=list(sub) if sub else None,
    )
    return es, SubgoalSchedule(ep.clouds, *sub) if sub else None


def _run(args) -> int:
    from pinchbot.robot.build import robot_errors

    return robot_errors(_run_on_robot)(args)


def _run_on_robot(args) -> int:
    import torch

    from pinchbot.control.projection import ProjectionConfig
    from pinchbot.control.rollout import RolloutConfig
    from pinchbot.eval import eval_dir
    from pinchbot.eval.runner import EVAL_TORCH_THREADS
    from pinchbot.eval.sources import PolicySource
    from pinchbot.policy.run_dir import check_observation
    from pinchbot.robot.build import build_robot
    from pinchbot.robot.run import run_on_robot
    from pinchbot.robot.sources import SimOracleSource

    source_of_actions = PolicySource(args.policy)  # the evaluation's loader: same policy, same name
    proj = ProjectionConfig(enabled=not args.no_projection)
    if args.margin_mm is not None:
        proj.margin_m = args.margin_mm / 1000.0
        proj.__post_init__()
    cfg = RolloutConfig(gamma_threshold=args.gamma_threshold, max_actions=args.max_actions, projection=proj)
    robot, source = build_robot(args.robot, args.config, args.overrides, args.rig, args.dry_run)
    observed = "oracle" if isinstance(source, SimOracleSource) else "cameras"
    said = check_observation(args.policy, observed, args.allow_other_observation)
    if said:
        print(said, file=sys.stderr)
    # As `pinchbot eval`: one torch thread, so the actions are the evaluation's bit for bit.
    torch.set_num_threads(EVAL_TORCH_THREADS)
    policy = source_of_actions.load(args.device)
    spec, subgoals = _episode_spec(args, policy)
    rec = run_on_robot(
        robot,
        source,
        policy,
        spec,
        args.out,
        eval_dir,
        cfg,
        subgoals,
        policy_name=source_of_actions.name,
        dry_run=args.dry_run,
        identity=source_of_actions.identity(),
    )
    if args.dry_run:
        for p in rec["pinches"]:
            status = "commanded, nothing moved" if p["status"] == "executed" else p["status"]
            print(f"pinch {p['step']}: {status}")
            for w in p["waypoints"] or []:
                pos = ", ".join(f"{v:.4f}" for v in w["position_m"])
                eul = ", ".join(f"{v:.1f}" for v in w["euler_deg"])
                print(
                    f"  {w['phase']:9s} {w['kind']:7s} ({pos}) m  ({eul}) deg  "
                    f"gap {w['gap_m']:.4f} m  {w['duration_s']:.2f} s"
                )
    for r in rec["refused"]:
        print(f"refused at step {r['step']}: {'; '.join(r['reasons'])}")
    f = rec["final"]
    print(
        f"{spec.name}: {rec['n_actions']} pinches, stop: {rec['stop_reason']}, CD {f['cd_mm']:.2f} mm, "
        f"EMD {f['emd_mm']:.2f} mm; record: {Path(args.out) / 'episodes' / (spec.name + '.json')}"
    )
    return 0
