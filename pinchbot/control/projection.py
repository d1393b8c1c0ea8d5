"""Collision-constrained action projection (paper Sec. IV-E).

Before an action is executed, a circle is fitted to the CURRENT cloud: the circle about the bowl's
vertical axis that contains ``fraction`` (95 %) of the xy-projected points, i.e. the bowl-diameter
measure of :mod:`pinchbot.metrics` (same axis, same quantile), so the projection and the
reported diameter never disagree. An action whose pinch point lies strictly inside
``radius - margin_m`` would drive the fingers into the bowl's interior (onto the wall that is
already there, or into the floor); it is moved radially outwards (x, y only) until its pinch point
lies on that circle. z, the three rotations, the gap d and gamma are kept.

Which point is compared with the circle (``reference``):

* ``"tcp"``: the action's (x, y), literally as in the paper.
* ``"rim"`` (default): where the tool axis through the TCP crosses the rim's height (the 98th
  percentile of the cloud's z). For an upright tool this IS the TCP's (x, y). For a tilted tool
  (flared walls, Rx up to ~30 deg) the TCP sits low, near the bowl's floor, well inside the circle
  of the rim even for a correct pinch, because the 95 % circle measures the widest part (the rim)
  of the xy projection; the rim crossing is the part of the finger that meets the top of the wall.
  Moving x, y moves the whole tool line, so the rim crossing lands exactly on the circle.

Defaults and why (``benchmarks/bench_eval.py --margins`` prints how often each margin moves the
scripted demonstrator's own actions; a projection should leave good actions alone):

* ``fraction = 0.95``: the paper's ">95 % of the points" circle, the metrics module's diameter.
* ``margin_m = 0.015``: the pad centre of a correct pinch sits inside the wall, half a wall thickness
  (plus the fingers' half-gap) inside the 95 % circle; on the simulator's demonstrations its rim
  crossing lies up to ~15 mm inside the circle (the opening ring and thick near-vertical 7 cm walls),
  while a pinch deeper inside closes on the floor or on the wall from the inside. The reference used
  7 mm with a bounding-box radius (larger than the 95 % circle) in one script and 2.5 mm in another.
* ``start_step = 2``: no projection for the first two actions (the reference starts at the third),
  because the first pinches must open the solid cylinder, where every useful action lies inside
  the circle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pinchbot.config import check
from pinchbot.frames import tool_rotation
from pinchbot.metrics import DIAMETER_FRACTION, bowl_axis_xy, bowl_radius

REFERENCES = ("rim", "tcp")
RIM_QUANTILE = 0.98


@dataclass
class ProjectionConfig:
    """Collision projection settings.

    enabled: project at all (False = execute the raw policy action; the "No col. proj." ablation).
    margin_m: [m] the safe boundary is ``bowl_radius - margin_m``; >= 0.
    fraction: share of the xy-projected points inside the fitted circle, in (0, 1].
    start_step: first action index (0-based count of actions already executed) that may be projected.
    reference: "rim" (the tool axis at the rim's height) or "tcp" (the action's x, y); see the module doc.
    """

    enabled: bool = True
    margin_m: float = 0.015
    fraction: float = DIAMETER_FRACTION
    start_step: int = 2
    reference: str = "rim"

    def __post_init__(self):
        check(
            isinstance(self.enabled, bool), f"projection.enabled must be true or false, got {self.enabled!r}"
        )
        check(
            0.0 <= self.margin_m < 0.05,
            f"projection.margin_m must be in [0, 0.05) m, got {self.margin_m} (a few mm, e.g. 0.015)",
        )
        check(0.0 < self.fraction <= 1.0, f"projection.fraction must be in (0, 1], got {self.fraction}")
        check(
            isinstance(self.start_step, int) and self.start_step >= 0,
            f"projection.start_step must be an integer >= 0, got {self.start_step!r}",
        )
        check(
            self.reference in REFERENCES,
            f"projection.reference must be one of {REFERENCES}, got {self.reference!r}",
        )


@dataclass
class ProjectionResult:
    """What the projection did to one action.

    action: (8,) or (7,) float64, the action to execute (a copy; equal to the input unless ``fired``).
    fired: whether (x, y) was moved.
    radius_m: the fitted circle's radius [m] (NaN when the projection was not evaluated).
    boundary_m: ``radius_m - margin_m`` [m].
    distance_m: the raw action's pinch point's distance from the bowl axis in xy [m].
    """

    action: np.ndarray
    fired: bool
    radius_m: float = float("nan")
    boundary_m: float = float("nan")
    distance_m: float = float("nan")


def project_action(action, cloud, step: int, cfg: ProjectionConfig | None = None) -> ProjectionResult:
    """Project ``action`` (7,) or (8,) [m, deg] out of the bowl's interior given the current ``cloud``.

    ``cloud`` is the state the action will be executed on, (N, 3) [m]. ``step`` is the number of
    actions already executed (0 for the first). Only x and y can change.
    """
    cfg = cfg or ProjectionConfig()
    a = np.array(action, dtype=np.float64, copy=True)
    if a.ndim != 1 or a.shape[0] not in (7, 8):
        raise ValueError(f"action must have shape (7,) or (8,), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action holds NaN or inf: {a.tolist()}")
    if not cfg.enabled or step < cfg.start_step:
        return ProjectionResult(action=a, fired=False)
    axis = bowl_axis_xy(cloud)
    radius = bowl_radius(cloud, cfg.fraction, axis_xy=axis)
    boundary = radius - cfg.margin_m
    point = pinch_point_xy(a, cloud) if cfg.reference == "rim" else a[:2].copy()
    offset = point - axis
    distance = float(np.linalg.norm(offset))
    if boundary <= 0.0 or distance >= boundary:
        return ProjectionResult(
            action=a, fired=False, radius_m=radius, boundary_m=boundary, distance_m=distance
        )
    if distance > 1e-9:
        direction = offset / distance
    else:
        # Exactly on the axis the radial direction is undefined: use the fingers' closing axis
        # (tool y), which is radial for a pinch across a wall.
        closing = tool_rotation(a[3], a[4], a[5])[:2, 1]
        direction = closing / max(float(np.linalg.norm(closing)), 1e-12)
    # Shift x, y so that the pinch point lands on the circle (the tool line moves rigidly).
    a[:2] += axis + boundary * direction - point
    return ProjectionResult(action=a, fired=True, radius_m=radius, boundary_m=boundary, distance_m=distance)


def pinch_point_xy(action, cloud) -> np.ndarray:
    """(x, y) [m] where the tool axis through the TCP crosses the rim's height (z quantile 0.98).

    The TCP's own (x, y) when the rim is not above the TCP or the tool is (nearly) horizontal.
    """
    a = np.asarray(action, dtype=np.float64)
    c = np.asarray(cloud, dtype=np.float64)
    rim_z = float(np.quantile(c[:, 2], RIM_QUANTILE))
    approach = tool_rotation(a[3], a[4], a[5])[:, 2]  # points from the hand to the fingertips
    if rim_z <= a[2] or approach[2] > -0.2:
        return a[:2].copy()
    s = (rim_z - a[2]) / -approach[2]  # distance back up the approach axis to the rim's height
    return a[:2] - s * approach[:2]
