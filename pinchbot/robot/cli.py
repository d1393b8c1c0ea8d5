"""Sub-command ``record`` (kinesthetic demonstrations on the robot or the simulator); ``run`` (a policy
on the robot, recorded like an evaluation) is registered by ``pinchbot.pipeline.cli``: it uses the
evaluation's goals and records."""

from __future__ import annotations


def register(sub) -> None:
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


def _record(args) -> int:
    from pinchbot.robot.build import robot_errors

    return robot_errors(_record_demonstrations)(args)


def _record_demonstrations(args) -> int:
    from pinchbot.robot.build import build_robot, height_m
    from pinchbot.robot.record import KeyboardHand, KeyboardPrompter, ScriptedHand, record_demonstrations

    for name, value in (("--episodes", args.episodes), ("--max-pinches", args.max_pinches)):
        if value is not None and value < 1:
            raise ValueError(f"{name} must be >= 1, got {value}")
    if args.hand == "scripted" and args.robot != "sim":
        raise ValueError("--hand scripted drives the simulator only; on the Franka a person guides the arm")
    robot, source = build_robot(args.robot, args.config, args.overrides, args.rig)
    if args.hand == "scripted":
        prompter = ScriptedHand(
            robot, height_m(args), args.diameter / 100.0, args.seed, args.episodes, args.max_pinches
        )
    else:  # on the simulator the keyboard also says where the "hand" puts the fingers
        prompter = KeyboardHand(robot) if args.robot == "sim" else KeyboardPrompter()
    path = record_demonstrations(robot, source, args.out, prompter, height_m(args), args.seed)
    print(f"store: {path}" if path else "no episode ended; nothing written to the store")
    return 0
