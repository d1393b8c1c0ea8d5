"""Collect demonstrations with the scripted demonstrator into an episode store."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from tqdm import tqdm

from pinchbot.data.store_writer import EpisodeStoreWriter
from pinchbot.perception.rig import Rig, default_rig, load_rig, rig_to_dict
from pinchbot.sim.camera_episodes import observe_episode
from pinchbot.sim.demonstrator import DIAMETER_RANGE_M, demonstrate
from pinchbot.sim.env import OBSERVATIONS
from pinchbot.sim.world import HEIGHT_RANGE_M
from pinchbot.utils.executor import Executor, LocalExecutor


def plan_episodes(n: int, seed: int, diameters_m=None, heights_m=None) -> list[tuple[float, float, int]]:
    """(height [m], diameter [m], seed) per episode: episode i has seed ``seed + i``; values cycle
    through the given lists or are drawn uniformly from 5-8 cm / 7-12 cm (seeded by ``seed``)."""
    rng = np.random.default_rng(seed)
    plan = []
    for i in range(n):
        h = heights_m[i % len(heights_m)] if heights_m else rng.uniform(*HEIGHT_RANGE_M)
        d = diameters_m[i % len(diameters_m)] if diameters_m else rng.uniform(*DIAMETER_RANGE_M)
        plan.append((round(float(h), 4), round(float(d), 4), seed + i))
    return plan


def _run(job):
    height, diameter, seed, rig, frames_dir = job
    ep = demonstrate(height, diameter, seed)
    if rig is None:
        return ep
    # The demonstrator sees the true clay (as a person does); the stored states are what the rig sees.
    return observe_episode(ep, rig, frames_dir=frames_dir)


def collect_demonstrations(
    out,
    n: int,
    seed: int = 0,
    diameters_m=None,
    heights_m=None,
    workers: int = 1,
    overwrite: bool = False,
    progress: bool = True,
    executor: Executor | None = None,
    observation: str = "oracle",
    rig=None,
    frames_dir=None,
) -> Path:
    """Run ``n`` demonstrations into the zarr store ``out``, committing each finished episode.

    A killed collection leaves ``out`` readable up to its last finished episode
    (``EpisodeStore(out, partial=True)``); calling again with the same arguments resumes it and
    ends with the same store as an uninterrupted run. ``overwrite`` replaces only an episode store
    (moved aside to ``.NAME.old`` until the new one is complete). executor: where the demonstrations
    run (``pinchbot.utils.executor``; default ``LocalExecutor(workers)``); the store is the same for
    every executor and worker count.

    observation: "oracle" stores samples of the true clay surface; "cameras" stores what the camera
    rig (``rig``: a Rig, a rig file path or None for the default rig) sees of the same states (same
    actions). The store's ``observation`` attribute records which. With cameras, ``frames_dir`` keeps
    the raw RGB-D frames too: ``frames_dir/episode_000000/`` etc., recorded-frames folders.
    """
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if observation not in OBSERVATIONS:
        raise ValueError(f"observation must be one of {OBSERVATIONS}, got {observation!r}")
    rig_obj = None
    if observation == "cameras":
        rig_obj = rig if isinstance(rig, Rig) else (default_rig() if rig is None else load_rig(rig))
    if frames_dir is not None and rig_obj is None:
        raise ValueError("raw frames can only be kept with camera observations (--observation cameras)")
    planned = plan_episodes(n, seed, diameters_m, heights_m)
    for h, d, _ in planned:
        if not (
            HEIGHT_RANGE_M[0] <= h <= HEIGHT_RANGE_M[1] and DIAMETER_RANGE_M[0] <= d <= DIAMETER_RANGE_M[1]
        ):
            raise ValueError(
                f"heights must be in 5-8 cm and diameters in 7-12 cm, got {h * 100:.1f} / {d * 100:.1f} cm"
            )
    attrs = {
        "collected_by": "pinchbot collect (scripted demonstrator)",
        "collect_seed": seed,
        "observation": observation,
    }
    if rig_obj is not None:
        attrs["rig"] = rig_to_dict(rig_obj)
    # Durable: every finished episode is committed; the same command resumes after the last one.
    plan = {"episodes": n, "jobs": [list(j) for j in planned], "observation": observation}
    writer = EpisodeStoreWriter(out, attrs=attrs, overwrite=overwrite, plan=plan)
    jobs = [
        (h, d, s, rig_obj, None if frames_dir is None else str(Path(frames_dir) / f"episode_{i:06d}"))
        for i, (h, d, s) in enumerate(planned)
    ][writer.resumed :]
    bar = tqdm(total=n, initial=writer.resumed, desc="demonstrations", unit="ep", disable=not progress)
    try:
        for ep in (executor or LocalExecutor(workers)).map(_run, jobs):
            writer.add(ep)
            bar.update()
        return writer.finish()
    except BaseException:
        writer.abort()
        raise
    finally:
        bar.close()
