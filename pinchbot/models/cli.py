"""``pinchbot pretrain``: reconstruction pre-training of a point-cloud encoder (a thin wrapper)."""

from __future__ import annotations

import argparse


def register(sub) -> None:
    p = sub.add_parser(
        "pretrain",
        help="pre-train a point-cloud encoder (DP3 PointNet / PointBERT) on shape reconstruction",
        description=(
            "Pre-train an encoder + decoder to reconstruct clouds (Chamfer loss). SOURCE is 'builtin' "
            "(offline corpus; options like builtin:seed=7,n=512,clay=0.25), a ShapeNet55-layout folder "
            "(train.txt/test.txt + .npy clouds) or a folder of meshes (.obj/.ply/.stl/.off). Writes "
            "encoder.safetensors + encoder.json, config.yaml, run.json, checkpoint/, log.csv, metrics.json "
            "(held-out CD in mm before and after training) to --out."
        ),
    )
    p.add_argument("--encoder", choices=("pointnet", "pointbert"), default=None, help="default: pointnet")
    p.add_argument(
        "--preset", choices=("paper", "small"), default=None, help="encoder size preset (default: small)"
    )
    p.add_argument("--data", default="builtin", metavar="SOURCE", help="training shapes (default: builtin)")
    p.add_argument("--eval-data", default=None, metavar="SOURCE", help="held-out shapes (default: see docs)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--steps", type=int, default=None, help="training steps (default 2000)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--config", default=None, help="a pretrain preset name or YAML file (PretrainConfig)")
    p.add_argument(
        "--resume",
        dest="resume",
        action="store_true",
        default=True,
        help="continue from the checkpoint in --out (default)",
    )
    p.add_argument(
        "--no-resume", dest="resume", action="store_false", help="refuse an --out that already holds a run"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument(
        "overrides",
        nargs="*",
        metavar="KEY=VALUE",
        help="config overrides, e.g. batch_size=16 n_points=1024 encoder.depth=6",
    )
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    import json

    from pinchbot.config import apply_overrides, from_dict, read_yaml_source
    from pinchbot.models.pretrain import PretrainConfig, pretrain

    data = read_yaml_source(args.config)
    encoder = data.setdefault("encoder", {})
    encoder["name"] = args.encoder or encoder.get("name", "pointnet")
    encoder["preset"] = args.preset or encoder.get("preset", "small")
    data["data"] = args.data
    if args.eval_data is not None:
        data["eval_data"] = args.eval_data
    if args.steps is not None:
        data["steps"] = args.steps
    if args.seed is not None:
        data["seed"] = args.seed
    cfg = from_dict(PretrainConfig, apply_overrides(data, args.overrides))
    metrics = pretrain(cfg, args.out, resume=args.resume, progress=not args.quiet)
    print(json.dumps(metrics, indent=2))
    return 0
