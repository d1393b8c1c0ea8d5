"""The MPM cross-check on an existing engine: NVIDIA Newton's implicit MPM (docs/mpm.md).

``NewtonMPMClay`` is ``MPMClay`` (the same cylinder, particles, readout and actions) with the
mechanics done by ``newton.solvers.SolverImplicitMPM`` (Newton 1.8, Warp kernels on CPU or CUDA): an
implicit MPM after Daviet & Bertails-Descoubes 2016 ("A semi-implicit material point method for the
continuum simulation of granular materials", SIGGRAPH) whose yield surface is Drucker-Prager with a
cohesion (deviatoric yield stress), pressure caps and optional hardening. With internal friction 0
and symmetric pressure caps far above any stress here it is the same von Mises clay as the own
backend: yield when the deviatoric stress norm reaches ``yield_pa``; elastic below it (Young's
modulus, Poisson's ratio).

Scene, in world coordinates (``pinchbot.frames``): the particles of ``MPMClay.reset``; the stage as a
ground plane at the stage top with friction ``STAGE_FRICTION`` (the clay sticks to the bat); the two
fingers as kinematic bodies, each a closed triangle mesh of the voxel clay's finger
(``GripperConfig``: the 30 x 8 mm pad bent by its curvature, the tip 12 mm below the TCP, the body
above), posed along ``ClayWorld.pinch``'s path: approach open at ``open_m`` from ``approach_m`` back,
then close to ``d``. Opening and retracting are a release: the fingers leave and the clay settles for
``relax_s``. The fingers move at ``speed_m_s`` by ``step_cells`` of a cell per step (the implicit
solver has no wave-speed time-step limit); while no clay is within 3 cells they jump ahead.

Newton and Warp come with the ``[mpm]`` extra and are imported only here, when a clay is made.
Warp compiles its kernels on first use (minutes on CPU; cached in ~/.cache/warp).
Units: SI (m, s, kg, Pa).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from pinchbot.config import check
from pinchbot.frames import STAGE_CENTER_XY_M, STAGE_TOP_Z_M
from pinchbot.sim.gripper import GripperConfig
from pinchbot.sim.mpm import kernels as K
from pinchbot.sim.mpm.mls_mpm import MPMClay, MPMConfig

STAGE_FRICTION = 10.0  # Coulomb coefficient of the stage: clay does not slide on the bat
PARKED_M = 1.0  # fingers not in use wait this far above the stage (out of the grid)
PRESSURE_CAP_PA = 1.0e9  # compressive and tensile yield pressure: far above any stress of a pinch


def import_newton():
    """(newton, warp, SolverImplicitMPM), or ImportError naming the extra."""
    try:
        import newton
        import warp as wp
        from newton.solvers import SolverImplicitMPM
    except ImportError as e:
        raise ImportError(
            f"the Newton MPM backend needs newton and warp-lang ({e.name} is missing): "
            "pip install 'pinchbot[mpm]'"
        ) from None
    return newton, wp, SolverImplicitMPM


@dataclass
class NewtonMPMConfig(MPMConfig):
    """``MPMConfig`` (resolution, material, grid; ``mach`` and ``cfl`` are the own backend's and unused
    here) plus the implicit solver's settings.

    speed_m_s: finger speed [m/s]; rho v^2 stays far below the yield stress (18 Pa at 0.1 m/s).
    step_cells: finger travel per step in cells (sets the time step: step_cells * cell_m / speed_m_s).
    iterations / tolerance: the rheology solver's iteration cap and residual tolerance per step.
    device: Warp device, ``cpu`` or ``cuda`` (``cuda:N``).
    collider_basis / integration_scheme / strain_basis: Newton's discretisation (its pinch example's:
        particle contacts ``pic27``, GIMP, discontinuous linear strain ``P1d``).
    project_outside: also push particles out of the colliders after each step (Newton's option).
    settle_s: how long the fresh cylinder settles on the stage in ``reset`` [s].
    """

    speed_m_s: float = 0.1
    step_cells: float = 0.25
    iterations: int = 250
    tolerance: float = 1.0e-4
    device: str = "cpu"
    collider_basis: str = "pic27"
    integration_scheme: str = "gimp"
    strain_basis: str = "P1d"
    project_outside: bool = False
    settle_s: float = 0.05
    residual_strain: str = "none"

    def __post_init__(self):
        super().__post_init__()
        check(0 < self.speed_m_s <= 2.0, f"mpm.speed_m_s must be in (0, 2], got {self.speed_m_s}")
        check(0 < self.step_cells <= 1.0, f"mpm.step_cells must be in (0, 1], got {self.step_cells}")
        check(self.iterations >= 1 and self.tolerance > 0, "mpm.iterations must be >= 1, tolerance > 0")
        check(
            self.device == "cpu" or self.device.startswith("cuda"),
            f"mpm.device must be cpu or cuda[:N], got {self.device!r}",
        )

    @property
    def dt_s(self) -> float:
        return self.step_cells * self.cell_m / self.speed_m_s


def finger_mesh(g: GripperConfig, finger: int, n_x: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Closed triangle mesh of finger ``finger`` (0 convex on tool -y, 1 concave on +y) in its frame
    (tool axes, origin on the closing axis at the finger's half-gap offset): the pad's inner face at
    y = bend(x) (sagitta ``curvature_m`` across the width), thickness ``thickness_m`` outwards, tool z
    from -body_m to tip_m -> (vertices (V, 3) float32 [m], triangle indices (3F,) int32)."""
    x = np.linspace(-g.width_m / 2, g.width_m / 2, n_x + 1)
    bend = g.curvature_m * (1 - (2 * x / g.width_m) ** 2)
    y_lo, y_hi = (bend - g.thickness_m, bend) if finger == 0 else (bend, bend + g.thickness_m)
    z = (-g.body_m, g.tip_m)
    # Station i has 4 vertices: (y_lo, z0), (y_hi, z0), (y_hi, z1), (y_lo, z1).
    corners = [((y_lo[i], z[0]), (y_hi[i], z[0]), (y_hi[i], z[1]), (y_lo[i], z[1])) for i in range(n_x + 1)]
    verts = np.array([[x[i], y, zz] for i in range(n_x + 1) for y, zz in corners[i]])
    tris = []

    def quad(a, b, c, d, normal):
        for t in ((a, b, c), (a, c, d)):
            n = np.cross(verts[t[1]] - verts[t[0]], verts[t[2]] - verts[t[0]])
            tris.append(t if n @ normal >= 0 else (t[0], t[2], t[1]))

    for i in range(n_x):
        a, b = 4 * i, 4 * (i + 1)
        quad(a + 0, b + 0, b + 3, a + 3, np.array([0, -1, 0]))  # y_lo face
        quad(a + 1, b + 1, b + 2, a + 2, np.array([0, 1, 0]))  # y_hi face
        quad(a + 0, b + 0, b + 1, a + 1, np.array([0, 0, -1]))  # z0 (body end)
        quad(a + 3, b + 3, b + 2, a + 2, np.array([0, 0, 1]))  # z1 (fingertip)
    quad(0, 1, 2, 3, np.array([-1, 0, 0]))
    e = 4 * n_x
    quad(e, e + 1, e + 2, e + 3, np.array([1, 0, 0]))
    return verts.astype(np.float32), np.asarray(tris, dtype=np.int32).ravel()


class NewtonMPMClay(MPMClay):
    """``MPMClay`` on Newton's implicit MPM: the same reset, actions, volume and surface readout."""

    def __init__(self, config: NewtonMPMConfig | None = None, seed: int = 0):
        config = config or NewtonMPMConfig()
        if not isinstance(config, NewtonMPMConfig):
            raise ValueError("NewtonMPMClay needs a NewtonMPMConfig")
        self._newton, _, self._solver_cls = import_newton()
        super().__init__(config, seed)
        self._solver = None

    # ------------------------------------------------------------------ state
    def reset(self, height_m: float = 0.06, seed: int | None = None) -> None:
        """``MPMClay.reset``'s cylinder, then the Newton model of it, the stage and the fingers."""
        super().reset(height_m, seed)
        newton, solver_cls = self._newton, self._solver_cls
        c = self.config
        g = c.sim.gripper
        builder = newton.ModelBuilder(up_axis=newton.Axis.Z, gravity=(0.0, 0.0, -c.gravity_m_s2))
        solver_cls.register_custom_attributes(builder)
        # Newton's frame is the world's shifted to the stage centre on the stage top, so its grid's cell
        # faces (multiples of cell_m) lie on the stage and the particle lattice fills whole cells.
        self._offset = np.array([STAGE_CENTER_XY_M[0], STAGE_CENTER_XY_M[1], STAGE_TOP_Z_M])
        builder.add_ground_plane(
            height=0.0,
            cfg=newton.ModelBuilder.ShapeConfig(mu=STAGE_FRICTION),
        )
        n = len(self.x)
        builder.add_particles(
            pos=[tuple(p) for p in self.x - self._offset],
            vel=[(0.0, 0.0, 0.0)] * n,
            mass=self.pmass.tolist(),
            radius=[0.5 * self.spacing] * n,
        )
        finger_cfg = newton.ModelBuilder.ShapeConfig(density=0.0, mu=c.finger_friction)
        self._fingers = []
        for f in range(2):
            body = builder.add_body(is_kinematic=True, label=f"finger_{f}")
            verts, idx = finger_mesh(g, f)
            builder.add_shape_mesh(body, mesh=newton.Mesh(verts, idx), cfg=finger_cfg)
            self._fingers.append(body)
        self._model = model = builder.finalize(device=c.device)
        mpm = model.mpm
        mpm.young_modulus.fill_(c.youngs_pa)
        mpm.poisson_ratio.fill_(c.poisson)
        mpm.friction.fill_(0.0)  # no internal friction: von Mises
        mpm.yield_stress.fill_(c.yield_pa)
        mpm.yield_pressure.fill_(PRESSURE_CAP_PA)
        mpm.tensile_yield_ratio.fill_(1.0)
        sc = solver_cls.Config()
        sc.voxel_size = c.cell_m
        sc.grid_type = "sparse"
        sc.max_active_cell_count = -1  # exact per-step allocation (a capacity makes CPU kernels sweep it all)
        sc.strain_basis = c.strain_basis
        sc.velocity_basis = "Q1"
        sc.collider_basis = c.collider_basis
        sc.integration_scheme = c.integration_scheme
        sc.transfer_scheme = "apic"
        sc.max_iterations = c.iterations
        sc.tolerance = c.tolerance
        sc.carry_residual_strain = c.residual_strain
        self._solver = solver_cls(model, sc)
        self._state = model.state()
        self._park()
        self._solver.reset(self._state)
        self._jp = np.ones(n)
        # The clay settles on the stage (its contact holds the particles a fraction of a cell into the
        # plane: docs/mpm.md, "Limits"); the pinches start from that rest state.
        for _ in range(int(np.ceil(c.settle_s / c.dt_s))):
            self._step()
        self._read_back()
        self.n_substeps = 0

    def _park(self) -> None:
        """Fingers out of the way (above the grid), at rest."""
        q = np.zeros((2, 7))
        q[:, 2] = PARKED_M
        q[:, 0] = [0.0, 0.2]
        q[:, 6] = 1.0
        self._set_fingers(q, np.zeros((2, 6)))

    def _set_fingers(self, q: np.ndarray, qd: np.ndarray) -> None:
        body_q = self._state.body_q.numpy()
        body_qd = self._state.body_qd.numpy()
        body_q[self._fingers] = q
        body_qd[self._fingers] = qd
        self._state.body_q.assign(body_q)
        self._state.body_qd.assign(body_qd)

    def _read_back(self) -> None:
        """Particles' positions (world frame) and elastic deformation gradients Fe from the Newton
        state into x and F, and the plastic volume ratios Jp."""
        self.x = self._state.particle_q.numpy().astype(np.float64) + self._offset
        self.F = self._state.mpm.particle_elastic_strain.numpy().astype(np.float64)
        self._jp = self._state.mpm.particle_Jp.numpy().astype(np.float64)

    def particle_volumes_m3(self) -> np.ndarray:
        """The particles' current volumes V0 det(Fe) Jp (N,) [m^3] (Fe elastic, Jp plastic)."""
        return self.vol0 * np.linalg.det(self.F) * self._jp

    # ------------------------------------------------------------------ steps
    # ``MPMClay.pinch`` drives the pinch (approach, close, release) through ``_move`` and ``_release``.
    def _release(self, pose, d, vel) -> None:
        """Open and retract: the fingers leave (no adhesion) and the clay settles for relax_s."""
        self._park()
        for _ in range(int(np.ceil(self.config.relax_s / self.config.dt_s))):
            self._step()
        self._read_back()

    def _finger_poses(self, pose, tcp, gap, tcp_vel, gap_rate) -> tuple[np.ndarray, np.ndarray]:
        """Body transforms (2, 7: position, quaternion xyzw) and spatial velocities (2, 6: linear,
        angular) of the fingers at TCP ``tcp`` and opening ``gap``, moving at ``tcp_vel`` / ``gap_rate``."""
        quat = Rotation.from_matrix(pose.rotation).as_quat()
        y = pose.closing_axis
        q, qd = np.zeros((2, 7)), np.zeros((2, 6))
        for f, side in enumerate((-1.0, 1.0)):
            q[f, :3] = tcp - self._offset + side * 0.5 * gap * y
            q[f, 3:] = quat
            qd[f, :3] = tcp_vel + side * 0.5 * gap_rate * y
        return q, qd

    def _move(self, pose, tcp0, tcp_dir, gap0, gap_rate, travel_m, vel=None) -> None:
        """Move the fingers ``travel_m`` [m] (each) from TCP ``tcp0`` / opening ``gap0``: the TCP moves
        along ``tcp_dir`` and the opening changes ``gap_rate`` times as fast, at ``speed_m_s`` (``vel``,
        the own backend's finger velocities, is not used); free travel is skipped."""
        c = self.config
        step = c.speed_m_s * c.dt_s
        geom = self._geom
        done, chunk = 0.0, 10
        while done < travel_m - 1e-12:
            tcp, gap = tcp0 + done * tcp_dir, gap0 + gap_rate * done
            self._read_back()
            clear = K.finger_clearance(self.x, tcp, gap, pose.rotation, geom)
            if clear > 3 * self.dx:  # no clay within reach: jump ahead (SDFs are 1-Lipschitz)
                done = min(done + clear - 2 * self.dx, travel_m)
                continue
            n = max(int(min(chunk, np.ceil((travel_m - done) / step - 1e-9))), 1)
            ds = min(step, (travel_m - done) / n)
            speed = ds / c.dt_s
            for _ in range(n):
                tcp, gap = tcp0 + done * tcp_dir, gap0 + gap_rate * done
                self._set_fingers(*self._finger_poses(pose, tcp, gap, speed * tcp_dir, speed * gap_rate))
                self._step()
                done += ds

    def _step(self) -> None:
        dt = self.config.dt_s
        self._solver.step(self._state, self._state, None, None, dt)
        if self.config.project_outside:
            self._solver.project_outside(self._state, self._state, dt)
        self.n_substeps += 1
