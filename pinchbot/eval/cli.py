"""Sub-commands: ``metrics`` (and the evaluation commands)."""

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


def _metrics(args) -> int:
    from pinchbot.eval.metrics import compare_clouds
    from pinchbot.utils.io import load_cloud

    a, b = load_cloud(args.cloud_a), load_cloud(args.cloud_b)
    result = compare_clouds(a, b, with_emd=len(a) == len(b))
    if len(a) != len(b):
        result["emd_mm"] = None
        result["note"] = f"EMD skipped: clouds have {len(a)} and {len(b)} points"
    print(json.dumps(result, indent=2))
    return 0
