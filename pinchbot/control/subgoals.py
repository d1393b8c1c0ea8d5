"""Test-time sub-goals from a reference demonstration of the goal (paper Sec. IV-C).

The sub-goal policy is conditioned on intermediate states instead of the final goal. At test time
they come from the goal's reference demonstration: with ``n`` actions executed, the sub-goals are
its states ``n + step, n + 2*step, ..., n + count*step``, each clamped to the final state (so near
the end every sub-goal is the goal itself). Training cuts its samples with the same function
(``pinchbot.data.sampler.subgoal_indices``), so train and test agree by construction.
"""

from __future__ import annotations

import numpy as np

from pinchbot.data.sampler import subgoal_indices as _rule


def subgoal_indices(n_executed: int, step: int, count: int, n_states: int) -> np.ndarray:
    """Indices (count,) into a demonstration's ``n_states`` clouds; clamped to ``n_states - 1``."""
    if step < 1 or count < 1:
        raise ValueError(f"sub-goal step and count must be >= 1, got step={step}, count={count}")
    if n_states < 1:
        raise ValueError(f"the reference demonstration has no states (n_states={n_states})")
    if n_executed < 0:
        raise ValueError(f"n_executed must be >= 0, got {n_executed}")
    return _rule(n_executed, step, count, n_states - 1)


class SubgoalSchedule:
    """Sub-goal clouds along a reference demonstration.

    reference_clouds: (T+1, N, 3) [m], the demonstration's states (``Episode.clouds``).
    step: sub-goal spacing in actions (the policy's training step, 8 in the paper).
    count: number of sub-goals handed to the policy.
    """

    def __init__(self, reference_clouds, step: int, count: int):
        clouds = np.asarray(reference_clouds, dtype=np.float32)
        if clouds.ndim != 3 or clouds.shape[-1] != 3:
            raise ValueError(f"reference_clouds must have shape (T+1, N, 3), got {clouds.shape}")
        subgoal_indices(0, step, count, len(clouds))  # validates step and count
        self.clouds, self.step, self.count = clouds, int(step), int(count)

    def indices(self, n_executed: int) -> np.ndarray:
        return subgoal_indices(n_executed, self.step, self.count, len(self.clouds))

    def at(self, n_executed: int) -> np.ndarray:
        """(count, N, 3) float32 [m]: the sub-goals after ``n_executed`` actions."""
        return self.clouds[self.indices(n_executed)]
