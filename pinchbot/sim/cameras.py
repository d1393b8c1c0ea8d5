"""Simulated RGB-D cameras: the rig's cameras rendered by ray casting the clay, stage and fingers.

Each pixel's ray is cast (Open3D ``RaycastingScene``) into a scene of the clay's surface mesh
(``ClayWorld.surface_mesh``), the stage (a 30 x 30 cm block whose top is the stage plane), the table
below it, and the two fingers at the end-effector pose. Colours: clay terracotta, stage light grey,
table blue-grey, fingers dark grey, Lambert-shaded under one light; rays that hit nothing have no
depth. A D415-like :class:`NoiseModel` then corrupts the depth (see docs/perception.md):

* axial noise growing with distance squared, ``sigma_z = z^2 * subpixel / (f_depth * baseline)``
  (Intel's stereo RMS formula: subpixel 0.08, baseline 55 mm, depth focal length 1005 px of the
  D415's 1280x720 depth stream aligned to colour), then quantisation to ``depth_unit_m`` (1 mm);
* missing pixels at grazing angles (dropout rising from 0 at 70 deg incidence to 1 at 85 deg), at
  depth edges (half the pixels next to a > 1 cm jump), and at random (0.2 %);
* "flying pixels" at edges (10 % of edge pixels get a depth between the two surfaces);
* colour noise (Gaussian, 2 levels of 255);
* optional pose errors, drawn once per ``SimCameras`` (seeded): each fixed camera's extrinsics
  (``extrinsic_error_m`` / ``_deg``) and the wrist camera's pose through the end-effector
  (``wrist_error_m`` / ``_deg``, proprioceptive + hand-eye error). Frames carry the nominal poses
  (the rig's, the reported ``T_base_ee``); the truth is kept in ``SimCameras.last_truth``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

from pinchbot.frames import OBSERVATION_POSE, STAGE_CENTER_XY_M, STAGE_TOP_Z_M
from pinchbot.perception.frames import CameraFrame, Intrinsics
from pinchbot.perception.rig import CameraSpec, Rig
from pinchbot.sim.sensor_kernels import depth_edges, noisy_depth, noisy_rgb

LABELS = {"background": 0, "clay": 1, "stage": 2, "table": 3, "finger": 4}
ALBEDO = {
    "clay": (0.72, 0.42, 0.27),
    "stage": (0.86, 0.86, 0.83),
    "table": (0.30, 0.34, 0.42),
    "finger": (0.22, 0.22, 0.24),
}
BACKGROUND_RGB = (0.55, 0.58, 0.62)
LIGHT_DIR = np.array([0.25, -0.35, 1.0]) / np.linalg.norm([0.25, -0.35, 1.0])
AMBIENT, DIFFUSE = 0.35, 0.65
STAGE_HALF_M = 0.15


@dataclass
class NoiseModel:
    """D415-like sensor model (see the module docstring). Lengths in m, angles in deg.

    subpixel: stereo matching error [px]; baseline_m: stereo baseline; depth_fx_px: depth focal length.
    depth_unit_m: depth quantisation step (the D415 default unit is 1 mm).
    grazing_start_deg / grazing_end_deg: dropout rises linearly from 0 to 1 between these incidences.
    edge_jump_m: a depth jump to a neighbour above this marks an edge pixel; edge_drop_p: chance an
        edge pixel is missing; flying_p: chance a kept edge pixel gets a depth between the surfaces.
    dropout_p: chance any pixel is missing. rgb_sigma: colour noise [levels of 255].
    extrinsic_error_m / _deg: size of each fixed camera's pose error (random direction, drawn once).
    wrist_error_m / _deg: size of the wrist camera's pose error through the end-effector (drawn once).
    """

    subpixel: float = 0.08
    baseline_m: float = 0.055
    depth_fx_px: float = 1005.0
    depth_unit_m: float = 0.001
    grazing_start_deg: float = 70.0
    grazing_end_deg: float = 85.0
    edge_jump_m: float = 0.01
    edge_drop_p: float = 0.5
    flying_p: float = 0.1
    dropout_p: float = 0.002
    rgb_sigma: float = 2.0
    extrinsic_error_m: float = 0.0
    extrinsic_error_deg: float = 0.0
    wrist_error_m: float = 0.002
    wrist_error_deg: float = 1.0

    def __post_init__(self):
        for f in fields(self):
            if getattr(self, f.name) < 0:
                raise ValueError(f"noise.{f.name} must be >= 0, got {getattr(self, f.name)}")
        if self.grazing_end_deg <= self.grazing_start_deg:
            raise ValueError("noise.grazing_end_deg must exceed noise.grazing_start_deg")

    @classmethod
    def perfect(cls) -> NoiseModel:
        """No noise, no dropout, no pose error (ideal cameras)."""
        zero = {f.name: 0.0 for f in fields(cls) if f.name not in ("grazing_start_deg", "grazing_end_deg")}
        return cls(**{**zero, "baseline_m": 0.055, "depth_fx_px": 1005.0, "grazing_start_deg": 89.0,
                      "grazing_end_deg": 90.0})  # fmt: skip


def random_pose_error(rng: np.random.Generator, error_m: float, error_deg: float) -> np.ndarray:
    """4x4 rigid error: a translation of ``error_m`` and a rotation of ``error_deg``, random directions."""
    from scipy.spatial.transform import Rotation

    t, axis = rng.normal(size=3), rng.normal(size=3)
    E = np.eye(4)
    E[:3, :3] = Rotation.from_rotvec(np.deg2rad(error_deg) * axis / np.linalg.norm(axis)).as_matrix()
    E[:3, 3] = error_m * t / np.linalg.norm(t)
    return E


def _box(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (8, 3) and triangles (12, 3) of an axis-aligned box."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    v = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris = [t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))]
    return v, np.array(tris)


def finger_boxes(T_base_ee: np.ndarray, gripper, gap_m: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """The two finger slabs (vertices in the base frame, triangles) at ``T_base_ee``, ``gap_m`` apart."""
    out = []
    half_w = gripper.width_m / 2
    for sign in (-1.0, 1.0):
        y0, y1 = sorted((sign * gap_m / 2, sign * (gap_m / 2 + gripper.thickness_m)))
        v, t = _box((-half_w, y0, -gripper.body_m), (half_w, y1, gripper.tip_m))
        out.append((v @ T_base_ee[:3, :3].T + T_base_ee[:3, 3], t))
    return out


class SimCameras:
    """The rig's cameras in the simulator: ``capture(world, T_base_ee)`` -> one frame per camera.

    noise: a :class:`NoiseModel` (default: the D415-like one; ``NoiseModel.perfect()`` for ideal
    cameras). seed: seeds the
    pose errors (drawn here, once) and the per-capture noise (``capture(..., seed=...)`` reseeds it).
    """

    def __init__(self, rig: Rig, noise: NoiseModel | None = None, seed: int = 0):
        self.rig = rig
        self.noise = NoiseModel() if noise is None else noise
        rng = np.random.default_rng(seed)
        self._errors = {}
        for spec in rig.cameras:
            m, deg = (
                (self.noise.wrist_error_m, self.noise.wrist_error_deg)
                if spec.mount == "wrist"
                else (self.noise.extrinsic_error_m, self.noise.extrinsic_error_deg)
            )
            self._errors[spec.name] = random_pose_error(rng, m, deg)
        self._rng = np.random.default_rng([seed, 1])
        self._rays_cam = {s.name: _pixel_rays(s) for s in rig.cameras}
        self.last_truth: dict = {}
        self._static_cache: dict = {}
        self._banks: dict = {}
        self._bank_rng = np.random.default_rng([seed, 2])

    def true_pose(self, spec: CameraSpec, T_base_ee: np.ndarray) -> np.ndarray:
        """The camera's actual camera-to-base pose (nominal pose times its drawn error)."""
        nominal = spec.T_base_cam if spec.mount == "fixed" else T_base_ee @ spec.T_ee_cam
        return nominal @ self._errors[spec.name]

    def capture(
        self, world, T_base_ee=None, seed: int | None = None, gap_m: float | None = None
    ) -> list[CameraFrame]:
        """Render every camera of the rig -> list of :class:`CameraFrame` (rig order).

        world: a ``ClayWorld``; T_base_ee: 4x4 end-effector pose (default: the observation pose),
        where the fingers are drawn and the wrist camera looks from; gap_m: finger opening (default
        the gripper's open width). ``last_truth`` then holds per camera the true pose ``T_base_cam``
        and the pixel ``labels`` (H, W) int8 (see ``LABELS``).
        """
        T_ee = OBSERVATION_POSE if T_base_ee is None else np.asarray(T_base_ee, dtype=np.float64)
        rng = self._rng if seed is None else np.random.default_rng(seed)
        gripper = world.config.gripper
        verts, faces = world.surface_mesh()
        dynamic = [
            (v, t, "finger")
            for v, t in finger_boxes(T_ee, gripper, gripper.open_m if gap_m is None else gap_m)
        ]
        if len(faces):
            dynamic.insert(0, (verts, faces, "clay"))
        scene = _Scene(_static_geometry() + dynamic)
        frames, self.last_truth = [], {}
        for spec in self.rig.cameras:
            T_true = self.true_pose(spec, T_ee)
            static = self._static_image(spec, T_true)
            roi = np.zeros((spec.height, spec.width), dtype=bool)
            for v, _, name in dynamic:
                for piece in _pieces(v) if name == "finger" else [v]:
                    rect = _roi_rect(spec, T_true, piece)
                    if rect is not None:
                        roi[rect[0] : rect[1], rect[2] : rect[3]] = True
            roi = roi.reshape(-1)
            img = {k: a.copy() for k, a in static.items()}
            if roi.any():
                for k, a in scene.cast(self._rays_cam[spec.name][roi], T_true).items():
                    img[k][roi] = a
            rgb, depth = self._sensor(spec, img, rng)
            frames.append(
                CameraFrame(
                    camera=spec.name,
                    rgb=rgb,
                    depth_m=depth,
                    intrinsics=Intrinsics.of(spec),
                    T_base_ee=T_ee.copy() if spec.mount == "wrist" else None,
                )
            )
            self.last_truth[spec.name] = {"T_base_cam": T_true, "labels": img["label"].reshape(rgb.shape[:2])}
        return frames

    def _static_image(self, spec: CameraSpec, T_true: np.ndarray) -> dict:
        """The stage and table as this camera sees them (cached per camera pose: they never move)."""
        key = (spec.name, T_true.round(9).tobytes())
        if key not in self._static_cache:
            if len(self._static_cache) >= 32:
                self._static_cache.pop(next(iter(self._static_cache)))
            self._static_cache[key] = _Scene(_static_geometry()).cast(self._rays_cam[spec.name], T_true)
        return self._static_cache[key]

    def _sensor(self, spec: CameraSpec, img: dict, rng) -> tuple[np.ndarray, np.ndarray]:
        """Clean render (depth, incidence cosine, colour) -> noisy RGB (H, W, 3) uint8, depth (H, W) [m]."""
        n = self.noise
        shape = (spec.height, spec.width)
        rgb = img["rgb"]
        noise = self._draw("normal", rgb.size, rng) if n.rgb_sigma > 0 else np.zeros(rgb.size, np.float32)
        rgb = noisy_rgb(rgb, noise, np.float32(n.rgb_sigma)).reshape(*shape, 3)
        depth = self._corrupt(img["depth"].reshape(shape), img["cos"].reshape(shape), rng)
        return rgb, depth

    def _draw(self, kind: str, n: int, rng) -> np.ndarray:
        """``n`` float32 standard-normal or uniform [0, 1) numbers: a slice at a random (seeded) offset
        of a bank drawn once. Independent within an image, and ~10x cheaper than fresh draws."""
        bank = self._banks.get(kind)
        if bank is None or len(bank) < 2 * n:
            size = max(4 * n, 1 << 21)
            bank = (
                self._bank_rng.standard_normal(size, np.float32)
                if kind == "normal"
                else self._bank_rng.random(size, np.float32)
            )
            self._banks[kind] = bank
        off = int(rng.integers(0, len(bank) - n))
        return bank[off : off + n]

    def _corrupt(self, depth: np.ndarray, cos_inc: np.ndarray, rng) -> np.ndarray:
        """Apply the noise model to a clean depth image (H, W) float32 [m] (0 = no hit)."""
        n = self.noise
        f32 = np.float32
        size = depth.size
        normal = self._draw("normal", size, rng) if n.subpixel > 0 else np.zeros(size, f32)
        k_sigma = f32(n.subpixel / (n.depth_fx_px * n.baseline_m))
        # Grazing incidence: dropout rising linearly between the two angles (cosines, decreasing).
        c0, c1 = np.cos(np.deg2rad([n.grazing_start_deg, n.grazing_end_deg])).astype(f32)
        uniform = self._draw("uniform", size, rng)
        # Edges (a jump to a 4-neighbour): dropped, or a "flying" depth between the two surfaces.
        idx, nbr_far = depth_edges(depth, f32(n.edge_jump_m))
        drop = np.zeros(len(idx), dtype=bool)
        fly_depth = np.zeros(len(idx), dtype=f32)
        if len(idx):
            v = rng.random(len(idx), dtype=f32)
            drop = v < n.edge_drop_p
            flying = ~drop & (v < n.edge_drop_p + n.flying_p) & (nbr_far < 10.0)
            mix = rng.uniform(0.2, 0.8, len(idx)).astype(f32)
            d = depth.reshape(-1)[idx]
            fly_depth = np.where(flying, d + mix * (nbr_far - d), f32(0.0)).astype(f32)
        return noisy_depth(
            depth, cos_inc, normal, uniform, k_sigma, c0, c1, f32(n.dropout_p), f32(n.depth_unit_m),
            idx, fly_depth, drop,
        )  # fmt: skip


class _Scene:
    """Labelled triangle meshes in an Open3D ``RaycastingScene``; casts a camera's rays into a clean image."""

    def __init__(self, geometry):
        import open3d as o3d

        self.scene = o3d.t.geometry.RaycastingScene()
        n = len(geometry) + 1
        self.label = np.zeros(n + 1, dtype=np.int8)
        self.albedo = np.tile(np.asarray(BACKGROUND_RGB, np.float32) * 255.0, (n + 1, 1))
        for v, t, name in geometry:
            gid = self.scene.add_triangles(
                o3d.core.Tensor(np.asarray(v, np.float32)), o3d.core.Tensor(np.asarray(t, np.uint32))
            )
            self.label[gid] = LABELS[name]
            self.albedo[gid] = np.asarray(ALBEDO[name], np.float32) * 255.0
        self.miss = n

    def cast(self, rays_cam: np.ndarray, T: np.ndarray) -> dict:
        """Rays (N, 3) camera frame (unit z) from pose T -> depth (N,) [m, 0 = miss], cos (N,)
        incidence cosine, rgb (N, 3) float32 shaded albedo [0-255], label (N,) int8."""
        import open3d as o3d

        dirs = rays_cam @ T[:3, :3].T.astype(np.float32)
        rays = np.concatenate([np.broadcast_to(T[:3, 3].astype(np.float32), dirs.shape), dirs], axis=1)
        hit = self.scene.cast_rays(o3d.core.Tensor(rays))
        z = hit["t_hit"].numpy()  # ray directions have unit z in the camera frame: t_hit is the depth
        gid = hit["geometry_ids"].numpy().astype(np.int64)
        missed = ~np.isfinite(z)
        gid[missed] = self.miss
        normals = hit["primitive_normals"].numpy()
        cos_n = np.einsum("ij,ij->i", normals, dirs) / np.linalg.norm(dirs, axis=1)
        normals = normals * np.where(cos_n > 0, -1.0, 1.0).astype(np.float32)[:, None]  # face the camera
        shade = AMBIENT + DIFFUSE * np.clip(normals @ LIGHT_DIR.astype(np.float32), 0.0, None)
        shade[missed] = 1.0
        return {
            "depth": np.where(missed, 0.0, z).astype(np.float32),
            "cos": np.where(missed, 1.0, np.abs(cos_n)).astype(np.float32),
            "rgb": (self.albedo[gid] * shade[:, None]).astype(np.float32),
            "label": self.label[gid],
        }


def _static_geometry() -> list:
    cx, cy = STAGE_CENTER_XY_M
    stage = _box(
        (cx - STAGE_HALF_M, cy - STAGE_HALF_M, 0.0), (cx + STAGE_HALF_M, cy + STAGE_HALF_M, STAGE_TOP_Z_M)
    )
    table = _box((cx - 1.5, cy - 1.5, -0.05), (cx + 1.5, cy + 1.5, 0.0))
    return [(*stage, "stage"), (*table, "table")]


def _pieces(box_verts: np.ndarray, n: int = 8) -> list[np.ndarray]:
    """A box (8 vertices of ``_box``) cut into ``n`` slices along its third axis: their bounding
    boxes are a tight bound for a long finger that reaches up past the wrist camera (one box around
    it would project over the whole image)."""
    bottom, top = box_verts[0::2], box_verts[1::2]
    f = np.linspace(0.0, 1.0, n + 1)[:, None, None]
    levels = bottom[None] + f * (top - bottom)[None]
    return [np.concatenate([levels[k], levels[k + 1]]) for k in range(n)]


_BOX_EDGES = [(i, i ^ b) for i in range(8) for b in (1, 2, 4) if i < i ^ b]
_NEAR_M = 1e-3


def _roi_rect(spec: CameraSpec, T_base_cam: np.ndarray, verts_m: np.ndarray):
    """(v0, v1, u0, u1): the image rectangle that holds the projection of the vertices' bounding box
    (a conservative bound: rays outside it cannot hit that geometry), or None when no part of the
    box lies in front of the camera. A box reaching behind the camera is first cut at 1 mm in front
    of it (its corners there and where its edges cross that plane), so a finger that passes the
    wrist camera bounds only the pixels it can cover."""
    lo, hi = verts_m.min(axis=0), verts_m.max(axis=0)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    inv = np.linalg.inv(T_base_cam)
    pc = corners @ inv[:3, :3].T + inv[:3, 3]
    front = pc[:, 2] >= _NEAR_M
    if not front.all():
        cuts = [
            pc[i] + (_NEAR_M - pc[i, 2]) / (pc[j, 2] - pc[i, 2]) * (pc[j] - pc[i])
            for i, j in _BOX_EDGES
            if front[i] != front[j]
        ]
        pc = np.concatenate([pc[front], np.reshape(cuts, (-1, 3))])
        if len(pc) == 0:
            return None
    u = spec.fx * pc[:, 0] / pc[:, 2] + spec.cx
    v = spec.fy * pc[:, 1] / pc[:, 2] + spec.cy
    u0, u1 = np.clip([np.floor(u.min()) - 2, np.ceil(u.max()) + 3], 0, spec.width).astype(int)
    v0, v1 = np.clip([np.floor(v.min()) - 2, np.ceil(v.max()) + 3], 0, spec.height).astype(int)
    return int(v0), int(v1), int(u0), int(u1)


def _pixel_rays(spec: CameraSpec) -> np.ndarray:
    """(H*W, 3) float32 ray directions in the camera frame through the pixel centres, unit z."""
    u, v = np.meshgrid(np.arange(spec.width, dtype=np.float64), np.arange(spec.height, dtype=np.float64))
    d = np.stack([(u - spec.cx) / spec.fx, (v - spec.cy) / spec.fy, np.ones_like(u)], axis=-1)
    return d.reshape(-1, 3).astype(np.float32)


def with_noise(noise: NoiseModel, **changes) -> NoiseModel:
    """A copy of ``noise`` with some fields changed (e.g. ``wrist_error_m=0.005``)."""
    return replace(noise, **changes)


def surface_distance_m(world, points_m: np.ndarray) -> np.ndarray:
    """Distance (N,) [m] of points (N, 3) [m] to the world's true clay surface mesh."""
    import open3d as o3d

    verts, faces = world.surface_mesh()
    if len(faces) == 0:
        raise ValueError("the clay has no surface (all clay is gone)")
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(verts.astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32)))
    return (
        scene.compute_distance(o3d.core.Tensor(np.asarray(points_m, np.float32))).numpy().astype(np.float64)
    )
