"""The steering MDP: a Gymnasium env whose action is the frozen policy's initial DDIM noise.

One step of :class:`NoiseSteeringEnv` is one replanning of the base policy: the action ``a`` in
[-1, 1]^(horizon*8) becomes the noise ``w = max_sigma * a`` (DSRL's noise space, bounded by the tanh of
SAC's squashed Gaussian), the deterministic DDIM sampler decodes ``w`` into a chunk, and its first
``n_action_steps`` actions are executed in ``PinchPot-v0`` exactly as the closed-loop rollout does
(``pinchbot.control.rollout``: gamma from the policy's termination rule, ``PinchBotPolicy.terminate``;
collision projection; stop after an executed gamma above the threshold; cap on actions). The
observation is the policy's condition vector (state and goal embeddings, the previous action;
``SteeredPolicy.observe``).

Reward per step (mm of Chamfer distance to the goal): the decrease of CD over the chunk, minus
``tear_penalty_mm`` when the clay tore during it, plus ``max(0, stop_bonus_mm - CD)`` when the policy
stopped itself (gamma) within the chunk. An episode's return is thus ``CD_0 - CD_final`` plus the stop
bonus minus the tear penalties.

Episodes are numbered: episode ``e`` draws its goal (diameter, variant) and cylinder height from
``default_rng([seed, e])``; the reset's own seed is ignored, so a resumed run replays the same episodes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from pinchbot.control.projection import project_action
from pinchbot.control.rollout import RolloutConfig
from pinchbot.metrics import chamfer_mm
from pinchbot.policy.steered import SteeredPolicy
from pinchbot.sim.env import PinchPotEnv


@dataclass(frozen=True)
class SteerGoal:
    """One training goal: the goal cloud (N, 3) [m], its nominal diameter [cm] and the cylinder [m]."""

    diameter_cm: float
    height_m: float
    cloud: np.ndarray


@dataclass
class RewardConfig:
    """Reward terms, in mm of CD (see the module doc)."""

    tear_penalty_mm: float = 5.0
    stop_bonus_mm: float = 10.0


class NoiseSteeringEnv(gym.Env):
    """``NoiseSteeringEnv(policy, goals, seed, rollout=None, reward=None)``.

    policy: a ``SteeredPolicy`` (its actor is unused; its model decodes the noise). goals: list of
    :class:`SteerGoal`. ``info`` at an episode's end has ``final_cd_mm``, ``n_actions``,
    ``stopped`` (gamma), ``torn``, ``episode_index`` and ``episode_return``; ``pinches`` counts every
    executed action so far, ``sim_s`` the wall seconds spent in PinchPot-v0's steps and resets.
    """

    metadata = {"render_modes": []}

    def __init__(self, policy: SteeredPolicy, goals, seed: int = 0, rollout=None, reward=None):
        if not goals:
            raise ValueError("NoiseSteeringEnv needs at least one goal")
        self.policy = policy
        self.goals = list(goals)
        self.seed_ = int(seed)
        self.rollout_cfg = rollout or RolloutConfig()
        self.reward_cfg = reward or RewardConfig()
        r = self.rollout_cfg
        self.sim = PinchPotEnv(max_steps=max(r.max_actions, 1), gamma_threshold=r.gamma_threshold)
        self.observation_space = spaces.Box(-np.inf, np.inf, (policy.obs_dim,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (policy.action_dim,), np.float32)
        self.next_episode = 0
        self.pinches = 0
        self.sim_s = 0.0
        self._obs = None

    def counters(self) -> dict:
        """Where the env stands: ``actions`` executed in this episode, ``episode`` (the current one),
        ``next_episode``, ``pinches`` and ``sim_s`` so far (what a checkpoint saves; read across a
        worker process)."""
        return {
            "actions": self._n if self._obs is not None else 0,
            "episode": getattr(self, "episode", self.next_episode),
            "next_episode": self.next_episode,
            "pinches": self.pinches,
            "sim_s": self.sim_s,
        }

    def set_counters(self, next_episode: int, pinches: int, sim_s: float = 0.0) -> None:
        """Continue a checkpointed run: the next reset starts episode ``next_episode``."""
        self.next_episode, self.pinches, self.sim_s = int(next_episode), int(pinches), float(sim_s)

    def episode_setup(self, episode: int) -> tuple[SteerGoal, int]:
        """(goal, env seed) of episode ``episode``."""
        rng = np.random.default_rng([self.seed_, int(episode)])
        goal = self.goals[int(rng.integers(len(self.goals)))]
        return goal, int(rng.integers(2**31))

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.episode = self.next_episode
        self.next_episode += 1
        goal, env_seed = self.episode_setup(self.episode)
        t = time.perf_counter()
        obs, _ = self.sim.reset(seed=env_seed, options={"height_m": goal.height_m, "goal_cloud": goal.cloud})
        self.sim_s += time.perf_counter() - t
        self.policy.reset(seed=env_seed)
        self._obs = obs
        self._goal = np.asarray(obs["goal"], dtype=np.float32)
        self._cloud = np.asarray(obs["point_cloud"], dtype=np.float32)
        self._cd = chamfer_mm(self._cloud, self._goal)
        self._n = 0
        self._torn = False
        self._return = 0.0
        self._cond = self.policy.observe(obs)
        return self._cond.copy(), {"episode_index": self.episode, "goal_cm": goal.diameter_cm}

    def step(self, action):
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        chunk = self.policy.decode(self._cond, action, self._obs)
        r = self.rollout_cfg
        cd_before, torn, stopped = self._cd, False, False
        for raw in chunk[: self.policy.n_action_steps]:
            # The policy's own termination rule sets gamma, as in the rollout (its select_action).
            raw = self.policy.terminate(raw, self._obs, cd_mm=self._cd)
            proj = project_action(raw, self._cloud, step=self._n, cfg=r.projection)
            t = time.perf_counter()
            obs, _rew, _term, _trunc, info = self.sim.step(proj.action)
            self.sim_s += time.perf_counter() - t
            self._n += 1
            self.pinches += 1
            self._obs = obs
            self._cloud = np.asarray(obs["point_cloud"], dtype=np.float32)
            self._cd = float(info["cd_mm"])  # PinchPot-v0's CD of this cloud to this goal (not again)
            torn = torn or bool(np.any(info.get("torn", False)))
            if proj.action[7] > r.gamma_threshold:
                stopped = True
                break
            if self._n >= r.max_actions:
                break
        rc = self.reward_cfg
        reward = cd_before - self._cd - (rc.tear_penalty_mm if torn and not self._torn else 0.0)
        self._torn = self._torn or torn
        if stopped:
            reward += max(0.0, rc.stop_bonus_mm - self._cd)
        truncated = not stopped and self._n >= r.max_actions
        self._return += reward
        info = {"pinches": self.pinches}
        if stopped or truncated:
            info.update(
                final_cd_mm=self._cd,
                n_actions=self._n,
                stopped=stopped,
                torn=self._torn,
                episode_index=self.episode,
                episode_return=self._return,
            )
        self._cond = self.policy.observe(obs)
        return self._cond.copy(), float(reward), stopped, truncated, info
