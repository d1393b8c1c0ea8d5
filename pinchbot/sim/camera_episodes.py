"""Episodes seen through the simulated cameras: replay an episode's actions and observe every state.

The simulator is deterministic, so an episode's states are re-created from its initial cylinder and
actions; each is captured by ``SimCameras`` from the observation pose and fused. Used by
``pinchbot collect --observation cameras`` and ``pinchbot view``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pinchbot.data.episode import Episode
from pinchbot.data.store import read_episodes
from pinchbot.data.store_writer import write_episodes
from pinchbot.frames import pose_matrix
from pinchbot.perception.pipeline import fuse
from pinchbot.perception.recording import FrameRecorder
from pinchbot.perception.rig import Rig, default_rig, rig_to_dict
from pinchbot.sim.cameras import NoiseModel, SimCameras
from pinchbot.sim.gripper import ToolPose
from pinchbot.sim.world import ClayWorld
from pinchbot.utils.executor import LocalExecutor


def episode_frames(
    episode, rig: Rig, noise: NoiseModel | None = None, seed: int | None = None, max_steps=None
):
    """Yield (frames, pinch_pose) for every state of ``episode``: its actions replayed from the same
    cylinder (the simulator is deterministic), each state seen by ``SimCameras`` from the observation
    pose (capture seeded by ``(seed, t)``); pinch_pose is the 4x4 tool pose of the action taken from
    that state (None for the final state). ``seed`` defaults to the episode's seed."""

    seed = max(episode.seed if seed is None else seed, 0)
    cams = SimCameras(rig, noise=noise, seed=seed)
    world = ClayWorld(seed=seed)
    world.reset(episode.initial_height_m, seed=seed)
    n = episode.length + 1 if max_steps is None else min(episode.length + 1, max_steps)
    for t in range(n):
        frames = cams.capture(world, seed=observation_seed(seed, t))
        pose = None
        if t < episode.length:
            tool = ToolPose.from_action(episode.actions[t])
            pose = pose_matrix(tool.position_m, tool.rotation)
        yield frames, pose
        if t < episode.length:
            world.pinch(episode.actions[t])


def observation_seed(seed: int, t: int) -> int:
    """The capture / fusion seed of observation ``t`` of a run seeded ``seed``."""
    return int(np.random.default_rng([seed, t]).integers(2**31))


def observe_episode(
    episode,
    rig: Rig,
    noise: NoiseModel | None = None,
    seed: int | None = None,
    n_points=None,
    frames_dir=None,
):
    """The episode as the camera rig sees it (see :func:`episode_frames`): a new Episode with the same
    actions and meta, the fused camera clouds, and ``info["observation"] = "cameras"``. With
    ``frames_dir`` the raw RGB-D frames are kept there too (a recorded-frames folder, PNG-compressed)."""

    seed = max(episode.seed if seed is None else seed, 0)
    n_points = episode.clouds.shape[1] if n_points is None else n_points
    recorder = None if frames_dir is None else FrameRecorder(frames_dir, rig, overwrite=True)
    clouds = []
    for t, (frames, _) in enumerate(episode_frames(episode, rig, noise, seed)):
        clouds.append(fuse(frames, rig, n_points, seed=observation_seed(seed, t)))
        if recorder is not None:
            recorder.add(frames)
    return Episode(
        clouds=np.stack(clouds),
        actions=episode.actions,
        initial_height_m=episode.initial_height_m,
        goal_diameter_m=episode.goal_diameter_m,
        seed=episode.seed,
        source=episode.source,
        info={**episode.info, "observation": "cameras"},
    )


def _observe_job(job):
    episode, rig = job
    return observe_episode(episode, rig)


def observe_store(src, out, rig: Rig | None = None, workers: int = 1, say=print):
    """The episode store ``src`` seen through the camera rig (:func:`observe_episode` per episode,
    ``workers`` processes; the result does not depend on their number) written to the store ``out``
    with attributes ``observation="cameras"`` and the rig. An existing ``out`` is returned as it is."""
    out = Path(out)
    if out.exists():
        return out
    rig = default_rig() if rig is None else rig
    eps = read_episodes(src)
    say(f"observing {len(eps)} demonstrations through the cameras ({workers} worker(s))")
    seen = list(LocalExecutor(workers).map(_observe_job, [(ep, rig) for ep in eps]))
    write_episodes(out, seen, attrs={"observation": "cameras", "rig": rig_to_dict(rig)})
    return out
