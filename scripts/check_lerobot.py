#!/usr/bin/env python3
"""Load a ``pinchbot dataset export --format lerobot`` folder with LeRobot's own ``LeRobotDataset``.

LeRobot is no dependency of PinchBot (its 0.4 releases pin torch < 2.11); run this with the Python of
a throwaway environment that has it, e.g. (docs/datasets.md says what was checked this way)::

    python3 -m venv /tmp/lerobot-venv
    # torch, numpy, pyarrow from PinchBot's environment:
    echo "$PWD/.venv/lib/python3.11/site-packages" > \
        /tmp/lerobot-venv/lib/python3.11/site-packages/pinchbot-venv.pth
    /tmp/lerobot-venv/bin/pip install --no-deps "lerobot==0.4.*"
    /tmp/lerobot-venv/bin/pip install "datasets>=4,<5" "huggingface-hub>=0.34.2,<0.36" pandas av
    /tmp/lerobot-venv/bin/python scripts/check_lerobot.py STORE.zarr   # or an exported DIR

Given a store, it is exported to a temporary folder first. Every frame LeRobot hands out is compared
with the store's rows; the statistics, tasks, episode ranges and a ``delta_timestamps`` action chunk
are checked; Hugging Face ``datasets`` reads the parquet files with the declared features. Prints one
line per check and exits 1 on the first failure.

torchvision: LeRobot's dataset module imports it at the top, for image transforms a point-cloud
dataset never uses. PyPI's torchvision wheels are built against the CUDA torch; with a CPU-only torch
they cannot load, so when ``import torchvision`` fails this script says so and puts an empty stand-in
module in its place (nothing of it is called for this dataset).
"""

from __future__ import annotations

import argparse
import importlib.machinery
import sys
import tempfile
import types
from pathlib import Path

import numpy as np


def _torchvision_or_stand_in() -> str:
    try:
        import torchvision  # noqa: F401

        return "torchvision imported"
    except Exception as e:  # the CUDA wheel beside a CPU torch: RuntimeError, OSError, ImportError
        for name in [m for m in sys.modules if m == "torchvision" or m.startswith("torchvision.")]:
            del sys.modules[name]
        stub = types.ModuleType("torchvision")
        stub.__spec__ = importlib.machinery.ModuleSpec("torchvision", None)
        stub.transforms = types.ModuleType("torchvision.transforms")
        stub.io = types.ModuleType("torchvision.io")
        stub.set_video_backend = lambda backend: None
        sys.modules.update(
            {"torchvision": stub, "torchvision.transforms": stub.transforms, "torchvision.io": stub.io}
        )
        return (
            f"torchvision cannot be imported ({type(e).__name__}: {str(e)[:80]}); an empty stand-in is used"
        )


def check(condition: bool, what: str) -> None:
    print(("ok    " if condition else "FAIL  ") + what)
    if not condition:
        sys.exit(1)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("path", help="an episode store (exported first) or a LeRobot export folder")
    args = parser.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's pinchbot
    note = _torchvision_or_stand_in()
    print(f"note  {note}")
    import datasets
    import lerobot
    import torch
    from lerobot.datasets.compute_stats import aggregate_stats
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.datasets.utils import dataset_to_policy_features

    from pinchbot.data.lerobot import export_lerobot, read_lerobot
    from pinchbot.data.store import EpisodeStore

    print(f"note  lerobot {lerobot.__version__}, datasets {datasets.__version__}, torch {torch.__version__}")
    src = Path(args.path)
    tmp = tempfile.TemporaryDirectory()
    if (src / ".zattrs").exists():
        root = Path(tmp.name) / "lerobot"
        export_lerobot(src, root)
        episodes = [EpisodeStore(src).episode(k) for k in range(len(EpisodeStore(src)))]
    else:
        root = src
        episodes = list(read_lerobot(root))
    ds = LeRobotDataset("pinchbot/export", root=root)
    frames = sum(ep.length + 1 for ep in episodes)
    check(ds.num_episodes == len(episodes), f"LeRobotDataset(root=...) opens it: {ds.num_episodes} episodes")
    check(len(ds) == frames and ds.meta.total_frames == frames, f"{len(ds)} frames (one per observed state)")
    check(ds.fps == 1 and ds.meta.info["codebase_version"] == "v3.0", "codebase_version v3.0, fps 1")
    n = episodes[0].clouds.shape[1]
    check(
        tuple(ds.meta.shapes["observation.pointcloud"]) == (n, 3), f"observation.pointcloud feature ({n}, 3)"
    )
    i = 0
    for k, ep in enumerate(episodes):
        rng = ds.meta.episodes[k]
        check(
            (rng["dataset_from_index"], rng["dataset_to_index"]) == (i, i + ep.length + 1),
            f"episode {k}: frames {i}..{i + ep.length} in meta/episodes",
        )
        for t in range(ep.length + 1):
            item = ds[i + t]
            cloud = item["observation.pointcloud"]
            ok = cloud.dtype == torch.float32 and np.array_equal(cloud.numpy(), ep.clouds[t])
            action = ep.actions[min(t, ep.length - 1)]
            ok &= np.array_equal(item["action"].numpy(), action)
            ok &= bool(item["action_valid"]) == (t < ep.length)
            ok &= int(item["episode_index"]) == k and int(item["frame_index"]) == t
            ok &= "bowl" in item["task"]
            if not ok:
                check(False, f"episode {k} frame {t}: LeRobot's item equals the store's row")
        i += ep.length + 1
    check(True, f"every item ({i}) equals the store's row: cloud, action, action_valid, indices, task text")
    stats = ds.meta.stats
    check(stats["observation.pointcloud"]["mean"].shape == (3,), "point-cloud statistics per coordinate (3,)")
    all_points = np.concatenate([ep.clouds.reshape(-1, 3) for ep in episodes])
    check(
        np.allclose(stats["observation.pointcloud"]["mean"], all_points.mean(0), atol=1e-7)
        and np.allclose(stats["observation.pointcloud"]["min"], all_points.min(0)),
        "point-cloud mean / min are those of every point of every frame",
    )
    merged = aggregate_stats([stats, stats])  # what MultiLeRobotDataset does with two datasets' stats
    check(
        np.allclose(merged["action"]["mean"], stats["action"]["mean"]),
        "LeRobot's aggregate_stats accepts them",
    )
    policy_features = dataset_to_policy_features(ds.meta.features)
    check(
        policy_features["observation.pointcloud"].shape == (n, 3) and policy_features["action"].shape == (7,),
        "dataset_to_policy_features: observation.pointcloud and action",
    )
    chunked = LeRobotDataset("pinchbot/export", root=root, delta_timestamps={"action": [0.0, 1.0, 2.0]})
    last = episodes[0].length  # the final frame of episode 0: the chunk runs past the episode's end
    item = chunked[last]
    check(
        tuple(item["action"].shape) == (3, 7) and item["action_is_pad"].tolist() == [False, True, True],
        "delta_timestamps action chunk: padded past the episode's end",
    )
    hf = datasets.load_dataset("parquet", data_files=str(root / "data/*/*.parquet"), split="train")
    check(
        isinstance(hf.features["observation.pointcloud"], datasets.Array2D)
        and hf.features["observation.pointcloud"].shape == (n, 3),
        "datasets.load_dataset('parquet') reads observation.pointcloud as Array2D",
    )
    tmp.cleanup()
    print("all checks passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
