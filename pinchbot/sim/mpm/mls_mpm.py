"""MPMClay: the continuum-mechanics cross-check of the voxel clay, own backend (docs/mpm.md).

The package's explicit MLS-MPM (``pinchbot sim compare --backend own``), kept next to Newton's
implicit MPM (``pinchbot.sim.mpm.newton_mpm``, the default backend, which subclasses this class for its
cylinder, actions and readout) as a second, independent implementation of the same material.

An elastoplastic continuum (von Mises, Hencky strain; MLS-MPM, ``pinchbot.sim.mpm.kernels``) in the
voxel world's setting: the same cylinder (``SimConfig.volume_m3``, height 5-8 cm, centred on the
stage), the same two finger bodies (the voxel clay's finger signed distance: pads, curvature, tips
and the body above them) along the same pinch path as ``ClayWorld.pinch`` (approach open at
``open_m`` from ``approach_m`` back, close to ``d``), the stage as a sticky floor. Opening and
retracting are a release: the fingers leave the clay (no adhesion) and it relaxes under gravity.

Quasi-static loading: the fingers move at ``mach`` times the dilatational wave speed, so inertial
stress (rho v^2) stays a few per cent of the yield stress; while no clay is within a few cells of
the fingers they skip ahead along their path (nothing to push there). The time step is ``cfl``
cells of wave travel per substep.

Readout: the particles' volumes are splatted onto an occupancy grid whose cells are the particle
spacing, and that grid goes through the voxel clay's own surface code (``pinchbot.sim.surface``):
the same iso-surface at occupancy 0.5, the same seeded area-weighted samples. Units: SI (m, s, Pa).
Deterministic: the kernels run serially; the seed only drives the surface sampling.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pinchbot.config import check
from pinchbot.frames import STAGE_CENTER_XY_M, STAGE_TOP_Z_M
from pinchbot.sim.gripper import ToolPose
from pinchbot.sim.mpm import kernels as K
from pinchbot.sim.surface import sample_mesh, surface_mesh
from pinchbot.sim.world import HEIGHT_RANGE_M, SimConfig, clip_to_workspace, cylinder_radius_m


@dataclass
class MPMConfig:
    """The MPM clay: resolution, material (sources in docs/mpm.md) and loading.

    cell_m: MPM grid spacing [m]; particles sit 2 per cell and axis (8 per cell).
    youngs_pa / poisson / yield_pa / density_kg_m3: Young's modulus [Pa], Poisson's ratio, von Mises
        yield stress [Pa] (the bound on the deviatoric Kirchhoff stress norm, as Genesis's
        ``ElastoPlastic.von_mises_yield_stress``; uniaxial yield = sqrt(3/2) times this), density.
    finger_friction: Coulomb friction of clay on the finger pads.
    mach: finger speed / dilatational wave speed (quasi-static loading).
    cfl: wave travel per substep in cells.
    relax_s: how long the clay settles after the release [s] (many wave transits).
    relax_damping_per_s: velocity damping while it settles [1/s].
    half_extent_m / grid_height_m: MPM grid around the stage centre (x, y) and above the stage [m].
    """

    cell_m: float = 0.005
    youngs_pa: float = 1.0e6
    poisson: float = 0.4
    yield_pa: float = 1.0e4
    density_kg_m3: float = 1800.0
    gravity_m_s2: float = 9.81
    finger_friction: float = 0.3
    mach: float = 0.03
    cfl: float = 0.4
    relax_s: float = 0.02
    relax_damping_per_s: float = 200.0
    half_extent_m: float = 0.075
    grid_height_m: float = 0.12
    sim: SimConfig = field(default_factory=SimConfig)

    def __post_init__(self):
        check(0.002 <= self.cell_m <= 0.01, f"mpm.cell_m must be in [2, 10] mm, got {self.cell_m} m")
        check(self.youngs_pa > 0 and self.yield_pa > 0, "mpm.youngs_pa and mpm.yield_pa must be > 0")
        check(0.0 <= self.poisson < 0.49, f"mpm.poisson must be in [0, 0.49), got {self.poisson}")
        check(self.density_kg_m3 > 0, "mpm.density_kg_m3 must be > 0")
        check(0 < self.mach <= 0.2, f"mpm.mach must be in (0, 0.2], got {self.mach}")
        check(0 < self.cfl <= 0.5, f"mpm.cfl must be in (0, 0.5], got {self.cfl}")
        check(self.finger_friction >= 0 and self.relax_s >= 0, "mpm friction and relax_s must be >= 0")

    @property
    def mu_lam(self) -> tuple[float, float]:
        e, nu = self.youngs_pa, self.poisson
        return e / (2 * (1 + nu)), e * nu / ((1 + nu) * (1 - 2 * nu))

    @property
    def wave_speed_m_s(self) -> float:
        mu, lam = self.mu_lam
        return float(np.sqrt((lam + 2 * mu) / self.density_kg_m3))

    @property
    def dt_s(self) -> float:
        return self.cfl * self.cell_m / self.wave_speed_m_s

    @property
    def finger_speed_m_s(self) -> float:
        return self.mach * self.wave_speed_m_s


class MPMClay:
    """Clay cylinder, elastoplastic, pinched by the gripper (same actions as ``ClayWorld.pinch``)."""

    def __init__(self, config: MPMConfig | None = None, seed: int = 0):
        self.config = c = config or MPMConfig()
        self.dx = c.cell_m
        self.spacing = c.cell_m / 2
        n_xy = int(np.ceil(2 * c.half_extent_m / self.dx)) + 1
        n_z = int(np.ceil(c.grid_height_m / self.dx)) + 4
        # Nodes k <= 2 are the stage: node 2 lies on the stage top.
        self.stage_k = 2
        self.origin = np.array(
            [
                STAGE_CENTER_XY_M[0] - c.half_extent_m,
                STAGE_CENTER_XY_M[1] - c.half_extent_m,
                STAGE_TOP_Z_M - self.stage_k * self.dx,
            ]
        )
        self.gm = np.zeros((n_xy, n_xy, n_z))
        self.gv = np.zeros((n_xy, n_xy, n_z, 3))
        self._geom = c.sim.gripper.params()
        self._rng = np.random.default_rng(seed)
        self.n_substeps = 0
        self.n_pinches = 0
        self.x = None

    # ------------------------------------------------------------------ state
    def reset(self, height_m: float = 0.06, seed: int | None = None) -> None:
        """A solid cylinder of ``height_m`` (5-8 cm) and ``SimConfig.volume_m3``, at rest: particles on
        a lattice of spacing cell_m / 2 (cell centres of the readout grid), sharing the volume."""
        if not HEIGHT_RANGE_M[0] - 1e-9 <= height_m <= HEIGHT_RANGE_M[1] + 1e-9:
            raise ValueError(f"initial height must be in [0.05, 0.08] m, got {height_m}")
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        s, volume = self.spacing, self.config.sim.volume_m3
        radius = cylinder_radius_m(height_m, volume)
        n_r, n_h = int(np.ceil(radius / s)) + 1, int(round(height_m / s))
        ij = (np.arange(-n_r, n_r) + 0.5) * s
        gx, gy, gz = np.meshgrid(ij, ij, (np.arange(n_h) + 0.5) * s, indexing="ij")
        inside = (gx**2 + gy**2 <= radius**2).ravel()
        pts = np.stack([gx.ravel(), gy.ravel(), gz.ravel()], 1)[inside]
        self.x = pts + np.array([STAGE_CENTER_XY_M[0], STAGE_CENTER_XY_M[1], STAGE_TOP_Z_M])
        n = len(self.x)
        self.vol0 = np.full(n, volume / n)
        self.pmass = self.vol0 * self.config.density_kg_m3
        self.v = np.zeros((n, 3))
        self.C = np.zeros((n, 3, 3))
        self.F = np.tile(np.eye(3), (n, 1, 1))
        self.tau = np.zeros((n, 3, 3))
        self.height_m = float(height_m)
        self.n_pinches = 0
        self.n_substeps = 0

    @property
    def n_particles(self) -> int:
        return 0 if self.x is None else len(self.x)

    def particle_volumes_m3(self) -> np.ndarray:
        """The particles' current volumes V0 det F (N,) [m^3]."""
        return self.vol0 * np.linalg.det(self.F)

    def volume_m3(self) -> float:
        """The continuum's volume: sum of the particles' current volumes [m^3]."""
        return float(np.sum(self.particle_volumes_m3()))

    def occupancy(self) -> tuple[np.ndarray, np.ndarray, float]:
        """(occupancy grid, origin (3,) [m], cell [m]) of the particles' volumes on cells of the
        particle spacing, the bottom layer resting on the stage (the layout ``surface_mesh`` reads)."""
        c, h = self.config, self.spacing
        n_xy = int(round(2 * c.half_extent_m / h))
        n_z = int(round(c.grid_height_m / h))
        origin = np.array(
            [STAGE_CENTER_XY_M[0] - c.half_extent_m, STAGE_CENTER_XY_M[1] - c.half_extent_m, STAGE_TOP_Z_M]
        )
        occ = np.zeros((n_xy, n_xy, n_z))
        weight = self.particle_volumes_m3() / h**3
        K.splat_occupancy(occ, self.x, weight, origin, h)
        return occ.astype(np.float32), origin, h

    def surface_mesh(self) -> tuple[np.ndarray, np.ndarray]:
        occ, origin, h = self.occupancy()
        return surface_mesh(occ, origin, h)

    def sample_surface(self, n_points: int = 2048, seed: int | None = None) -> np.ndarray:
        """``n_points`` surface points (n, 3) float32 [m], as ``ClayWorld.sample_surface``."""
        rng = self._rng if seed is None else np.random.default_rng(seed)
        verts, faces = self.surface_mesh()
        return sample_mesh(verts, faces, n_points, rng)

    # ----------------------------------------------------------------- action
    def pinch(self, action) -> dict:
        """One pinch of the physical action ``[x, y, z, Rx, Ry, Rz, d(, gamma)]`` (m, deg), clipped to
        the workspace as in ``ClayWorld.pinch``: approach, close to ``d``, release, settle."""
        if self.x is None:
            raise RuntimeError("call reset() before pinch()")
        a, clipped = clip_to_workspace(action)
        c, g = self.config, self.config.sim.gripper
        pose = ToolPose.from_action(a[:7])
        d = float(a[6])
        volume_before = self.volume_m3()
        n0 = self.n_substeps
        speed = c.finger_speed_m_s
        # Approach: both fingers along the tool axis, open at open_m.
        start = pose.position_m - g.approach_m * pose.approach_axis
        vel = np.stack([pose.approach_axis, pose.approach_axis]) * speed
        self._move(pose, start, pose.approach_axis, g.open_m, 0.0, g.approach_m, vel)
        # Close: finger 0 (tool -y) moves along +closing axis, finger 1 against it.
        travel = max(g.open_m - d, 0.0) / 2
        vel = np.stack([pose.closing_axis, -pose.closing_axis]) * speed
        self._move(pose, pose.position_m, np.zeros(3), g.open_m, -2.0, travel, vel)
        self._release(pose, d, vel)
        self.n_pinches += 1
        volume = self.volume_m3()
        return {
            "clipped": bool(clipped),
            "executed_action": a,
            "substeps": self.n_substeps - n0,
            "volume_m3": volume,
            "volume_change_m3": volume - volume_before,
        }

    # -------------------------------------------------------------- internals
    def _release(self, pose, d, vel) -> None:
        """Open and retract: the fingers leave the clay (no adhesion) and it settles for relax_s."""
        c = self.config
        n = int(np.ceil(c.relax_s / c.dt_s))
        self._run(n, False, pose.rotation, pose.position_m, np.zeros(3), d, 0.0, vel)

    def _move(self, pose, tcp0, tcp_dir, gap0, gap_rate, travel_m, vel) -> None:
        """Move the fingers ``travel_m`` [m] (each) from TCP ``tcp0`` / opening ``gap0``: the TCP moves
        along ``tcp_dir`` and the opening changes ``gap_rate`` times as fast; free travel is skipped."""
        c = self.config
        step = c.finger_speed_m_s * c.dt_s
        done, chunk = 0.0, 25
        while done < travel_m - 1e-12:
            tcp, gap = tcp0 + done * tcp_dir, gap0 + gap_rate * done
            clear = K.finger_clearance(self.x, tcp, gap, pose.rotation, self._geom)
            if clear > 3 * self.dx:  # no clay within reach: the fingers jump ahead (SDFs are 1-Lipschitz)
                done = min(done + clear - 2 * self.dx, travel_m)
                continue
            n = int(min(chunk, np.ceil((travel_m - done) / step - 1e-9)))
            n = max(n, 1)
            ds = min(step, (travel_m - done) / n)
            self._run(n, True, pose.rotation, tcp, tcp_dir * ds, gap, gap_rate * ds, vel * (ds / step))
            done += n * ds

    def _run(self, n, fingers_on, rot, tcp, dtcp, gap, dgap, vel) -> None:
        """``n`` substeps; the fingers (world-from-tool ``rot``) as in ``kernels.substeps``."""
        c = self.config
        mu, lam = c.mu_lam
        K.substeps(
            n, self.x, self.v, self.C, self.F, self.tau, self.vol0, self.pmass, self.gm, self.gv,
            self.origin, self.dx, c.dt_s, mu, lam, c.yield_pa / (2 * mu), c.gravity_m_s2,
            0.0 if fingers_on else c.relax_damping_per_s, self.stage_k, fingers_on,
            np.asarray(tcp, dtype=np.float64), np.asarray(dtcp, dtype=np.float64), float(gap), float(dgap),
            np.asarray(rot, dtype=np.float64), self._geom, np.ascontiguousarray(vel, dtype=np.float64),
            c.finger_friction,
        )  # fmt: skip
        self.n_substeps += n
