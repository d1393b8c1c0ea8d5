"""The PinchBot policy at run time: observation in metres -> actions in physical units, with an action queue.

Like LeRobot's policies, ``select_action`` predicts a chunk of ``horizon`` (16) actions, hands out the
first ``n_action_steps`` (4) one per call, then replans. Observations are dicts of numpy arrays:

* ``point_cloud`` (N, 3) [m], robot base frame: the current state;
* ``agent_pos`` (8,): the previous action in physical units with gamma (``HOME_ACTION`` at first);
* ``goal`` (N, 3) [m]: the goal cloud (goal variant);
* ``subgoals`` (S, N, 3) [m]: the sub-goal clouds (sub-goal variant).

Clouds with more than the policy's ``n_points`` points are subsampled with a fixed, seeded choice of
indices; fewer points are an error. Sampling noise comes from a ``torch.Generator`` owned by the
policy, so a policy rebuilt from the same run with the same seed predicts exactly the same chunks.
Returned actions are physical ``[x, y, z, Rx, Ry, Rz, d, gamma]``; collision projection and the
workspace clip are the caller's (``pinchbot.control``).

Gamma: with ``policy.termination="chunk"`` (the paper's) each action keeps the gamma its chunk
predicted; with ``"plateau"`` it is +1 when the observed Chamfer distance to the goal has stopped
improving (:func:`plateau_reached`), else -1, decided on every call from that call's observation.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import torch

from pinchbot.data.augmentation import canonical_angle_deg, rotate_actions, rotate_cloud_np
from pinchbot.frames import ACTION_DIM, HOME_ACTION, PHYSICAL_ACTION_DIM, polar_angle_deg, ring_direction
from pinchbot.metrics import chamfer_mm
from pinchbot.policy.modeling import PolicyModel, make_inference_scheduler
from pinchbot.utils.io import validate_cloud


class PinchBotPolicy:
    """``PinchBotPolicy(model, normalizer, device="cpu", seed=0)``; usually from ``load_policy``.

    model: a trained ``PolicyModel`` (EMA weights for inference); normalizer: the run's ``Normalizer``;
    The shapes (horizon, points per cloud, conditioning, sub-goals) are the model's ``PolicySpec``.
    """

    def __init__(self, model: PolicyModel, normalizer, device="cpu", seed: int = 0):
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.normalizer = normalizer
        self.cfg = model.cfg
        spec = model.spec
        self.n_points = int(spec.n_points)
        self.horizon = int(spec.horizon)
        self.n_action_steps = int(self.cfg.n_action_steps)
        self.conditioning = spec.conditioning
        self.subgoal_step = int(spec.subgoal_step)
        self.n_subgoals = model.n_subgoals
        self.scheduler = make_inference_scheduler(self.cfg) if self.cfg.objective == "diffusion" else None
        self._queue: deque = deque()
        self._goal_cd_mm: list[float] = []  # CD of each observed state to the goal (plateau termination)
        self._point_choice: dict[int, np.ndarray] = {}
        self._before_prev: np.ndarray | None = None  # the previous action one executed action ago
        self.generator = torch.Generator()
        self.seed = int(seed)
        self.reset(seed=self.seed)

    # ------------------------------------------------------------------ episode control
    def reset(self, seed: int | None = None) -> None:
        """Clear the action queue; with ``seed``, restart the sampling noise (None: keep the stream)."""
        self._queue.clear()
        self._goal_cd_mm.clear()
        self._before_prev = None
        if seed is not None:
            self.seed = int(seed)
            self.generator.manual_seed(self.seed)

    def select_action(self, observation: dict) -> np.ndarray:
        """The next action (8,) float64 in physical units with gamma; replans when the queue is empty."""
        if not self._queue:
            chunk = self.predict_chunk(observation)
            self._queue.extend(chunk[: self.n_action_steps])
        return self.terminate(self._queue.popleft(), observation)

    def terminate(self, action, observation: dict, cd_mm: float | None = None) -> np.ndarray:
        """A copy of ``action`` (8,) with its gamma as ``policy.termination`` decides it for the action taken
        from ``observation``: the chunk's own ("chunk"), or +1 / -1 by the plateau rule ("plateau", its
        window the longer ``plateau_window_working`` while the chunk's gamma is < 0), which
        records the observation's CD to its goal (``cd_mm`` when the caller has it already). Called once
        per executed action, in order, by ``select_action`` and by anything else that executes chunks
        (the steering env)."""
        action = np.array(action, dtype=np.float64)
        if self.cfg.ring_direction:
            self._before_prev = self._previous_action(observation)
        if self.cfg.termination == "plateau":
            if "goal" not in observation:
                raise ValueError("observation is missing 'goal', needed by policy.termination=plateau")
            if cd_mm is None:
                cd_mm = chamfer_mm(observation["point_cloud"], observation["goal"])
            self._goal_cd_mm.append(float(cd_mm))
            window = self.cfg.plateau_window
            if self.cfg.plateau_window_working and action[PHYSICAL_ACTION_DIM] < 0:  # "still working"
                window = max(window, self.cfg.plateau_window_working)
            stop = plateau_reached(self._goal_cd_mm, window, self.cfg.plateau_gain_mm)
            action[PHYSICAL_ACTION_DIM] = 1.0 if stop else -1.0
        return action

    # ------------------------------------------------------------------ prediction
    def predict_chunk(self, observation: dict) -> np.ndarray:
        """A full chunk (horizon, 8) float64 in physical units with gamma (does not touch the queue)."""
        batch = self._observation_batch(observation)
        with torch.no_grad():
            cond = self.model.condition(batch)
            k = self.cfg.samples if self.cfg.objective == "diffusion" else 1
            chunks = self.model.sample(cond.expand(k, -1), self.scheduler, self.generator)
            chunk = reduce_samples(chunks, self.n_action_steps, self.cfg.sample_reduce)
        return self.to_physical(chunk, observation)

    def to_physical(self, chunk: torch.Tensor, observation: dict) -> np.ndarray:
        """A normalised chunk (horizon, 8) the network predicted for ``observation`` -> physical
        world-frame actions (horizon, 8) float64: the action frame undone (in "polar-step" the phi steps
        summed from the observation's previous action) and, with ``policy.canonical_rotation``, the
        rotation the network saw the observation in."""
        prev = self._previous_action(observation)
        angle = self._canonical_angle(observation)
        seen_prev = rotate_actions(prev, angle) if angle else prev
        out = self.normalizer.unnormalize_chunk(
            chunk.double().cpu().numpy(), seen_prev, self.direction_of(observation)
        )
        return rotate_actions(out, -angle) if angle else out

    @staticmethod
    def _previous_action(observation: dict) -> np.ndarray:
        return np.asarray(observation["agent_pos"], dtype=np.float64).reshape(-1)[:PHYSICAL_ACTION_DIM].copy()

    def direction_of(self, observation: dict):
        """With ``policy.ring_direction``: +-1 (array of shape ()), the way round the stage axis the step
        to the observation's previous action went from the one before it (the previous action
        ``terminate`` was shown; the home pose at the first two actions of an episode); else None."""
        if not self.cfg.ring_direction:
            return None
        prev = self._previous_action(observation)
        before = self._before_prev if self._before_prev is not None else HOME_ACTION[:PHYSICAL_ACTION_DIM]
        return np.asarray(
            ring_direction(polar_angle_deg(prev[0], prev[1]), polar_angle_deg(before[0], before[1])),
            dtype=np.float64,
        )

    def _canonical_angle(self, observation: dict) -> float:
        """With ``policy.canonical_rotation``: the rotation about the stage axis that puts the previous
        action at polar angle 0 (the network sees every observation so); else 0."""
        if not self.cfg.canonical_rotation:
            return 0.0
        prev = np.asarray(observation["agent_pos"], dtype=np.float64).reshape(-1)
        return float(canonical_angle_deg(prev))

    def embed(self, clouds, batch_size: int = 64) -> np.ndarray:
        """Clouds (B, N, 3) [m] -> embeddings (B, embed_dim) float32 (encoder + head, e.g. for T-SNE)."""
        arr = np.asarray(clouds)
        if arr.ndim == 2:
            arr = arr[None]
        if arr.ndim != 3 or arr.shape[-1] != 3:
            raise ValueError(f"embed: clouds must have shape (B, N, 3), got {arr.shape}")
        out = []
        with torch.no_grad():
            for start in range(0, len(arr), batch_size):
                part = np.stack(
                    [
                        self._cloud(c, f"clouds[{start + i}]")
                        for i, c in enumerate(arr[start : start + batch_size])
                    ]
                )
                out.append(self.model.embed(torch.as_tensor(part, device=self.device)).float().cpu().numpy())
        return np.concatenate(out, axis=0) if out else np.zeros((0, self.cfg.embed_dim), np.float32)

    # ------------------------------------------------------------------ observation -> normalised tensors
    def _cloud(self, points, name: str, angle_deg: float = 0.0) -> np.ndarray:
        """(N, 3) [m] -> (n_points, 3) float32 normalised, turned by ``angle_deg`` about the stage axis."""
        pts = validate_cloud(points, name=name)
        n = len(pts)
        if n < self.n_points:
            raise ValueError(f"{name}: has {n} points, the policy needs at least n_points={self.n_points}")
        if n > self.n_points:
            if n not in self._point_choice:
                rng = np.random.default_rng(self.seed)
                self._point_choice[n] = np.sort(rng.choice(n, self.n_points, replace=False))
            pts = pts[self._point_choice[n]]
        if angle_deg:
            pts = rotate_cloud_np(pts, angle_deg)
        return self.normalizer.normalize_cloud(pts).astype(np.float32)

    def _observation_batch(self, obs: dict) -> dict:
        for key in ("point_cloud", "agent_pos"):
            if key not in obs:
                raise ValueError(f"observation is missing {key!r} (has {sorted(obs)})")
        prev = np.asarray(obs["agent_pos"], dtype=np.float64).reshape(-1)
        if prev.shape == (PHYSICAL_ACTION_DIM,):
            prev = np.append(prev, -1.0)
        if prev.shape != (ACTION_DIM,) or not np.all(np.isfinite(prev)):
            raise ValueError(
                "observation agent_pos must be 8 finite numbers (previous action with gamma), "
                f"got {prev.tolist()}"
            )
        # The training samples carry gamma -1 in the previous action (docs/conventions.md [action]:
        # HOME_ACTION + gamma -1).
        prev[PHYSICAL_ACTION_DIM] = -1.0

        def t(a):
            return torch.as_tensor(np.asarray(a, dtype=np.float32)[None], device=self.device)

        angle = self._canonical_angle(obs)
        if angle:
            prev = rotate_actions(prev, angle)
        batch = {
            "state": t(self._cloud(obs["point_cloud"], "observation point_cloud", angle)),
            "prev_action": t(self.normalizer.normalize_prev_action(prev)),
        }
        if self.cfg.ring_direction:
            batch["direction"] = t([self.direction_of(obs)])
        if self.conditioning == "goal":
            if "goal" not in obs:
                raise ValueError(
                    "observation is missing 'goal' (the goal cloud), needed by a goal-conditioned policy"
                )
            batch["goal"] = t(self._cloud(obs["goal"], "observation goal", angle))
        else:
            if "subgoals" not in obs:
                raise ValueError(
                    f"observation is missing 'subgoals' ({self.n_subgoals}, N, 3), needed by a "
                    "sub-goal-conditioned policy"
                )
            sub = np.asarray(obs["subgoals"])
            if sub.ndim != 3 or len(sub) != self.n_subgoals:
                raise ValueError(
                    f"observation subgoals must have shape ({self.n_subgoals}, N, 3), got {sub.shape}"
                )
            batch["subgoals"] = t(
                np.stack([self._cloud(c, f"observation subgoals[{i}]", angle) for i, c in enumerate(sub)])
            )
        return batch


def reduce_samples(chunks: torch.Tensor, n_executed: int, how: str = "medoid") -> torch.Tensor:
    """(K, horizon, 8) normalised chunks -> one (horizon, 8): the medoid over the first ``n_executed``
    actions (the chunk with the least summed Euclidean distance to the others) or the mean."""
    if len(chunks) == 1:
        return chunks[0]
    if how == "mean":
        return chunks.mean(dim=0)
    head = chunks[:, :n_executed].reshape(len(chunks), -1)
    return chunks[int(torch.cdist(head, head).sum(dim=1).argmin())]


def plateau_reached(cd_mm, window: int, gain_mm: float) -> bool:
    """Whether the best CD so far (``cd_mm``: one value per observed state, in order) improved by less
    than ``gain_mm`` over the last ``window`` actions. False until ``window`` actions have been taken."""
    if len(cd_mm) <= window:
        return False
    best = np.minimum.accumulate(np.asarray(cd_mm, dtype=np.float64))
    return bool(best[-1 - window] - best[-1] < gain_mm)
