"""Training samples for every policy variant from one sampler (goal / sub-goal, binary / progress).

The whole dataset lives as tensors on the training device; a batch is a handful of index gathers
plus one vectorised rotation, so no per-sample Python or file I/O runs in the training loop.

A sample is one (episode, t) pair, t = 0 .. T-1 (the state before action t). With T actions:

* ``state`` (B, N, 3): cloud t; ``goal`` (B, N, 3): cloud T (the episode's final state);
* ``subgoals`` (B, S, N, 3), S = horizon // subgoal_step: clouds min(t + j * step, T), j = 1..S,
  i.e. clamped to the final state, never past it (only with ``conditioning="subgoal"``);
* ``prev_action`` (B, 8): action t-1, or ``HOME_ACTION`` at t = 0, normalised with
  ``Normalizer.normalize_prev_action`` (its range holds the home pose); its gamma is always -1;
* ``action`` (B, horizon, 8): actions t .. t+horizon-1, indices past T-1 repeat the last action.
  Gamma (column 7) is the gamma of the action whose index is used, so
  ``binary``: +1 on the episode's last action (index T-1) and -1 on every other real action; the
  padding repeats the last action *including its +1* (the policy keeps saying "stop" after the end).
  Among the real actions of an episode +1 appears exactly once (docs/conventions.md [bugs] 2 put it at the end
  of every window). ``progress``: linspace(-1, 1, T)[index] (+1 for a one-action episode).

Everything is normalised (``Normalizer``) and float32. The rotation (angle = k * rotation_step_deg,
k uniform) turns clouds and actions together (``pinchbot.data.augmentation``). With ``canonical=True``
(``policy.canonical_rotation``) every sample is instead rotated by ``canonical_angle_deg`` of its
previous action, so the network sees the previous pinch (the home pose at t = 0) at polar angle 0.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from pinchbot.config import check
from pinchbot.data.augmentation import canonical_angle_deg, n_rotations, rotate_actions, rotate_clouds_torch
from pinchbot.data.normalizer import Normalizer, augmented_range
from pinchbot.frames import HOME_ACTION, STAGE_CENTER_XY_M, array_module, polar_angle_deg, ring_direction


@dataclass
class SamplerConfig:
    """How training samples are cut from demonstrations.

    horizon: prediction horizon, actions per sample (paper 16).
    subgoal_step: actions between sub-goal clouds (paper 8); S = horizon // subgoal_step clouds.
    guidance: "binary" (gamma +1 on the last action only) or "progress" (linspace(-1, 1)).
    conditioning: "goal" (final cloud) or "subgoal" (also the sub-goal clouds).
    rotation_step_deg: augmentation step about the stage axis [deg]; 0 disables augmentation.
    n_points: points per cloud handed to the encoder (<= the stored count; a random subset otherwise).
    """

    horizon: int = 16
    subgoal_step: int = 8
    guidance: str = "binary"
    conditioning: str = "goal"
    rotation_step_deg: float = 2.0
    n_points: int = 2048

    def __post_init__(self):
        check(self.horizon >= 1, f"sampler.horizon must be >= 1, got {self.horizon}")
        check(self.subgoal_step >= 1, f"sampler.subgoal_step must be >= 1, got {self.subgoal_step}")
        check(
            self.conditioning != "subgoal" or self.horizon // self.subgoal_step >= 1,
            f"sampler.subgoal_step ({self.subgoal_step}) must be <= sampler.horizon ({self.horizon}) "
            "for sub-goal conditioning",
        )
        check(
            self.guidance in ("binary", "progress"),
            f"sampler.guidance must be 'binary' or 'progress', got {self.guidance!r}",
        )
        check(
            self.conditioning in ("goal", "subgoal"),
            f"sampler.conditioning must be 'goal' or 'subgoal', got {self.conditioning!r}",
        )
        check(
            0.0 <= self.rotation_step_deg <= 180.0,
            f"sampler.rotation_step_deg must be in [0, 180], got {self.rotation_step_deg}",
        )
        check(self.n_points >= 1, f"sampler.n_points must be >= 1, got {self.n_points}")

    @property
    def n_subgoals(self) -> int:
        return self.horizon // self.subgoal_step


def subgoal_indices(t, step: int, count: int, last):
    """The sub-goal rule training and test time share: the states ``t + step * j``, j = 1..count, each
    clamped to the final state ``last`` (never past it).

    ``t`` and ``last``: ints / numpy arrays or torch tensors of the same shape (one entry per sample);
    returns (..., count) indices of the same kind (``pinchbot.control.subgoals`` at test time).
    """
    xp = array_module(t)
    if xp is np:
        t, last = np.asarray(t), np.asarray(last)
        offsets = step * np.arange(1, count + 1)
    else:
        offsets = step * xp.arange(1, count + 1, device=t.device)
    return xp.minimum(t[..., None] + offsets, last[..., None])


class TrainingSampler:
    """``TrainingSampler(episodes, normalizer, cfg, device="cpu", seed=0, canonical=False)``; len = (episode,
    t) pairs."""

    def __init__(
        self,
        episodes,
        normalizer: Normalizer,
        cfg: SamplerConfig | None = None,
        device="cpu",
        seed: int = 0,
        canonical: bool = False,
        ring_direction: bool = False,
    ):
        import torch

        self.cfg = cfg or SamplerConfig()
        self.canonical = bool(canonical)
        self.ring_direction = bool(ring_direction)
        if self.ring_direction and normalizer.action_frame != "polar-step":
            raise ValueError(
                f"TrainingSampler: ring_direction needs the polar-step action frame, the normaliser's is "
                f"{normalizer.action_frame!r}"
            )
        self.normalizer = normalizer
        self.device = torch.device(device)
        episodes = list(episodes)
        if not episodes:
            raise ValueError("TrainingSampler: no episodes given")
        n_stored = {ep.clouds.shape[1] for ep in episodes}
        if len(n_stored) != 1:
            raise ValueError(f"TrainingSampler: episodes have different point counts {sorted(n_stored)}")
        self.n_stored_points = n_stored.pop()
        if self.cfg.n_points > self.n_stored_points:
            raise ValueError(
                f"sampler.n_points={self.cfg.n_points} exceeds the {self.n_stored_points} stored points"
            )

        lengths = np.array([ep.length for ep in episodes], dtype=np.int64)
        cloud_start = np.concatenate([[0], np.cumsum(lengths + 1)[:-1]])
        action_start = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        ep_idx = np.repeat(np.arange(len(episodes)), lengths)
        t_idx = np.concatenate([np.arange(n) for n in lengths])

        clouds = np.concatenate([ep.clouds for ep in episodes], axis=0)
        actions = np.concatenate([ep.actions for ep in episodes], axis=0).astype(np.float32)
        self._check_augmented_range(actions)

        def dev(a, dtype=torch.float32):
            return torch.as_tensor(np.ascontiguousarray(a), dtype=dtype, device=self.device)

        self.clouds = dev(normalizer.normalize_cloud(clouds.astype(np.float32)))  # (R, N, 3) normalised
        self.actions = dev(actions)  # (sum T, 7) physical: rotation needs physical x, y, Rz
        self._T = dev(lengths[ep_idx], torch.int64)  # per sample
        self._t = dev(t_idx, torch.int64)
        self._ep = ep_idx
        self._cloud0 = dev(cloud_start[ep_idx], torch.int64)
        self._action0 = dev(action_start[ep_idx], torch.int64)
        self._home = dev(HOME_ACTION[:7])
        center = normalizer.normalize_cloud(np.array([*STAGE_CENTER_XY_M, 0.0]))
        self._center_xy_norm = (float(center[0]), float(center[1]))
        self._n_rot = n_rotations(self.cfg.rotation_step_deg)
        self._generator = torch.Generator().manual_seed(int(seed))
        self._fixed_points = torch.randperm(
            self.n_stored_points, generator=torch.Generator().manual_seed(int(seed))
        )[: self.cfg.n_points].to(self.device)
        self._h = torch.arange(self.cfg.horizon, device=self.device)

    def _check_augmented_range(self, actions: np.ndarray) -> None:

        n = self.normalizer
        lo, hi = augmented_range(actions, self.cfg.rotation_step_deg, n.action_frame)
        tol = 1e-4 * np.maximum(n.action_max - n.action_min, 1e-6)
        bad = np.nonzero((lo < n.action_min - tol) | (hi > n.action_max + tol))[0]
        if len(bad):
            warnings.warn(
                f"TrainingSampler: augmented actions leave the normaliser's range in dims {bad.tolist()}; "
                f"fit it with Normalizer.fit(episodes, rotation_step_deg={self.cfg.rotation_step_deg}, "
                f"action_frame={n.action_frame!r})",
                stacklevel=3,
            )

    def __len__(self) -> int:
        return int(self._t.shape[0])

    @property
    def n_rotations(self) -> int:
        return self._n_rot

    def sample_batch(self, batch_size: int, generator=None) -> dict:
        """A random batch: sample indices and rotation steps k drawn uniformly (CPU generator)."""
        import torch

        g = generator or self._generator
        idx = torch.randint(len(self), (batch_size,), generator=g)
        k = torch.randint(self._n_rot, (batch_size,), generator=g)
        points = None
        if self.cfg.n_points < self.n_stored_points:
            points = torch.randperm(self.n_stored_points, generator=g)[: self.cfg.n_points]
        # A canonical sampler draws k too (the same stream of indices and points), but its rotation is
        # each sample's own.
        angles = None if self.canonical else k.to(torch.float32) * self.cfg.rotation_step_deg
        return self.get_batch(idx, angles, points)

    def get_batch(self, indices, angles_deg=None, point_indices=None) -> dict:
        """Deterministic batch for sample ``indices`` (B,) rotated by ``angles_deg`` (B,) [deg] (0 if None;
        a canonical sampler rotates each sample by ``canonical_angle_deg`` of its previous action and
        takes no angles).

        ``point_indices`` picks the cloud points (default: a fixed subset from the seed when
        n_points < stored points, else all). Returns the dict described in the module docstring.
        """
        import torch

        dev = self.device
        idx = torch.as_tensor(indices, dtype=torch.int64).to(dev)
        b = idx.shape[0]
        if self.canonical and angles_deg is not None:
            raise ValueError("get_batch: a canonical sampler rotates each sample itself; pass no angles_deg")
        angles = torch.zeros(b) if angles_deg is None else torch.as_tensor(angles_deg, dtype=torch.float32)
        angles = angles.to(dev).reshape(b)
        if point_indices is None:
            pts = self._fixed_points if self.cfg.n_points < self.n_stored_points else None
        else:
            pts = torch.as_tensor(point_indices, dtype=torch.int64).to(dev)

        T, t, c0, a0 = self._T[idx], self._t[idx], self._cloud0[idx], self._action0[idx]
        prev = torch.where((t > 0)[:, None], self.actions[a0 + torch.clamp(t - 1, min=0)], self._home)
        if self.canonical:
            angles = canonical_angle_deg(prev)
        rows = [c0 + t, c0 + T]  # state, goal
        if self.cfg.conditioning == "subgoal":
            sub = subgoal_indices(t, self.cfg.subgoal_step, self.cfg.n_subgoals, T)
            rows.append((c0[:, None] + sub).reshape(-1))
        cloud_rows = torch.cat(rows)
        clouds = self.clouds[cloud_rows] if pts is None else self.clouds[cloud_rows][:, pts]

        # One rotation for all clouds of a sample: repeat each sample's angle over its clouds.
        n_per = 2 + (self.cfg.n_subgoals if self.cfg.conditioning == "subgoal" else 0)
        ang_rows = (
            torch.cat([angles, angles, angles.repeat_interleave(n_per - 2)])
            if n_per > 2
            else angles.repeat(2)
        )
        clouds = rotate_clouds_torch(clouds, ang_rows, self._center_xy_norm)

        a_idx = torch.minimum(t[:, None] + self._h, T[:, None] - 1)  # (B, H) index within the episode
        chunk = self.actions[a0[:, None] + a_idx]  # (B, H, 7)
        both = rotate_actions(torch.cat([chunk, prev[:, None]], dim=1), angles)
        gamma = self._gamma(a_idx, T)
        direction = None
        if self.ring_direction:
            before = torch.where((t > 1)[:, None], self.actions[a0 + torch.clamp(t - 2, min=0)], self._home)
            direction = ring_direction(
                polar_angle_deg(prev[:, 0], prev[:, 1]), polar_angle_deg(before[:, 0], before[:, 1])
            )
        chunk_norm = self.normalizer.normalize_chunk(both[:, :-1], both[:, -1], direction)
        action = torch.cat([chunk_norm, gamma[..., None]], dim=-1)
        prev = self.normalizer.normalize_prev_action(both[:, -1])
        prev_action = torch.cat([prev, torch.full((b, 1), -1.0, device=dev)], dim=-1)

        out = {"state": clouds[:b], "goal": clouds[b : 2 * b], "prev_action": prev_action, "action": action}
        if direction is not None:
            out["direction"] = direction[:, None]
        if self.cfg.conditioning == "subgoal":
            out["subgoals"] = clouds[2 * b :].reshape(b, self.cfg.n_subgoals, *clouds.shape[1:])
        return {k: v.to(torch.float32).contiguous() for k, v in out.items()}

    def _gamma(self, a_idx, T):
        import torch

        if self.cfg.guidance == "binary":
            return torch.where(a_idx == T[:, None] - 1, 1.0, -1.0).to(torch.float32)
        denom = torch.clamp(T[:, None] - 1, min=1).to(torch.float32)
        prog = -1.0 + 2.0 * a_idx.to(torch.float32) / denom
        return torch.where(T[:, None] == 1, 1.0, prog)

    def episode_and_step(self, index: int) -> tuple[int, int]:
        """Which (episode, t) a sample index refers to."""
        return int(self._ep[int(index)]), int(self._t[int(index)])
