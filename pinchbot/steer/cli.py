"""Sub-command ``pinchbot steer``: latent-noise steering (DSRL) of a trained policy (thin: ``steer``)."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser(
        "steer",
        help="steer a trained diffusion policy to new goals by RL on its initial noise (DSRL, SAC)",
        description="Keep the policy frozen and learn, with Stable-Baselines3 SAC in PinchPot-v0, an actor "
        "that picks the initial DDIM noise of every replanning (reward: decrease of Chamfer distance to "
        "the goal, a bonus for stopping close to it, a penalty for tearing). The result loads with "
        "pinchbot.load_policy(OUT) and evaluates with `pinchbot eval --policy OUT`. Killed runs continue "
        "from their last checkpoint when run again with the same arguments. Needs pinchbot[rl].",
    )
    p.add_argument("--policy", required=True, help="trained policy run directory (`pinchbot train --out`)")
    p.add_argument("--out", required=True, help="steering run directory (resumed if it holds this run)")
    p.add_argument(
        "--goals", type=float, nargs="+", default=None, help="goal diameters in cm, 6-13 (default 6)"
    )
    p.add_argument("--steps", type=int, default=None, help="SAC transitions (replannings; default 2000)")
    p.add_argument("--seed", type=int, default=None, help="seed of the run (default 0)")
    p.add_argument(
        "overrides", nargs="*", metavar="KEY=VALUE", help="SteerConfig overrides, e.g. max_sigma=2"
    )
    p.set_defaults(func=_steer)


def _steer(args) -> int:
    from pinchbot.config import load_config
    from pinchbot.steer.train import SteerConfig, steer

    overrides = list(args.overrides)
    if args.goals is not None:
        overrides.append("goals_cm=[" + ",".join(str(g) for g in args.goals) + "]")
    if args.steps is not None:
        overrides.append(f"steps={args.steps}")
    if args.seed is not None:
        overrides.append(f"seed={args.seed}")
    cfg = load_config(SteerConfig, None, overrides)
    summary = steer(args.policy, args.out, cfg)
    print(
        f"steered {summary['steps']} replannings, {summary['episodes']} episodes, {summary['pinches']} "
        f"simulator pinches in {summary['wall_s']:.0f} s ({summary['pinches_per_s']:.1f} pinches/s, "
        f"{100 * summary['simulator_share']:.0f} % of the time in the simulator): "
        f"{args.out} (load with pinchbot.load_policy({str(args.out)!r}))"
    )
    return 0
