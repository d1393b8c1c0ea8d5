"""Frames, units and action conventions shared by every part of PinchBot.

World frame: the robot base frame, metres, z up. The clay stage is a horizontal plane at
``STAGE_TOP_Z_M`` centred at ``STAGE_CENTER_XY_M``.

Action (8-D, physical units): ``[x, y, z, Rx, Ry, Rz, d, gamma]``

* ``x, y, z`` [m]: tool centre point (TCP), the point midway between the two fingertip pads.
* ``Rx, Ry, Rz`` [deg]: extrinsic 'xyz' Euler angles of the tool relative to the gripper pointing
  straight down, i.e. ``R_world_tool = Rz(Rz) @ Ry(Ry) @ Rx(Rx) @ R_down``. Because the yaw is
  applied last, rotating the scene about the vertical axis by ``a`` is ``Rz += a``.
  The fingers close along the tool y axis; at zero rotation that is the world y axis.
* ``d`` [m]: final distance between the fingertip pads.
* ``gamma``: -1 for every action but the last of a trajectory, +1 for the last (binary guidance),
  or the task progress in [-1, 1] (progress guidance).
"""

from __future__ import annotations

import numpy as np

STAGE_CENTER_XY_M = (0.630, -0.0054)
STAGE_TOP_Z_M = 0.095
# The reference normalises clouds as (p - REFERENCE_CLOUD_CENTER_M) * REFERENCE_CLOUD_SCALE.
REFERENCE_CLOUD_CENTER_M = (0.630, -0.0054, 0.074)
REFERENCE_CLOUD_SCALE = 10.0

N_POINTS = 2048
ACTION_DIM = 8
PHYSICAL_ACTION_DIM = 7
ACTION_NAMES = ("x_m", "y_m", "z_m", "rx_deg", "ry_deg", "rz_deg", "d_m", "gamma")

# Home pose, also the "previous action" before the first action of every trajectory.
HOME_ACTION = np.array([0.6, 0.0, 0.165, 0.0, 0.0, 0.0, 0.04, -1.0], dtype=np.float32)
# Where the wrist camera looks down into the bowl after each pinch.
OBSERVATION_POSITION_M = (0.625, 0.0, 0.325)

# The task (paper Sec. III-A): initial clay cylinders of 5-8 cm height (constant volume), goal bowls of
# 7-12 cm diameter. The demonstrations, the pre-training corpus and the evaluation goals draw from these.
CYLINDER_HEIGHT_RANGE_M = (0.05, 0.08)
BOWL_DIAMETER_RANGE_M = (0.07, 0.12)
# The evaluation's initial cylinders: run r of a goal starts from EVAL_HEIGHTS_M[r % 3] (the paper's
# 3 runs per goal, here from 3 heights spread over the range).
EVAL_HEIGHTS_M = (0.055, 0.065, 0.075)

# Executable Rz window of the Franka wrist (wrist joint = 45 deg - Rz, limit ~ +-162 deg).
RZ_WINDOW_DEG = (-117.0, 207.0)

# Workspace: actions are clipped into these bounds by the world (sim or robot).
WORKSPACE_LOW = np.array([0.46, -0.17, STAGE_TOP_Z_M - 0.01, -60.0, -30.0, -180.0, 0.002], dtype=np.float64)
WORKSPACE_HIGH = np.array([0.80, 0.16, 0.30, 60.0, 30.0, 360.0, 0.04], dtype=np.float64)


def array_module(a):
    """numpy or torch, whichever ``a`` belongs to (so the wraps run on the training device)."""
    if type(a).__module__.startswith("torch"):
        import torch

        return torch
    return np


def reference_rz_window(rz_deg):
    """The reference's Rz sequence, verbatim: valid for inputs in about [-180, 360) deg.

    if Rz > 225: Rz -= 360; if -135 <= Rz < -117: Rz = -117; if Rz < -120: Rz += 360;
    if Rz > 207: Rz = 207.
    """
    xp = array_module(rz_deg)
    r = rz_deg
    r = xp.where(r > 225.0, r - 360.0, r)
    r = xp.where((r >= -135.0) & (r < -117.0), r * 0.0 - 117.0, r)
    r = xp.where(r < -120.0, r + 360.0, r)
    r = xp.where(r > 207.0, r * 0.0 + 207.0, r)
    return r


def wrap_rz_deg(rz_deg):
    """Wrap any Rz [deg] into the executable window ``RZ_WINDOW_DEG``.

    Reduces modulo 360 into [-180, 180) first, then applies the reference sequence, so it agrees
    with the reference on its domain and is exact for any input (e.g. Rz + augmentation angle).
    Values in the gap (207, 243) are clipped to the nearest edge. Works on numpy and torch.
    """
    xp = array_module(rz_deg)
    r = xp.remainder(rz_deg + 180.0, 360.0) - 180.0
    return reference_rz_window(r)


# How a policy network sees an action (``policy.action_frame``); inputs and outputs stay physical.
ACTION_FRAMES = ("world", "radial", "polar", "polar-step")
POLAR_FRAMES = ("polar", "polar-step")


def polar_angle_deg(x_m, y_m):
    """Polar angle [deg] in (-180, 180] of the point (x, y) [m] about the stage centre. numpy or torch."""
    xp = array_module(x_m)
    return xp.rad2deg(xp.arctan2(y_m - STAGE_CENTER_XY_M[1], x_m - STAGE_CENTER_XY_M[0]))


def to_action_frame(a, frame: str):
    """Physical actions (..., 7|8) -> the network's ``frame`` (a copy; numpy or torch).

    * "world": unchanged (the paper's representation).
    * "radial": Rz replaced by ``Rz - (phi + 90)`` wrapped into [-180, 180), where ``phi`` is the
      polar angle of the action's (x, y) about the stage centre. A pinch across a wall around the
      stage axis with the convex finger inside has Rz = phi + 90 (radial Rz 0) wherever it is on the
      wall, so this value does not change when the scene rotates about the stage axis.
    * "polar": as "radial", and (x, y) replaced by (r [m], phi [deg]) about the stage centre: the
      radius of a pinch on the wall is rotation-invariant too, and an error in phi still lands on the
      wall (in Cartesian x, y, a small network's error on a multimodal ring of pinches lands inside
      the bowl).
    * "polar-step": one action is seen as in "polar"; in a chunk of actions the network sees phi as
      the step from the previous action's (:func:`phi_steps`), so a chunk that goes round the bowl
      has no jump where phi wraps at +-180 deg (the normaliser applies it to chunks).
    """
    xp, out = _frame_copy(a, frame)
    if frame == "world":
        return out
    phi = polar_angle_deg(a[..., 0], a[..., 1])
    out[..., 5] = xp.remainder(a[..., 5] - phi - 90.0 + 180.0, 360.0) - 180.0
    if frame in POLAR_FRAMES:
        out[..., 0] = xp.hypot(a[..., 0] - STAGE_CENTER_XY_M[0], a[..., 1] - STAGE_CENTER_XY_M[1])
        out[..., 1] = phi
    return out


def from_action_frame(a, frame: str):
    """Inverse of :func:`to_action_frame`: physical actions, Rz wrapped into ``RZ_WINDOW_DEG``.

    Any network output maps to an executable pose (a negative polar radius is taken as 0).
    """
    xp, out = _frame_copy(a, frame)
    if frame == "world":
        return out
    if frame in POLAR_FRAMES:
        phi = a[..., 1]
        r = xp.clip(a[..., 0], 0.0, None) if xp is np else a[..., 0].clamp(min=0.0)
        out[..., 0] = STAGE_CENTER_XY_M[0] + r * xp.cos(xp.deg2rad(phi))
        out[..., 1] = STAGE_CENTER_XY_M[1] + r * xp.sin(xp.deg2rad(phi))
    else:
        phi = polar_angle_deg(a[..., 0], a[..., 1])
    out[..., 5] = wrap_rz_deg(phi + 90.0 + a[..., 5])
    return out


def phi_steps(phi_deg, prev_phi_deg):
    """Polar angles along a chunk (..., H) [deg] -> the step of each from the one before, the first
    from ``prev_phi_deg`` (...,), each wrapped into [-180, 180). numpy or torch."""
    xp = array_module(phi_deg)
    before = xp.concatenate if xp is np else xp.cat
    previous = before([prev_phi_deg[..., None], phi_deg[..., :-1]], -1)
    return xp.remainder(phi_deg - previous + 180.0, 360.0) - 180.0


def ring_direction(phi_deg, before_phi_deg):
    """Which way round the stage axis the step from polar angle ``before_phi_deg`` to ``phi_deg``
    (...,) [deg] goes: +1 (counter-clockwise, or no step) or -1, as floats; the sign of that
    :func:`phi_steps` step. numpy or torch."""
    step = phi_steps(phi_deg[..., None], before_phi_deg)[..., 0]
    return 1.0 - 2.0 * (step < 0)


def phi_from_steps(steps_deg, prev_phi_deg):
    """Inverse of :func:`phi_steps`: the polar angles (..., H) [deg], unwrapped (any real value)."""
    xp = array_module(steps_deg)
    return prev_phi_deg[..., None] + xp.cumsum(steps_deg, -1)


def _frame_copy(a, frame: str):
    """(numpy or torch module, a float copy of ``a``), or a ValueError for an unknown frame."""
    if frame not in ACTION_FRAMES:
        raise ValueError(f"action frame must be one of {ACTION_FRAMES}, got {frame!r}")
    xp = array_module(a)
    return xp, a.clone() if xp is not np else np.array(a, dtype=np.result_type(a, np.float32), copy=True)


def in_rz_gap(rz_deg):
    """Whether Rz [deg] (any value) falls in the wrist's unreachable gap between the window's edges,
    (207, 243) deg modulo 360, where ``wrap_rz_deg`` has to clip. numpy."""
    r = np.remainder(np.asarray(rz_deg, dtype=np.float64), 360.0)
    return (r > RZ_WINDOW_DEG[1]) & (r < RZ_WINDOW_DEG[0] + 360.0)


def reference_rx_step(rx_deg):
    """The reference's one-step Rx convention: if Rx < -45 add 360, else if Rx > 45 subtract 360."""
    xp = array_module(rx_deg)
    return xp.where(rx_deg < -45.0, rx_deg + 360.0, xp.where(rx_deg > 45.0, rx_deg - 360.0, rx_deg))


def tool_rotation(rx_deg: float, ry_deg: float, rz_deg: float) -> np.ndarray:
    """World-from-tool rotation (3x3) for Euler angles in degrees; tool z is the approach axis.

    At zero angles the tool points straight down: tool x = world x, tool y = world -y,
    tool z = world -z.
    """
    ax, ay, az = np.deg2rad([rx_deg, ry_deg, rz_deg])
    cx, sx, cy, sy, cz, sz = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay), np.cos(az), np.sin(az)
    rot_x = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    rot_y = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rot_z = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    r_down = np.diag([1.0, -1.0, -1.0])
    return rot_z @ rot_y @ rot_x @ r_down


def tool_euler_deg(rotation) -> np.ndarray:
    """Inverse of :func:`tool_rotation`: Euler angles (3,) [deg] ``[Rx, Ry, Rz]`` of a world-from-tool
    rotation (3x3), Rz wrapped into ``RZ_WINDOW_DEG`` (e.g. a pose read from the robot's state)."""
    from scipy.spatial.transform import Rotation

    r_down = np.diag([1.0, -1.0, -1.0])
    m = np.asarray(rotation, dtype=np.float64) @ r_down  # = Rz @ Ry @ Rx
    rx, ry, rz = Rotation.from_matrix(m).as_euler("xyz", degrees=True)
    return np.array([rx, ry, float(wrap_rz_deg(rz))])


def rotate_about_stage_xy(xy: np.ndarray, angle_deg: float) -> np.ndarray:
    """Rotate points (..., 2) [m] about the stage centre's vertical axis by ``angle_deg``."""
    c = np.asarray(STAGE_CENTER_XY_M)
    a = np.deg2rad(angle_deg)
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return (np.asarray(xy) - c) @ rot.T + c


def pose_matrix(position_m, rotation: np.ndarray) -> np.ndarray:
    """4x4 rigid transform from a position (3,) [m] and a 3x3 rotation."""
    T = np.eye(4)
    T[:3, :3] = rotation
    T[:3, 3] = position_m
    return T


# The end-effector (tool) pose at which the wrist camera looks down into the bowl: 4x4 base-from-tool.
OBSERVATION_POSE = pose_matrix(OBSERVATION_POSITION_M, tool_rotation(0.0, 0.0, 0.0))
OBSERVATION_POSE.setflags(write=False)
