"""Safety first: every action is checked, and its whole waypoint sequence planned, before anything moves.

:func:`check_action` takes a requested action and returns a :class:`SafetyDecision`: either refused
(with the reasons; nothing may move) or the action to execute and its waypoints, with a note for
everything that was clipped. The checks, in order (limits from :class:`SafetyConfig`):

1. shape (7,) or (8,) and finite: a NaN or inf action is always refused;
2. Rz: wrapped by 360 into the window ``RZ_WINDOW_DEG`` (the same pose); an Rz in the unreachable gap
   (207, 243) deg is clipped to the nearest edge or refused (``on_rz_gap``). Rx is wrapped into
   [-180, 180): the reference's "Rx rule" (add / subtract 360 beyond +-45 deg) changes only the
   angle's representation, never the pose, so a rotation matrix command needs no more;
3. the action box ``action_low`` / ``action_high`` (the workspace): clipped or refused (``on_out_of_box``);
4. height: the pinch TCP and the lowest fingertip above the stage top (``on_too_low``: raise z or refuse);
5. every waypoint of the pinch (intermediate pose, observation pose...) inside the safety box ``box_*_m``:
   refused otherwise, never clipped;
6. speed: each segment's mean linear / angular / gripper speed (distance / duration) within its
   limit: the segment is slowed (``on_too_fast = "clip"``) or the action refused; the grasp force
   within ``max_force_n``.

With the ``robot-sim`` preset, steps 2-3 do exactly what ``ClayWorld.pinch`` does to an action
(``clip_to_workspace``), so the simulator executes the very action the robot path reports.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

import numpy as np

from pinchbot.frames import ACTION_NAMES, STAGE_TOP_Z_M, in_rz_gap, tool_rotation, wrap_rz_deg
from pinchbot.robot.config import RobotConfig, SafetyConfig
from pinchbot.robot.primitive import ARM, GRIPPER, Pose, Waypoint, plan_pinch


@dataclass
class SafetyDecision:
    """The outcome of checking one action.

    requested: the action as asked for (list, NaN kept as NaN). action: the (8,) action to execute
    (gamma kept), None when refused. waypoints: its planned segments, None when refused.
    refused: reasons (empty = allowed). clipped: what was changed, one note each.
    """

    requested: list
    action: list | None = None
    waypoints: list | None = None
    refused: list = field(default_factory=list)
    clipped: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.refused

    def to_dict(self) -> dict:
        d = asdict(self)
        d["ok"] = self.ok
        d["requested"] = [None if not np.isfinite(v) else v for v in self.requested]
        return d


def check_action(action, cfg: RobotConfig, start: Pose) -> SafetyDecision:
    """Check ``action`` (7,) or (8,) [m, deg, m(, gamma)] against ``cfg.safety`` and plan its pinch
    from ``start`` (the robot's current pose). Nothing here moves the robot."""
    s = cfg.safety
    raw = np.asarray(action, dtype=np.float64).reshape(-1)
    dec = SafetyDecision(requested=raw.tolist())
    if raw.shape not in ((7,), (8,)):
        dec.refused.append(f"action must have shape (7,) or (8,) [x,y,z,Rx,Ry,Rz,d(,gamma)], got {raw.shape}")
        return dec
    if not np.all(np.isfinite(raw)):
        bad = [ACTION_NAMES[i] for i in np.flatnonzero(~np.isfinite(raw))]
        dec.refused.append(f"action holds NaN or inf in {bad}")
        return dec
    a = np.concatenate([raw, [-1.0]]) if raw.shape == (7,) else raw.copy()

    # 2. Rz window and the Rx representation.
    if in_rz_gap(a[5]):
        note = f"rz_deg {a[5]:.2f} lies in the wrist's unreachable gap (207, 243) deg (mod 360)"
        if s.on_rz_gap == "refuse":
            dec.refused.append(note)
            return dec
        dec.clipped.append(note + f"; clipped to {float(wrap_rz_deg(a[5])):.1f}")
    a[5] = wrap_rz_deg(a[5])
    a[3] = np.remainder(a[3] + 180.0, 360.0) - 180.0

    # 3. The action box.
    lo, hi = np.asarray(s.action_low), np.asarray(s.action_high)
    clipped = np.clip(a[:7], lo, hi)
    out = [i for i in range(7) if clipped[i] != a[i]]
    if out:
        notes = [f"{ACTION_NAMES[i]} {a[i]:.4g} outside [{lo[i]:.4g}, {hi[i]:.4g}]" for i in out]
        if s.on_out_of_box == "refuse":
            dec.refused.extend(notes)
            return dec
        dec.clipped.extend(n + " (clipped)" for n in notes)
        a[:7] = clipped

    # 4. Height above the stage.
    need = _height_deficit_m(a, s)
    if need > 0:
        note = (
            f"pinch too low: TCP {1000 * (a[2] - STAGE_TOP_Z_M):.1f} mm / fingertip "
            f"{1000 * (_fingertip_z(a, s) - STAGE_TOP_Z_M):.1f} mm above the stage, limits "
            f"{1000 * s.min_tcp_height_m:.1f} / {1000 * s.min_fingertip_height_m:.1f} mm"
        )
        if s.on_too_low == "refuse":
            dec.refused.append(note)
            return dec
        a[2] += need
        dec.clipped.append(note + f" (raised by {1000 * need:.1f} mm)")

    # 5-6. The whole waypoint sequence.
    waypoints, refused, notes = check_waypoints(plan_pinch(a, cfg.primitive, start), s, start)
    dec.clipped.extend(notes)
    if refused:
        dec.refused.extend(refused)
        return dec
    dec.action, dec.waypoints = a.tolist(), waypoints
    return dec


def check_waypoints(waypoints, s: SafetyConfig, start: Pose) -> tuple[list[Waypoint], list[str], list[str]]:
    """Box, speed and force checks of a segment sequence -> (waypoints, refusals, notes); slowed
    segments (``on_too_fast = "clip"``) come back with a longer duration."""
    out, refused, notes = [], [], []
    box_lo, box_hi = np.asarray(s.box_low_m), np.asarray(s.box_high_m)
    prev = start
    for w in waypoints:
        if w.kind == ARM:
            p = np.asarray(w.position_m)
            if np.any(p < box_lo) or np.any(p > box_hi):
                refused.append(
                    f"{w.phase} waypoint at {np.round(p, 4).tolist()} m is outside the safety box "
                    f"{list(s.box_low_m)} - {list(s.box_high_m)}"
                )
            lin = float(np.linalg.norm(p - np.asarray(prev.position_m)))
            ang = rotation_angle_deg(tool_rotation(*prev.euler_deg), w.rotation)
            limits = [(lin, s.max_linear_speed_m_s, "m/s"), (ang, s.max_angular_speed_deg_s, "deg/s")]
        elif w.kind == GRIPPER:
            limits = [(abs(w.gap_m - prev.gap_m), s.max_gripper_speed_m_s, "m/s (gripper)")]
            if w.force_n is not None and w.force_n > s.max_force_n:
                refused.append(f"{w.phase}: grasp force {w.force_n} N exceeds {s.max_force_n} N")
        else:
            limits = []
        need_s = max([dist / limit for dist, limit, _ in limits], default=0.0)
        if need_s > w.duration_s * (1 + 1e-9):
            speeds = ", ".join(f"{dist / w.duration_s:.3g} {u} (limit {lim:.3g})" for dist, lim, u in limits)
            note = f"{w.phase} too fast: {speeds} over {w.duration_s:.2f} s"
            if s.on_too_fast == "refuse":
                refused.append(note)
            else:
                notes.append(note + f"; slowed to {need_s:.2f} s")
                w = replace(w, duration_s=float(need_s))
        out.append(w)
        if w.kind == ARM:
            prev = Pose.of(w.position_m, w.euler_deg, prev.gap_m)
        elif w.kind == GRIPPER:
            prev = replace(prev, gap_m=float(w.gap_m))
    return out, refused, notes


def rotation_angle_deg(r_a: np.ndarray, r_b: np.ndarray) -> float:
    """Angle [deg] of the rotation taking ``r_a`` to ``r_b`` (both 3x3)."""
    c = (np.trace(r_a.T @ r_b) - 1.0) / 2.0
    return float(np.rad2deg(np.arccos(np.clip(c, -1.0, 1.0))))


def _fingertip_z(a, s: SafetyConfig) -> float:
    return float(a[2] + s.tip_m * tool_rotation(a[3], a[4], a[5])[2, 2])


def _height_deficit_m(a, s: SafetyConfig) -> float:
    """How far [m] z must rise for the TCP and the fingertips to clear their limits (0 if they do)."""
    tcp = s.min_tcp_height_m - (a[2] - STAGE_TOP_Z_M)
    tip = s.min_fingertip_height_m - (_fingertip_z(a, s) - STAGE_TOP_Z_M)
    return float(max(tcp, tip, 0.0))
