"""Sub-commands of the paper pipeline: ``demo`` (end to end) and ``experiment`` (one table or figure)."""

from __future__ import annotations

EXPERIMENTS = ("table1", "table2", "table3", "fig-shapes", "fig-tsne", "scaling")


def register(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="end-to-end demo: demonstrations, pre-training, policy, closed-loop evaluation, report",
        description="Collect demonstrations in the clay simulator, pre-train an encoder, train a cpu-small "
        "goal-conditioned diffusion policy, evaluate it closed-loop on unseen 7-12 cm goals (18 episodes) "
        "with collision projection, and write a report. The policy sees the simulated five-camera "
        "rig's fused clouds (--observation oracle: exact surface samples). About 15 minutes on 2 cores "
        "(11 with oracle observations; --quick: 3 minutes, a smoke run of every stage). Run it again "
        "to reuse what finished.",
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
        "recipe with --demos N demonstrations, on 8-12 cm goals, vs N). Everything (data, "
        "pre-trained encoders, policies, evaluations) is cached under OUT and reused by later runs and by "
        "the other experiments. --budget small fits a 2-core CPU (<= 45 min per experiment); paper is "
        "the full protocol for a GPU.",
    )
    x.add_argument("name", choices=EXPERIMENTS)
    x.add_argument("--out", required=True, help="experiment folder (shared by all experiments)")
    x.add_argument(
        "--budget",
        default="small",
        choices=("small", "cpu", "paper", "tiny"),
        help="small (a <= 45 min pipeline check on a CPU, default), cpu (every policy trained like the demo, "
        "9 episodes per cell; ~3 h on 2 cores), paper (GPU), tiny (smoke test)",
    )
    x.add_argument("--workers", type=int, default=None, help="evaluation workers (default: the budget's)")
    x.add_argument("--device", default=None, help="training device (default: the budget's)")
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


def _steer_compare(args) -> int:
    from pathlib import Path

    from pinchbot.pipeline.steering import compare_steering

    policies = {"base": args.policy}
    for run in args.steered:
        policies[Path(run).name] = run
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
        from pathlib import Path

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
    paths = run_experiment(
        args.name,
        args.out,
        budget=args.budget,
        workers=args.workers,
        device=args.device,
        observation=args.observation,
        goals_cm=goals_cm,
        heights_m=heights_m,
    )
    for p in paths:
        print(p)
    return 0
