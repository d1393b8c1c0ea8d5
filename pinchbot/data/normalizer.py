"""Action and point-cloud normalisation; its statistics travel with every checkpoint.

Actions: each of the 7 physical dimensions is min-max mapped to [-1, 1] with statistics fitted on
the data; gamma (column 7 of an 8-D action) is already in [-1, 1] and passes through unchanged.
A dimension with zero range maps to 0 at its value (offset by the mid-point, scale 1).
Clouds: ``(p - REFERENCE_CLOUD_CENTER_M) * REFERENCE_CLOUD_SCALE`` (x10), as in the reference.

Action frame (``action_frame``, see ``frames.to_action_frame``): "world" (the paper's, the
reference's) normalises the physical action; "radial" and "polar" first express Rz (and for "polar"
also x, y) relative to the pinch's polar angle about the stage centre, so that a pinch across the
wall looks the same wherever on the wall it is, and map back after un-normalising. Under rotation
augmentation the network then no longer has to learn Rz as a saw-tooth of the pinch's polar angle
(with a jump at the window's edge). ``action_min``/``action_max`` are ranges in the action frame.

The previous action is conditioning (Diffusion Policy's ``agent_pos``), normalised with its own
range: the action range widened to hold the home pose, which lies far outside the demonstrated
``d`` and ``z`` (4 cm versus 0.8-1.6 cm in d). Normalised with the action range the home pose
would sit at about +10 in d, an outlier condition at t = 0 that the diffusion policy fits badly.
"""

from __future__ import annotations

import json
from collections.abc import Iterable

import numpy as np

from pinchbot.data.augmentation import rotate_actions, rotation_angles_deg
from pinchbot.frames import (
    ACTION_FRAMES,
    HOME_ACTION,
    PHYSICAL_ACTION_DIM,
    REFERENCE_CLOUD_CENTER_M,
    REFERENCE_CLOUD_SCALE,
    from_action_frame,
    phi_from_steps,
    phi_steps,
    polar_angle_deg,
    to_action_frame,
)

_ZERO_RANGE = 1e-9


def _like(ref, values: np.ndarray):
    """``values`` as an array of ``ref``'s kind (numpy, or torch with ref's dtype/device)."""
    if type(ref).__module__.startswith("torch"):
        import torch

        return torch.as_tensor(
            values, dtype=ref.dtype if ref.is_floating_point() else torch.float32, device=ref.device
        )
    return values.astype(np.result_type(np.asarray(ref).dtype, np.float32), copy=False)


def _affine_stats(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mid-point, half-range) mapping [lo, hi] to [-1, 1]; a zero range keeps scale 1."""
    half = (hi - lo) / 2.0
    return (hi + lo) / 2.0, np.where(half > _ZERO_RANGE, half, 1.0)


class Normalizer:
    """``Normalizer(action_min, action_max, action_frame=...)``: (7,) each, ranges in the action frame
    (``frames.to_action_frame``; [m, deg] physical for "world"); or ``Normalizer.fit(episodes)``."""

    def __init__(
        self,
        action_min,
        action_max,
        cloud_center=REFERENCE_CLOUD_CENTER_M,
        cloud_scale: float = REFERENCE_CLOUD_SCALE,
        action_frame: str = "world",
    ):
        if action_frame not in ACTION_FRAMES:
            raise ValueError(f"Normalizer: action frame must be one of {ACTION_FRAMES}, got {action_frame!r}")
        self.action_frame = action_frame
        self.action_min = np.asarray(action_min, dtype=np.float64).reshape(-1)
        self.action_max = np.asarray(action_max, dtype=np.float64).reshape(-1)
        if self.action_min.shape != (PHYSICAL_ACTION_DIM,) or self.action_max.shape != (PHYSICAL_ACTION_DIM,):
            raise ValueError(
                f"Normalizer: action_min/action_max must have 7 entries, got "
                f"{self.action_min.shape} and {self.action_max.shape}"
            )
        if not (np.all(np.isfinite(self.action_min)) and np.all(np.isfinite(self.action_max))):
            raise ValueError("Normalizer: action statistics hold NaN or inf")
        if np.any(self.action_max < self.action_min):
            raise ValueError(
                "Normalizer: action_max < action_min in dims "
                f"{np.nonzero(self.action_max < self.action_min)[0].tolist()}"
            )
        self.cloud_center = np.asarray(cloud_center, dtype=np.float64).reshape(3)
        self.cloud_scale = float(cloud_scale)
        if not self.cloud_scale > 0:
            raise ValueError(f"Normalizer: cloud_scale must be > 0, got {cloud_scale}")
        self._stats = {"action": _affine_stats(self.action_min, self.action_max)}
        home = to_action_frame(HOME_ACTION[:PHYSICAL_ACTION_DIM].astype(np.float64), action_frame)
        self._stats["prev"] = _affine_stats(
            np.minimum(self.action_min, home), np.maximum(self.action_max, home)
        )

    # ----------------------------------------------------------------------------- fitting
    @classmethod
    def fit(
        cls, episodes: Iterable, rotation_step_deg: float = 0.0, action_frame: str = "world"
    ) -> Normalizer:
        """Min/max over all actions of ``episodes`` in ``action_frame``; with ``rotation_step_deg`` > 0
        over every rotated copy the sampler can draw (x, y and Rz change under rotation, so fit with
        the sampler's step)."""
        actions = np.concatenate([np.asarray(ep.actions, dtype=np.float64) for ep in episodes], axis=0)
        if len(actions) == 0:
            raise ValueError("Normalizer.fit: no actions to fit")
        lo, hi = augmented_range(actions, rotation_step_deg, action_frame)
        return cls(lo, hi, action_frame=action_frame)

    # ----------------------------------------------------------------------------- actions
    def normalize_action(self, a):
        """(..., 7) or (..., 8) physical -> normalised (gamma unchanged). numpy or torch."""
        return self._affine(a, forward=True)

    def unnormalize_action(self, a):
        """(..., 7) or (..., 8) normalised -> physical (gamma unchanged). numpy or torch."""
        return self._affine(a, forward=False)

    def normalize_chunk(self, chunk, prev, direction=None):
        """A chunk (..., H, 7|8) physical and the action before it, ``prev`` (..., 7|8) physical ->
        the normalised chunk. As :meth:`normalize_action` but in the "polar-step" frame, where phi
        is each action's step from the one before (``frames.phi_steps``), scaled by phi's range;
        with ``direction`` (...,) of +-1 (``policy.ring_direction``: the way the last step went,
        ``frames.ring_direction``) the steps are counted in that direction."""
        if self.action_frame != "polar-step":
            return self.normalize_action(chunk)
        out = self._affine(chunk, forward=True)
        _, half = self._stats_like(chunk, "action")
        steps = phi_steps(
            polar_angle_deg(chunk[..., 0], chunk[..., 1]), polar_angle_deg(prev[..., 0], prev[..., 1])
        )
        if direction is not None:
            steps = steps * direction[..., None]
        out[..., 1] = steps / half[1]
        return out

    def unnormalize_chunk(self, chunk, prev, direction=None):
        """Inverse of :meth:`normalize_chunk` (physical actions, Rz in the executable window)."""
        if self.action_frame != "polar-step":
            return self.unnormalize_action(chunk)
        off, half = self._stats_like(chunk, "action")
        steps = chunk[..., 1] * half[1]
        if direction is not None:
            steps = steps * direction[..., None]
        phi = phi_from_steps(steps, polar_angle_deg(prev[..., 0], prev[..., 1]))
        absolute = chunk.clone() if type(chunk).__module__.startswith("torch") else np.array(chunk, copy=True)
        absolute[..., 1] = (phi - off[1]) / half[1]  # as an absolute polar angle, normalised
        return self.unnormalize_action(absolute)

    def normalize_prev_action(self, a):
        """The previous action (conditioning), with the range that also holds the home pose."""
        return self._affine(a, forward=True, which="prev")

    def unnormalize_prev_action(self, a):
        return self._affine(a, forward=False, which="prev")

    def _affine(self, a, forward: bool, which: str = "action"):
        if a.shape[-1] not in (PHYSICAL_ACTION_DIM, PHYSICAL_ACTION_DIM + 1):
            raise ValueError(
                f"Normalizer: actions must have 7 or 8 entries in the last dim, got shape {tuple(a.shape)}"
            )
        off, half = self._stats_like(a, which)
        phys = a[..., :PHYSICAL_ACTION_DIM]
        if forward:
            out = (to_action_frame(phys, self.action_frame) - off) / half
        else:
            out = from_action_frame(phys * half + off, self.action_frame)
        if a.shape[-1] == PHYSICAL_ACTION_DIM:
            return out
        if type(a).__module__.startswith("torch"):
            import torch

            return torch.cat([out, a[..., PHYSICAL_ACTION_DIM:]], dim=-1)
        return np.concatenate([out, a[..., PHYSICAL_ACTION_DIM:]], axis=-1)

    def _stats_like(self, a, which: str):
        """(offset, half-range) as ``a``'s kind; torch copies are cached per dtype and device."""
        offset, half = self._stats[which]
        if not type(a).__module__.startswith("torch"):
            return _like(a, offset), _like(a, half)
        key = (which, a.dtype, a.device)
        cache = self.__dict__.setdefault("_torch_cache", {})
        if key not in cache:
            cache[key] = (_like(a, offset), _like(a, half))
        return cache[key]

    # ----------------------------------------------------------------------------- clouds
    def normalize_cloud(self, p):
        """(..., 3) [m] -> centred on the reference centre and scaled (x10). numpy or torch."""
        return (p - _like(p, self.cloud_center)) * self.cloud_scale

    def unnormalize_cloud(self, p):
        return p / self.cloud_scale + _like(p, self.cloud_center)

    # ----------------------------------------------------------------------------- persistence
    def state_dict(self) -> dict:
        """float64 tensors: action_min (7,), action_max (7,), cloud_center (3,), cloud_scale (1,),
        action_frame (1,) (the index of the action frame in ``frames.ACTION_FRAMES``)."""
        import torch

        return {
            "action_frame": torch.tensor(
                [float(ACTION_FRAMES.index(self.action_frame))], dtype=torch.float64
            ),
            "action_min": torch.tensor(self.action_min, dtype=torch.float64),
            "action_max": torch.tensor(self.action_max, dtype=torch.float64),
            "cloud_center": torch.tensor(self.cloud_center, dtype=torch.float64),
            "cloud_scale": torch.tensor([self.cloud_scale], dtype=torch.float64),
        }

    @classmethod
    def from_state_dict(cls, d: dict) -> Normalizer:
        missing = sorted({"action_min", "action_max", "cloud_center", "cloud_scale"} - set(d))
        if missing:
            raise ValueError(f"Normalizer.from_state_dict: missing entries {missing}")

        def arr(v):
            return np.asarray(v.detach().cpu().numpy() if hasattr(v, "detach") else v, dtype=np.float64)

        return cls(
            arr(d["action_min"]),
            arr(d["action_max"]),
            arr(d["cloud_center"]),
            float(arr(d["cloud_scale"]).reshape(-1)[0]),
            action_frame=ACTION_FRAMES[int(arr(d["action_frame"]).reshape(-1)[0])]
            if "action_frame" in d
            else "world",
        )

    def to_json(self) -> str:
        return json.dumps(
            {
                "action_min": self.action_min.tolist(),
                "action_max": self.action_max.tolist(),
                "cloud_center": self.cloud_center.tolist(),
                "cloud_scale": self.cloud_scale,
                "action_frame": self.action_frame,
            }
        )

    @classmethod
    def from_json(cls, text: str) -> Normalizer:
        d = json.loads(text)
        return cls(
            d["action_min"],
            d["action_max"],
            d["cloud_center"],
            d["cloud_scale"],
            d.get("action_frame", "world"),
        )

    def __repr__(self) -> str:
        lo, hi = self.action_min.round(4).tolist(), self.action_max.round(4).tolist()
        return f"Normalizer(action_min={lo}, action_max={hi}, action_frame={self.action_frame!r})"


def augmented_range(
    actions: np.ndarray, rotation_step_deg: float, action_frame: str
) -> tuple[np.ndarray, np.ndarray]:
    """Per-dimension (min, max) of ``actions`` (n, 7) [m, deg] and all their rotated copies, in the
    action frame."""

    actions = np.asarray(actions, dtype=np.float64)
    lo, hi = np.full(PHYSICAL_ACTION_DIM, np.inf), np.full(PHYSICAL_ACTION_DIM, -np.inf)
    for angle in rotation_angles_deg(rotation_step_deg):
        rot = to_action_frame(rotate_actions(actions, angle) if angle else actions, action_frame)
        lo, hi = np.minimum(lo, rot.min(axis=0)), np.maximum(hi, rot.max(axis=0))
    return lo, hi
