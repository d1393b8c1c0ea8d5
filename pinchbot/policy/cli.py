"""Sub-command ``pinchbot train``: train a policy variant into a run directory (thin: ``train_policy``)."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser(
        "train",
        help="train a PinchBot policy (diffusion or regression, any variant) on an episode store",
        description="Train a goal- or sub-goal-conditioned policy. Variants are config values, e.g. "
        "sampler.guidance=progress, sampler.conditioning=subgoal, policy.objective=regression, "
        "policy.encoder.name=pointnet, policy.pretrained=DIR, policy.freeze_encoder=true. "
        "Multi-GPU: `accelerate launch -m pinchbot.cli train ...` with the same arguments.",
    )
    p.add_argument(
        "--config",
        default="cpu-small",
        help="preset name (paper, cpu-small) or YAML path (default cpu-small)",
    )
    p.add_argument("--data", required=True, help="episode store (PATH.zarr)")
    p.add_argument(
        "--out", required=True, help="run directory (config, normaliser, weights, logs, checkpoint)"
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out from its last checkpoint (same config required)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE", help="config overrides, e.g. train.steps=500")
    p.set_defaults(func=_train)


def _train(args) -> int:
    from pinchbot.config import load_config
    from pinchbot.policy import run_dir as rd
    from pinchbot.policy.train import TrainConfig, train_policy

    cfg = load_config(TrainConfig, args.config, args.overrides)
    out = train_policy(cfg, args.data, args.out, resume=args.resume, progress=not args.no_progress)
    info = rd.read_run_info(out) or {}
    state = "finished" if info.get("finished") else "stopped"
    print(
        f"{state} at step {info.get('step')}/{info.get('total_steps')}: {out} "
        f"(load with pinchbot.load_policy({str(out)!r}))"
    )
    return 0
