"""How closely a policy reproduces demonstrations: per-state chunk errors in normalised action units.

A policy trained on a set of demonstrations should, at their own states, predict the chunks they
demonstrate. ``chunk_errors`` measures that: at state t of an episode the policy sees what it saw in
training (the state cloud, the previous action, the episode's final cloud as the goal) and its chunk is
compared with the training target (``TrainingSampler.get_batch``: the same padding with the stop token,
the same action frame, unrotated), as the mean absolute difference over the chunk's (T, 8) normalised
entries, each dimension in [-1, 1]. Used by the overfit tests and ``benchmarks/overfit_policy.py``.
"""

from __future__ import annotations

import numpy as np

from ..data.sampler import SamplerConfig, TrainingSampler
from ..frames import HOME_ACTION


def demonstration_observation(episode, t: int) -> dict:
    """The observation at state ``t`` of ``episode`` (goal = its final cloud), as the policy takes it."""
    if not 0 <= t < episode.length:
        raise ValueError(f"demonstration_observation: state {t} outside 0..{episode.length - 1}")
    prev = HOME_ACTION if t == 0 else np.append(episode.actions[t - 1], -1.0)
    return {"point_cloud": episode.clouds[t], "agent_pos": prev, "goal": episode.clouds[-1]}


def chunk_errors(policy, episodes, sampler_config: SamplerConfig, states: int | None = None) -> np.ndarray:
    """(len(episodes), states) mean |predicted - demonstrated| per chunk, normalised units.

    states: the first ``states`` states of each episode (default: all of the shortest episode's).
    The policy's own sampling seed decides its diffusion noise, so the figure is reproducible.
    """
    episodes = list(episodes)
    states = min(ep.length for ep in episodes) if states is None else int(states)
    sampler = TrainingSampler(
        episodes, policy.normalizer, sampler_config, ring_direction=policy.cfg.ring_direction
    )
    errors = np.zeros((len(episodes), states))
    start = 0
    for k, ep in enumerate(episodes):
        if states > ep.length:
            raise ValueError(f"chunk_errors: episode {k} has {ep.length} states, fewer than {states}")
        policy.reset()  # the episode's own history (``policy.ring_direction`` remembers one action)
        for t in range(states):
            target = sampler.get_batch([start + t])["action"][0].numpy()
            obs = demonstration_observation(ep, t)
            chunk = policy.predict_chunk(obs)
            pred = policy.normalizer.normalize_chunk(chunk, obs["agent_pos"], policy.direction_of(obs))
            errors[k, t] = float(np.abs(pred - target).mean())
            policy.terminate(chunk[0], obs)
        start += ep.length
    return errors
