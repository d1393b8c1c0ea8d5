"""Closed-loop control: the one rollout loop, collision projection, test-time sub-goals.

* :mod:`pinchbot.control.rollout` — ``rollout(env, policy, RolloutConfig(...))``: observe, ask the
  policy, project, execute, until gamma > threshold or the action cap; per-step records.
* :mod:`pinchbot.control.projection` — ``project_action(action, cloud, step, ProjectionConfig())``
  (paper Sec. IV-E).
* :mod:`pinchbot.control.subgoals` — ``SubgoalSchedule(reference_clouds, step, count).at(n)``.
"""
