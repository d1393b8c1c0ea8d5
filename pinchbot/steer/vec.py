"""The steering loop's vectorised env (Stable-Baselines3): one :class:`NoiseSteeringEnv`, in this process
or in a worker process, with SAC's gradient step taken while the env steps.

One transition of the loop is SAC choosing a noise (this process), then the env decoding it and
simulating up to 4 pinches (``NoiseSteeringEnv.step``), then one gradient step. The env's part does not
need the gradient step and the gradient step does not need the env's: the wrapper
(``update_while_stepping()``) takes the step between sending the actions and receiving the results,
so with the env in a worker
(``SteerConfig.env_worker``, SB3's ``SubprocVecEnv``) the two run at once on two cores. The gradient step
then samples from the replay buffer as it stands before the transition being simulated, and the
action of that transition was chosen by the actor before the step: the actor acting is one update
behind the one SB3's own loop would act with. In this process (``DummyVecEnv``, which steps in
``step_wait``) the same calls run in the same order one after the other, so both give the same numbers
(``tests/test_steer.py``): the env draws only from its own seeded generators.
"""

from __future__ import annotations

import contextlib
import functools
import os

import torch

from pinchbot.policy.loading import load_policy
from pinchbot.policy.steered import steered_from_base
from pinchbot.steer.env import NoiseSteeringEnv
from pinchbot.utils.executor import die_with_parent

# What a call on the worker's pipe raises once the worker has gone.
PIPE_ERRORS = (EOFError, BrokenPipeError, ConnectionResetError)


@contextlib.contextmanager
def _worker_death_reported():
    """A call on a dead worker's pipe -> one line saying so (the worker's own error is on stderr)."""
    try:
        yield
    except PIPE_ERRORS as e:
        died = "steer: the steering env's worker process died (its error is printed above)"
        raise RuntimeError(died) from e


def make_env(base_run: str, goals, seed: int, max_sigma: float, rollout, reward) -> NoiseSteeringEnv:
    """The steering env of a run, its frozen policy loaded from ``base_run`` (in whichever process calls
    it); single-threaded torch, as ``steer`` runs (same numbers at any core count). Its decoder (the
    ONNX export) is built here, once, rather than inside the first transition."""
    torch.set_num_threads(1)
    steered = steered_from_base(load_policy(base_run, seed=seed), None, max_sigma)
    steered.decoder()
    return NoiseSteeringEnv(steered, goals, seed, rollout, reward)


@functools.cache
def update_while_stepping():
    """The class ``UpdateWhileStepping(venv, update=None)``, a Stable-Baselines3 ``VecEnvWrapper``:
    ``update()`` (set by the SAC that owns it) runs after a step's actions are sent and before its
    results are received (see the module doc). Built on first use: SB3 is the optional ``rl`` extra."""
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class UpdateWhileStepping(VecEnvWrapper):
        def __init__(self, venv, update=None):
            super().__init__(venv)
            self.update = update

        def reset(self):
            with _worker_death_reported():
                return self.venv.reset()

        def step_async(self, actions) -> None:
            self.venv.step_async(actions)

        def step_wait(self):
            if self.update is not None:
                self.update()
            with _worker_death_reported():
                return self.venv.step_wait()

    return UpdateWhileStepping


def steer_vec_env(base_run, goals, cfg):
    """The loop's env (an ``UpdateWhileStepping``) for a ``SteerConfig``: in a worker process when
    ``cfg.env_worker``, else here."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    wrapper = update_while_stepping()
    fn = functools.partial(
        make_env, str(base_run), list(goals), cfg.seed, cfg.max_sigma, cfg.rollout, cfg.reward
    )
    if not cfg.env_worker:
        return wrapper(DummyVecEnv([fn]))
    with _worker_death_reported():
        return wrapper(worker_vec_env([fn]))


class _DyingWithParent:
    """An env factory that first makes its worker process die with the process that started it (a
    SIGKILLed ``steer`` leaves no env worker simulating on; ``utils.executor.die_with_parent``)."""

    def __init__(self, fn, parent_pid: int):
        self.fn, self.parent_pid = fn, parent_pid

    def __call__(self):
        die_with_parent(self.parent_pid)
        return self.fn()


def worker_vec_env(env_fns):
    """``SubprocVecEnv(env_fns)`` whose workers die with this process: started with "spawn" (SB3's
    default "forkserver" would make the fork server, not this process, their parent)."""
    from stable_baselines3.common.vec_env import SubprocVecEnv

    return SubprocVecEnv([_DyingWithParent(fn, os.getpid()) for fn in env_fns], start_method="spawn")


def as_loop_env(env):
    """``env`` as the loop's env: unchanged if it is one, else a ``NoiseSteeringEnv`` built in this
    process, wrapped."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    wrapper = update_while_stepping()
    return env if isinstance(env, wrapper) else wrapper(DummyVecEnv([lambda: env]))
