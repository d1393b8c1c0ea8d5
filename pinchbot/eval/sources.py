"""Where an evaluation's episodes come from: a trained policy or the scripted demonstrator.

An episode source is a small picklable object (it is sent to worker processes) with

* ``identity()`` — what determines its results (a policy's weights, config and normaliser hashed; not
  its path), the resume key of an evaluation folder;
* ``name`` — a readable description for records and tables;
* ``needs_env`` — whether it acts in the simulator env (the demonstrator runs its own world);
* ``episode(env, spec, goal_ep, cfg, cache_dir, device)`` -> (``EpisodeResult``, env seed, sub-goal spec).

``episode_source(x)`` turns what a user passes (a run directory, ``"demonstrator"``, a zero-argument
policy factory, or a source) into one.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from pinchbot.control.rollout import rollout, score_episode
from pinchbot.control.subgoals import SubgoalSchedule
from pinchbot.eval.goals import DEMONSTRATOR_OFFSET, demonstration
from pinchbot.policy import run_dir as rd
from pinchbot.policy.loading import load_policy

DEMONSTRATOR = "demonstrator"


def policy_subgoal_spec(policy) -> tuple[int, int] | None:
    """(step, count) if ``policy.conditioning == "subgoal"``, else None."""
    if getattr(policy, "conditioning", None) != "subgoal":
        return None
    return int(policy.subgoal_step), int(policy.n_subgoals)


class DemonstratorSource:
    """The scripted demonstrator's own run towards each goal, from the same cylinder with another seed,
    scored like a rollout: the reference the policies are compared with."""

    name = DEMONSTRATOR
    needs_env = False

    def identity(self) -> dict:
        return {"kind": DEMONSTRATOR}

    def episode(self, env, spec, goal_ep, cfg, cache_dir, device):
        env_seed = spec.seed + DEMONSTRATOR_OFFSET
        demo = demonstration(spec.height_m, spec.diameter_cm, env_seed, cache_dir)
        result = score_episode(
            demo.clouds,
            demo.actions,
            goal_ep.clouds[-1],
            cfg.rollout.emd_every_step,
            cfg.rollout.gamma_threshold,
        )
        return result, env_seed, None


class PolicySource:
    """A policy closed-loop in the env: a training run directory, or a picklable zero-argument factory.

    A fresh policy is built per episode (~0.5 s), so no state of an earlier episode (action queue,
    cached point subsets, noise streams) leaks in and a result does not depend on which worker ran it.
    """

    needs_env = True

    def __init__(self, policy):
        self.policy = policy
        if callable(policy):
            self.name = f"{getattr(policy, '__module__', '?')}.{getattr(policy, '__qualname__', '?')}"
        else:
            run = Path(policy)
            if not run.is_dir():
                raise FileNotFoundError(f"{run}: no such training run directory")
            self.name = str(run.resolve())

    def identity(self) -> dict:
        if callable(self.policy):
            return {"kind": "factory", "name": self.name}
        h = hashlib.sha256()
        for f in (rd.CONFIG, rd.NORMALIZER, rd.EMA):
            path = Path(self.policy) / f
            if not path.exists():
                raise FileNotFoundError(f"{path}: missing; is {self.policy} a finished `pinchbot train` run?")
            h.update(f.encode() + b"\0" + path.read_bytes())
        return {"kind": "policy", "sha256": h.hexdigest()}

    def load(self, device: str):
        return self.policy() if callable(self.policy) else load_policy(self.policy, device=device, seed=0)

    def episode(self, env, spec, goal_ep, cfg, cache_dir, device):
        policy = self.load(device)
        sub = policy_subgoal_spec(policy)
        result = rollout(
            env,
            policy,
            cfg.rollout,
            seed=spec.seed,
            options={"height_m": spec.height_m, "goal_cloud": goal_ep.clouds[-1]},
            subgoals=SubgoalSchedule(goal_ep.clouds, *sub) if sub else None,
            policy_seed=spec.seed,
        )
        return result, spec.seed, sub


def episode_source(x):
    """A source from a run directory, ``"demonstrator"``, a policy factory, or a source (returned as is)."""
    if isinstance(x, (DemonstratorSource, PolicySource)):
        return x
    if isinstance(x, str) and x == DEMONSTRATOR:
        return DemonstratorSource()
    return PolicySource(x)
