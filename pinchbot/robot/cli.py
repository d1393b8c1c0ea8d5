"""Sub-commands ``run`` (a policy on the robot, closed loop) and ``record`` (kinesthetic demonstrations)."""

from __future__ import annotations

from pathlib import Path


def register(sub) -> None:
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
        "--goal-cache", default=None, help="folder caching goal demonstrations (default OUT/goals)"
    )
    r.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="robot config overrides")
    r.set_defaults(func=_run)

    d = sub.add_parser(
        "record",
        help="record kinesthetic demonstrations into an episode store (franka or sim)",
        description="Hand-guide the robot to each pinch and answer the prompt (n next pinch, u undo last, "
        "e end episode, a abort): the gripper closes with the force limit, the pinch is read from the "
        "robot's state, the robot returns to the observation pose and the cameras capture the clay. Each "
        "pinch is journaled atomically at once (OUT.journal/); each ended episode is written into OUT, the "
        "store `pinchbot collect` writes and `pinchbot train` reads. Run the same command to continue "
        "after an abort or a crash. On --robot sim the prompt is answered by --hand scripted (the "
        "demonstrator's actions) or keyboard.",
    )
    d.add_argument("--robot", required=True, choices=("franka", "sim"))
    d.add_argument("--out", required=True, help="episode store, e.g. demos.zarr")
    d.add_argument("--rig", default=None, help="rig file (cameras); required with --robot franka")
    d.add_argument(
        "--height-cm",
        "--height",
        dest="height_cm",
        type=float,
        default=6.0,
        help="cylinder height in cm (default 6)",
    )
    d.add_argument("--config", default=None, help="robot preset or YAML (default robot-<ROBOT>)")
    d.add_argument("--hand", default="keyboard", choices=("keyboard", "scripted"), help="who answers (sim)")
    d.add_argument("--episodes", type=int, default=1, help="scripted hand: episodes to record (default 1)")
    d.add_argument("--diameter", type=float, default=10.0, help="scripted hand: bowl diameter in cm")
    d.add_argument("--seed", type=int, default=0, help="seed of the first episode (default 0)")
    d.add_argument("--max-pinches", type=int, default=None, help="scripted hand: pinches per episode")
    d.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="robot config overrides")
    d.set_defaults(func=_record)


def build_robot(kind: str, config: str | None, overrides, rig: str | None, dry_run: bool = False):
    """(robot, cloud source) for ``--robot KIND``; the simulator observes itself unless a rig is given."""
    try:
        return _build_robot(kind, config, overrides, rig, dry_run)
    except ImportError as e:  # a missing extra: one sentence naming it
        raise ValueError(str(e)) from None


def _build_robot(kind, config, overrides, rig, dry_run):
    from pinchbot.robot.config import load_robot_config
    from pinchbot.robot.sources import PerceptionSource, SimOracleSource

    cfg = load_robot_config(config or f"robot-{kind}", overrides)
    if cfg.backend != kind:
        raise ValueError(
            f"--robot {kind} with a {cfg.backend!r} config ({config}); use robot-{kind} or a matching YAML"
        )
    if rig is not None and not Path(rig).exists():
        raise FileNotFoundError(f"--rig {rig}: no such rig file")
    if kind == "franka" and rig is None:
        raise ValueError("--robot franka needs --rig RIG.yaml (the cameras that observe the clay)")
    # The cameras first: a missing extra or a bad rig file fails before the robot is connected.
    source = PerceptionSource(rig, simulated=kind == "sim") if rig else SimOracleSource()
    if kind == "sim":
        from pinchbot.robot.sim_backend import SimRobot

        robot = SimRobot(cfg)
    else:
        from pinchbot.robot.franka import FrankaRobot

        robot = FrankaRobot(cfg)
    if dry_run:
        from pinchbot.robot.sim_backend import DryRunRobot

        robot = DryRunRobot(robot)
    return robot, source


def _height_m(args) -> float:
    if args.height_cm < 1.0:
        raise ValueError(f"--height {args.height_cm}: heights are in cm (5-8); this looks like metres")
    return round(args.height_cm / 100.0, 6)


def _episode_spec(args, policy):
    """EpisodeSpec for ``--goal`` and the sub-goal schedule the policy needs (or None)."""
    from pinchbot.control.subgoals import SubgoalSchedule
    from pinchbot.eval.goals import goal_episode, goal_specs
    from pinchbot.eval.sources import policy_subgoal_spec
    from pinchbot.robot.run import EpisodeSpec
    from pinchbot.utils.io import load_cloud

    sub = policy_subgoal_spec(policy)
    try:
        diameter = float(args.goal)
    except ValueError:
        diameter = None
    if diameter is None:
        goal = load_cloud(args.goal)
        if sub:
            raise ValueError("a sub-goal policy needs a goal demonstration: give --goal as a diameter in cm")
        name = f"{Path(args.goal).stem}_seed{args.seed}"
        return EpisodeSpec(name, goal, _height_m(args), args.seed, args.seed), None
    spec = goal_specs((diameter,), args.run + 1, (_height_m(args),))[args.run]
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


def _robot_errors(fn):
    """A robot error (reflex, lost connection) ends the command with one line and exit code 1; the
    robot was already stopped and the journal holds every executed pinch."""
    import functools
    import sys

    @functools.wraps(fn)
    def wrapped(args) -> int:
        from pinchbot.robot.interface import RobotError

        try:
            return fn(args)
        except RobotError as e:
            print(
                f"pinchbot {args.command}: robot error: {e}; run the same command to resume", file=sys.stderr
            )
            return 1

    return wrapped


@_robot_errors
def _run(args) -> int:
    import torch

    from pinchbot.control.projection import ProjectionConfig
    from pinchbot.control.rollout import RolloutConfig
    from pinchbot.eval import eval_dir
    from pinchbot.eval.runner import EVAL_TORCH_THREADS
    from pinchbot.eval.sources import PolicySource
    from pinchbot.robot.run import run_on_robot

    source_of_actions = PolicySource(args.policy)  # the evaluation's loader: same policy, same name
    proj = ProjectionConfig(enabled=not args.no_projection)
    if args.margin_mm is not None:
        proj.margin_m = args.margin_mm / 1000.0
        proj.__post_init__()
    cfg = RolloutConfig(gamma_threshold=args.gamma_threshold, max_actions=args.max_actions, projection=proj)
    robot, source = build_robot(args.robot, args.config, args.overrides, args.rig, args.dry_run)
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


@_robot_errors
def _record(args) -> int:
    from pinchbot.robot.record import KeyboardHand, KeyboardPrompter, ScriptedHand, record_demonstrations

    if args.hand == "scripted" and args.robot != "sim":
        raise ValueError("--hand scripted drives the simulator only; on the Franka a person guides the arm")
    robot, source = build_robot(args.robot, args.config, args.overrides, args.rig)
    if args.hand == "scripted":
        prompter = ScriptedHand(
            robot, _height_m(args), args.diameter / 100.0, args.seed, args.episodes, args.max_pinches
        )
    else:  # on the simulator the keyboard also says where the "hand" puts the fingers
        prompter = KeyboardHand(robot) if args.robot == "sim" else KeyboardPrompter()
    path = record_demonstrations(robot, source, args.out, prompter, _height_m(args), args.seed)
    print(f"store: {path}" if path else "no episode ended; nothing written to the store")
    return 0
