"""ClayWorld: the embedded default world — a clay cylinder on the stage, pinched by the gripper.

Units: metres and degrees; robot base frame (``pinchbot.frames``). The stage top is the floor of
the voxel grid. The initial state is a solid cylinder centred on the stage, of height 5-8 cm and
constant volume ``SimConfig.volume_m3`` (150 cm^3: radius 3.09 cm at 5 cm, 2.44 cm at 8 cm), which
gives bowls of 7 cm (tall, near-vertical walls) to 12 cm (flared walls) at wall thicknesses of
8-10 mm.

Tearing: a wall squeezed thinner than ``SimConfig.min_wall_m`` (5 mm) tears. The clay left between
the finger pads is lost (a hole opens), ``state.torn`` becomes true and the lost volume is
counted. Such states are irrecoverable: pinches only move clay, they cannot fill a hole.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pinchbot.config import check
from pinchbot.frames import (
    ACTION_NAMES,
    PHYSICAL_ACTION_DIM,
    STAGE_CENTER_XY_M,
    STAGE_TOP_Z_M,
    WORKSPACE_HIGH,
    WORKSPACE_LOW,
    wrap_rz_deg,
)
from pinchbot.sim import clay, flow
from pinchbot.sim.gripper import GripperConfig, ToolPose
from pinchbot.sim.surface import sample_mesh, surface_mesh

HEIGHT_RANGE_M = (0.05, 0.08)
# Finger coverage is computed up to this many cells above the clay; clay cannot rise higher in one pinch.
WINDOW_HEADROOM_CELLS = 16


@dataclass
class SimConfig:
    """Simulator settings.

    cell_m: voxel size [m] (<= 2.5 mm keeps the walls several cells thick).
    half_extent_m: the grid spans the stage centre +- this in x and y [m].
    grid_height_m: grid height above the stage [m].
    volume_m3: clay volume, constant over every initial height.
    min_wall_m: walls squeezed thinner than this tear.
    max_push_cells: how far ahead of a finger clay is pushed before it flows to free space.
    """

    cell_m: float = 0.0025
    half_extent_m: float = 0.09
    grid_height_m: float = 0.14
    volume_m3: float = 150e-6
    min_wall_m: float = 0.005
    max_push_cells: int = 4
    gripper: GripperConfig = field(default_factory=GripperConfig)

    def __post_init__(self):
        check(0.0005 <= self.cell_m <= 0.005, f"sim.cell_m must be in [0.5, 5] mm, got {self.cell_m} m")
        check(self.half_extent_m >= 0.07, "sim.half_extent_m must be >= 0.07 m to hold a 12 cm bowl")
        check(self.grid_height_m >= 0.09, "sim.grid_height_m must be >= 0.09 m")
        check(self.volume_m3 > 0, "sim.volume_m3 must be > 0")
        check(self.min_wall_m >= 0, "sim.min_wall_m must be >= 0")
        check(self.max_push_cells >= 0, "sim.max_push_cells must be >= 0")


def cylinder_radius_m(height_m: float, volume_m3: float) -> float:
    """Radius [m] of the cylinder of the given height and volume."""
    return float(np.sqrt(volume_m3 / (np.pi * height_m)))


def validate_action(action) -> np.ndarray:
    """A physical action (7,) or (8,) as float64, or a ValueError naming the problem."""
    a = np.asarray(action, dtype=np.float64)
    if a.shape not in ((PHYSICAL_ACTION_DIM,), (PHYSICAL_ACTION_DIM + 1,)):
        raise ValueError(f"action must have shape (7,) or (8,) [x,y,z,Rx,Ry,Rz,d(,gamma)], got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action holds NaN or inf: {a.tolist()}")
    return a


def clip_to_workspace(action) -> tuple[np.ndarray, list[str]]:
    """Clip the 7 physical dims to the workspace (Rz wrapped into its window) -> (action, clipped names)."""

    a = validate_action(action).copy()
    a[5] = wrap_rz_deg(a[5])
    clipped = np.clip(a[:7], WORKSPACE_LOW, WORKSPACE_HIGH)
    names = [ACTION_NAMES[i] for i in range(7) if clipped[i] != a[i]]
    a[:7] = clipped
    return a, names


class ClayWorld:
    """Clay on the stage and a gripper that pinches it. Deterministic; sampling is seeded."""

    def __init__(self, config: SimConfig | None = None, seed: int = 0):
        self.config = config or SimConfig()
        c = self.config
        self.h = c.cell_m
        n_xy = int(round(2 * c.half_extent_m / c.cell_m))
        n_z = int(round(c.grid_height_m / c.cell_m))
        self.shape = (n_xy, n_xy, n_z)
        self.origin = np.array(
            [STAGE_CENTER_XY_M[0] - c.half_extent_m, STAGE_CENTER_XY_M[1] - c.half_extent_m, STAGE_TOP_Z_M]
        )
        self._geom = c.gripper.params()
        self._rng = np.random.default_rng(seed)
        self.occ = np.zeros(self.shape, dtype=np.float32)
        self._cov = np.zeros(self.shape, dtype=np.float32)
        self._owner = np.full(self.shape, -1, dtype=np.int8)
        self._swept = np.zeros(self.shape, dtype=np.bool_)
        n_cells = int(np.prod(self.shape))
        self._cells = np.zeros(n_cells, dtype=np.int64)  # the cells a finger covers in a sub-step
        self._visited = np.zeros(n_cells, dtype=np.int32)
        self._dist = np.zeros(n_cells, dtype=np.int32)
        self._source = np.zeros(n_cells, dtype=np.int64)
        self._buckets = np.full(flow.n_cost_buckets(self.shape), -1, dtype=np.int64)
        self._demand = np.zeros(n_cells, dtype=np.float32)
        self._stamp = 0
        self._top_k = 0
        self._mesh = None
        self.height_m = None
        self.torn = False
        self.torn_volume_m3 = 0.0
        self.n_pinches = 0

    # ------------------------------------------------------------------ state
    def reset(self, height_m: float = 0.06, seed: int | None = None) -> None:
        """A fresh solid cylinder of ``height_m`` (5-8 cm) and the configured volume."""
        if not HEIGHT_RANGE_M[0] - 1e-9 <= height_m <= HEIGHT_RANGE_M[1] + 1e-9:
            raise ValueError(f"initial height must be in [0.05, 0.08] m, got {height_m}")
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        radius = cylinder_radius_m(height_m, self.config.volume_m3)
        occ = clay.cylinder_occupancy(self.shape, self.origin, self.h, STAGE_CENTER_XY_M, radius, height_m)
        occ *= np.float32(self.config.volume_m3 / (occ.sum(dtype=np.float64) * self.h**3))
        self.occ = occ
        self._update_top()
        self.height_m = float(height_m)
        self.torn = False
        self.torn_volume_m3 = 0.0
        self.n_pinches = 0
        self._mesh = None

    def volume_m3(self) -> float:
        return float(self.occ.sum(dtype=np.float64) * self.h**3)

    def get_state(self) -> dict:
        return {
            "occ": self.occ.copy(),
            "height_m": self.height_m,
            "torn": self.torn,
            "torn_volume_m3": self.torn_volume_m3,
            "n_pinches": self.n_pinches,
        }

    def set_state(self, state: dict) -> None:
        self.occ = state["occ"].astype(np.float32).copy()
        self._update_top()
        self.height_m, self.torn = state["height_m"], state["torn"]
        self.torn_volume_m3, self.n_pinches = state["torn_volume_m3"], state["n_pinches"]
        self._mesh = None

    # ------------------------------------------------------------ observation
    def surface_mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """(vertices (V, 3) [m], faces (F, 3)) of the visible clay surface (not the stage contact)."""
        if self._mesh is None:
            self._mesh = surface_mesh(self.occ, self.origin, self.h)
        return self._mesh

    def sample_surface(self, n_points: int = 2048, seed: int | None = None) -> np.ndarray:
        """``n_points`` surface points (n, 3) float32 [m], seeded by ``seed`` or the world's RNG."""
        rng = self._rng if seed is None else np.random.default_rng(seed)
        verts, faces = self.surface_mesh()
        return sample_mesh(verts, faces, n_points, rng)

    # ----------------------------------------------------------------- action
    def pinch(self, action) -> dict:
        """Execute one pinch: approach open, close to ``d``, open, retract.

        action: (7,) or (8,) ``[x, y, z, Rx, Ry, Rz, d(, gamma)]`` (m, deg). Actions outside the
        workspace are clipped (``info["clipped"]`` names the dimensions).
        """
        if self.height_m is None:
            raise RuntimeError("call reset() before pinch()")
        a, clipped = clip_to_workspace(action)
        g = self.config.gripper
        pose = ToolPose.from_action(a[:7])
        d = float(a[6])
        volume_before = self.volume_m3()
        step = 0.5 * self.h

        # Approach along the tool axis, open at ``open_m``.
        start = pose.position_m - g.approach_m * pose.approach_axis
        n_app = int(np.ceil(g.approach_m / step))
        tcps = start + (np.arange(1, n_app + 1) / n_app)[:, None] * (pose.position_m - start)
        gaps = np.full(n_app, g.open_m)
        lo, hi = self._windows(pose.rotation, tcps, gaps)
        dirs = np.stack([pose.approach_axis, pose.approach_axis])
        moved, lost = self._motion(pose.rotation, tcps, gaps, lo, hi, dirs, 0.0, 0.0)

        # Close from open_m to d: each finger moves (open_m - d) / 2 along the closing axis.
        travel = max(g.open_m - d, 0.0) / 2
        n_close = max(int(np.ceil(travel / step)), 1)
        gaps = g.open_m - 2 * travel * np.arange(1, n_close + 1) / n_close
        tcps = np.broadcast_to(pose.position_m, (n_close, 3))
        lo, hi = self._windows(pose.rotation, tcps, gaps)
        dirs = np.stack([pose.closing_axis, -pose.closing_axis])
        moved, lost = self._motion(pose.rotation, tcps, gaps, lo, hi, dirs, moved, lost)

        torn_now = self._tear(pose, d) if d < self.config.min_wall_m else 0.0
        self._update_top()
        self.n_pinches += 1
        self._mesh = None
        volume = self.volume_m3()
        return {
            "clipped": bool(clipped),
            "clipped_dims": clipped,
            "executed_action": a,
            "moved_volume_m3": moved * self.h**3,
            "contact": moved > 0.0,
            "torn": self.torn,
            "torn_this_pinch": torn_now > 0.0,
            "torn_volume_m3": self.torn_volume_m3,
            "unplaced_volume_m3": lost * self.h**3,
            "volume_m3": volume,
            "volume_change_m3": volume - volume_before,
        }

    # -------------------------------------------------------------- internals
    def _windows(self, rot: np.ndarray, tcps: np.ndarray, gaps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Grid index boxes (lo, hi), (n, 3) each, around both fingers at TCPs ``tcps`` (n, 3) [m] and
        openings ``gaps`` (n,) [m], cut above the clay (nothing to push there)."""
        g = self.config.gripper
        openings, which = np.unique(gaps, return_inverse=True)
        offsets = []
        for gap in openings:
            half_y = gap / 2 + g.thickness_m + g.curvature_m
            corners = np.array(
                [
                    [x, y, z]
                    for x in (-g.width_m / 2, g.width_m / 2)
                    for y in (-half_y, half_y)
                    for z in (-g.body_m, g.tip_m)
                ]
            )
            offsets.append(corners @ rot.T)
        world = tcps[:, None, :] + np.stack(offsets)[which.reshape(-1)]
        lo = np.floor((world.min(axis=1) - self.h - self.origin) / self.h).astype(np.int64)
        hi = np.ceil((world.max(axis=1) + self.h - self.origin) / self.h).astype(np.int64) + 1
        hi[:, 2] = np.minimum(hi[:, 2], self._top_k + WINDOW_HEADROOM_CELLS)
        return np.clip(lo, 0, self.shape), np.clip(hi, 0, self.shape)

    def _motion(self, rot, tcps, gaps, lo, hi, dirs, moved, lost) -> tuple[float, float]:
        """Move the fingers through the sub-steps (TCPs, openings, index boxes); returns the volume
        moved and the volume that found no place [cells], added to ``moved`` and ``lost``."""
        moved, lost, self._stamp = clay.pinch_motion(
            self.occ,
            self._cov,
            self._owner,
            self._swept,
            self._cells,
            self._visited,
            self._dist,
            self._source,
            self._buckets,
            self._demand,
            self._stamp,
            lo,
            hi,
            np.ascontiguousarray(tcps),
            np.asarray(gaps, dtype=np.float64),
            self.origin,
            self.h,
            rot,
            self._geom,
            dirs,
            self.config.max_push_cells,
            moved,
            lost,
        )
        return moved, lost

    def _update_top(self) -> None:
        self._top_k = clay.top_layer(self.occ)

    def _tear(self, pose: ToolPose, d: float) -> float:
        """Remove the clay left between the pads (a wall thinner than ``min_wall_m``) -> lost volume [m^3]."""
        g = self.config.gripper
        lo, hi = (b[0] for b in self._windows(pose.rotation, pose.position_m[None], np.array([d])))
        idx = np.stack(np.meshgrid(*[np.arange(a, b) for a, b in zip(lo, hi)], indexing="ij"), -1).reshape(
            -1, 3
        )
        q = (self.origin + (idx + 0.5) * self.h - pose.position_m) @ pose.rotation
        u = q[:, 0] / (g.width_m / 2)
        bend = g.curvature_m * np.clip(1 - u**2, 0, None)
        between = (
            (np.abs(q[:, 0]) <= g.width_m / 2)
            & (np.abs(q[:, 1] - bend) <= d / 2 + 0.5 * self.h)
            & (q[:, 2] <= g.tip_m)
            & (q[:, 2] >= -g.body_m)
        )
        cells = idx[between]
        lost = float(self.occ[cells[:, 0], cells[:, 1], cells[:, 2]].sum(dtype=np.float64)) * self.h**3
        if lost > 0.0:
            self.occ[cells[:, 0], cells[:, 1], cells[:, 2]] = 0.0
            self.torn = True
            self.torn_volume_m3 += lost
        return lost
