"""Rotation augmentation about the stage's vertical axis (paper Sec. III-D).

A rotation by ``angle`` [deg] (counter-clockwise seen from above, the same sense as Rz) moves the
whole scene: cloud points and the action's x, y rotate about the stage centre ``STAGE_CENTER_XY_M``;
``Rz += angle`` then ``wrap_rz_deg`` into the executable window; z, Rx, Ry and d are unchanged (the
yaw is applied last in the 'xyz' convention, so this is the exact rotated tool pose). The reference
rotated only the clouds (docs/conventions.md [bugs] 1); here clouds and actions always rotate together.

Caveat: ``wrap_rz_deg`` clips Rz values that land in the unreachable gap (207, 243) deg to the
nearest window edge, so an action rotated into the gap is not exactly the rotated action; this is
the executable approximation the robot would run.

numpy functions work on episodes (tests, evaluation); the torch functions (and ``rotate_actions`` on
tensors) are vectorised over a
batch with one angle per sample and run on the training device.
"""

from __future__ import annotations

import math

import numpy as np

from pinchbot.data.episode import Episode
from pinchbot.frames import (
    STAGE_CENTER_XY_M,
    array_module,
    polar_angle_deg,
    rotate_about_stage_xy,
    wrap_rz_deg,
)


def rotation_angles_deg(step_deg: float) -> np.ndarray:
    """All augmentation angles ``k * step_deg`` in [0, 360): 180 angles for 2 deg; [0] for step 0."""
    if step_deg < 0:
        raise ValueError(f"rotation_step_deg must be >= 0, got {step_deg}")
    if step_deg == 0:
        return np.zeros(1)
    return np.arange(n_rotations(step_deg)) * float(step_deg)


def n_rotations(step_deg: float) -> int:
    """Number of distinct angles for a step (360 / step, rounded down; 1 for step 0)."""
    return 1 if step_deg == 0 else max(1, int(math.floor(360.0 / step_deg + 1e-9)))


# --------------------------------------------------------------------------------------------- numpy
def rotate_cloud_np(points: np.ndarray, angle_deg: float) -> np.ndarray:
    """(..., 3) [m] rotated about the stage axis; z unchanged."""
    points = np.asarray(points)
    out = points.copy()
    out[..., :2] = rotate_about_stage_xy(points[..., :2].astype(np.float64), angle_deg)
    return out


def rotate_actions(actions, angle_deg):
    """Physical actions (..., >= 6) seen after rotating the scene about the stage axis: x, y rotated
    about the stage centre, Rz += angle (wrapped into the wrist window), every other entry unchanged.

    numpy: one angle [deg] for all, computed in float64 and returned in the input's float dtype;
    torch: one angle per batch entry (B,) [deg] on the actions' device (the training sampler's path).
    """
    if array_module(actions) is np:
        arr = np.asarray(actions)
        work, xp = arr.astype(np.float64), np
        rad = np.deg2rad(np.float64(angle_deg))
        c, s, a = np.cos(rad), np.sin(rad), float(angle_deg)
    else:
        import torch

        work, xp = actions, torch
        c, s = _cos_sin(angle_deg, actions.ndim - 1)
        c, s = c.to(actions.dtype), s.to(actions.dtype)
        a = angle_deg.to(actions.dtype).reshape(-1, *([1] * (actions.ndim - 2)))
    cx, cy = STAGE_CENTER_XY_M
    x, y = work[..., 0] - cx, work[..., 1] - cy
    rz = wrap_rz_deg(work[..., 5] + a)
    cols = [c * x - s * y + cx, s * x + c * y + cy, work[..., 2], work[..., 3], work[..., 4], rz]
    if xp is np:
        out = np.concatenate([np.stack(cols, axis=-1), work[..., 6:]], axis=-1)
        return out.astype(arr.dtype, copy=False) if np.issubdtype(arr.dtype, np.floating) else out
    return torch.cat([torch.stack(cols, dim=-1), actions[..., 6:]], dim=-1)


def canonical_angle_deg(prev_actions):
    """The rotation [deg] about the stage axis that brings the previous action (..., >= 2) [m] to polar
    angle 0: the frame a ``policy.canonical_rotation`` policy sees every observation in, which makes it
    equivariant to rotations of the scene by construction (instead of by augmentation). numpy or torch."""
    return -polar_angle_deg(prev_actions[..., 0], prev_actions[..., 1])


def rotate_episode(ep: Episode, angle_deg: float) -> Episode:
    """The episode seen after rotating the whole scene by ``angle_deg`` about the stage axis."""
    info = dict(ep.info)
    info["rotation_deg"] = float(info.get("rotation_deg", 0.0)) + float(angle_deg)
    return Episode(
        clouds=rotate_cloud_np(ep.clouds, angle_deg),
        actions=rotate_actions(ep.actions, angle_deg),
        initial_height_m=ep.initial_height_m,
        goal_diameter_m=ep.goal_diameter_m,
        seed=ep.seed,
        source=ep.source,
        info=info,
    )


# --------------------------------------------------------------------------------------------- torch
def _cos_sin(angle_deg, ndim: int):
    import torch

    a = torch.deg2rad(angle_deg.to(torch.float64)).reshape(-1, *([1] * (ndim - 1)))
    return torch.cos(a), torch.sin(a)


def rotate_clouds_torch(clouds, angle_deg, center_xy=STAGE_CENTER_XY_M):
    """clouds (B, ..., 3) rotated about ``center_xy`` (in the clouds' own coordinates) by
    ``angle_deg`` (B,) [deg], one angle per batch entry; one batched matmul. Returns a new tensor."""
    import torch

    b = clouds.shape[0]
    c, s = _cos_sin(angle_deg, 1)
    c, s = c.reshape(b).to(clouds.dtype), s.reshape(b).to(clouds.dtype)
    rot_t = torch.zeros(b, 3, 3, dtype=clouds.dtype, device=clouds.device)  # R transposed: p' = p @ R^T
    rot_t[:, 0, 0], rot_t[:, 0, 1], rot_t[:, 1, 0], rot_t[:, 1, 1], rot_t[:, 2, 2] = c, s, -s, c, 1.0
    flat = clouds.reshape(b, -1, 3)
    cx, cy = float(center_xy[0]), float(center_xy[1])
    if cx == 0.0 and cy == 0.0:
        out = torch.bmm(flat, rot_t)
    else:
        shift = torch.tensor([cx, cy, 0.0], dtype=clouds.dtype, device=clouds.device)
        out = torch.bmm(flat - shift, rot_t) + shift
    return out.reshape(clouds.shape)
