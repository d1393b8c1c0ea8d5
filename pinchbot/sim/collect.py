"""Collect demonstrations with the scripted demonstrator into an episode store."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pinchbot.sim.demonstrator import DIAMETER_RANGE_M, demonstrate
from pinchbot.sim.world import HEIGHT_RANGE_M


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


OBSERVATIONS = ("oracle", "cameras")


def _run(job):
    height, diameter, seed, rig, frames_dir = job
    ep = demonstrate(height, diameter, seed)
    if rig is None:
        return ep
    from pinchbot.sim.camera_episodes import observe_episode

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
    observation: str = "oracle",
    rig=None,
    frames_dir=None,
) -> Path:
    """Run ``n`` demonstrations and write them atomically to the zarr store ``out``.

    observation: "oracle" stores samples of the true clay surface; "cameras" stores what the camera
    rig (``rig``: a Rig, a rig file path or None for the default rig) sees of the same states
    (same actions). The store's ``observation`` attribute records which. With cameras, ``frames_dir``
    keeps the raw RGB-D frames too: ``frames_dir/episode_000000/`` etc., recorded-frames folders."""
    from tqdm import tqdm

    from pinchbot.data.store import EpisodeStoreWriter

    if observation not in OBSERVATIONS:
        raise ValueError(f"observation must be one of {OBSERVATIONS}, got {observation!r}")
    rig_obj = None
    if observation == "cameras":
        from pinchbot.perception.rig import Rig, default_rig, load_rig, rig_to_dict

        rig_obj = rig if isinstance(rig, Rig) else (default_rig() if rig is None else load_rig(rig))
    if frames_dir is not None and rig_obj is None:
        raise ValueError("raw frames can only be kept with camera observations (--observation cameras)")
    jobs = [
        (h, d, s, rig_obj, None if frames_dir is None else str(Path(frames_dir) / f"episode_{i:06d}"))
        for i, (h, d, s) in enumerate(plan_episodes(n, seed, diameters_m, heights_m))
    ]
    for h, d, *_ in jobs:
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
    writer = EpisodeStoreWriter(out, attrs=attrs, overwrite=overwrite)
    bar = tqdm(total=n, desc="demonstrations", unit="ep", disable=not progress)
    try:
        if workers > 1:
            import multiprocessing as mp

            with mp.get_context("fork").Pool(workers) as pool:
                for ep in pool.imap(_run, jobs):
                    writer.add(ep)
                    bar.update()
        else:
            for job in jobs:
                writer.add(_run(job))
                bar.update()
        return writer.finish()
    except BaseException:
        writer.abort()
        raise
    finally:
        bar.close()
