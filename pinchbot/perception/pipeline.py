"""The one fusion pipeline, for simulated and real frames alike (paper Sec. III-C).

For every camera: :func:`deproject` the valid depth pixels into the camera frame,
:func:`to_base_frame` with the camera's pose (a wrist camera through the end-effector pose at
capture), keep the points in the clay's position box (:func:`crop_box`) and colour window
(:func:`crop_hsv`), and drop isolated points (:func:`remove_outliers`). Then the wrist cloud is
aligned to the fixed cameras' cloud with ICP (:func:`icp_align_wrist`, absorbing proprioceptive and
hand-eye error), the clouds are merged, and :func:`downsample_exact` picks exactly ``n_points``.

Downsampling: one measured point per occupied ``voxel_m`` voxel (a seeded random pick within the
voxel), then a seeded uniform choice of ``n_points`` of those. The voxel step removes the density
differences between cameras (near cameras and overlaps see more pixels per cm^2), so the result is
close to the area-uniform samples of the true surface the oracle observation gives (farthest-point
sampling would give evenly spaced points instead, a distribution the policies were never trained
on, and costs ~10x more); the kept points are measured points, so each one traces back to a pixel.

Every stage is a function of arrays one can call and test alone; :func:`fuse_detailed` runs them
and keeps what each stage did (per-camera clouds, the ICP correction, timings, warnings).
"""

from __future__ import annotations

import contextlib
import sys
import time
import warnings
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from pinchbot.frames import N_POINTS
from pinchbot.perception.frames import CameraFrame
from pinchbot.perception.icp import IcpResult, estimate_normals, icp_align_wrist, rotation_angle_deg
from pinchbot.perception.rig import CameraSpec, Rig

__all__ = [  # the stages, each callable alone, and the whole pipeline
    "camera_pose", "deproject", "to_base_frame", "crop_box", "crop_hsv", "remove_outliers",
    "estimate_normals", "icp_align_wrist", "voxel_thin", "downsample_exact",
    "camera_cloud", "fuse_detailed", "fuse", "Fusion", "CameraCloud", "IcpResult",
    "PerceptionWarning", "rotation_angle_deg",
]  # fmt: skip

MIN_ICP_POINTS = 50


class PerceptionWarning(UserWarning):
    """A camera contributed nothing or a stage was skipped; the message names the camera."""


# ------------------------------------------------------------------------------------ stages
def camera_pose(frame: CameraFrame, spec: CameraSpec) -> np.ndarray:
    """4x4 camera-to-base pose of ``frame``: ``T_base_cam``, or ``T_base_ee @ T_ee_cam`` (wrist)."""
    if spec.mount == "fixed":
        return spec.T_base_cam
    if frame.T_base_ee is None:
        raise ValueError(
            f"camera {spec.name!r}: a wrist frame needs T_base_ee (the end-effector pose at capture)"
        )
    return frame.T_base_ee @ spec.T_ee_cam


def deproject(
    frame: CameraFrame, depth_range_m=(0.0, np.inf), pixels=None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Valid depth pixels -> (points (N, 3) [m] camera frame, rgb (N, 3) uint8, flat pixel index (N,)).

    A pixel is valid when its depth is finite and inside ``depth_range_m`` (0 and NaN are missing).
    pixels: optional (H, W) bool mask; only those pixels are considered.
    """
    d = frame.depth_m
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(d) & (d > max(depth_range_m[0], 0.0)) & (d < depth_range_m[1])
    if pixels is not None:
        valid &= pixels
    vv, uu = np.nonzero(valid)
    z = d[vv, uu].astype(np.float64)
    k = frame.intrinsics
    pts = np.stack([(uu - k.cx) * (z / k.fx), (vv - k.cy) * (z / k.fy), z], axis=1)
    return pts, frame.rgb[vv, uu], vv * frame.width + uu


def box_roi(T_base_cam: np.ndarray, intrinsics, box_min_m, box_max_m, margin_px: int = 2):
    """Pixel rectangle (v0, v1, u0, u1) that holds the image of the box [m, base frame], or None
    (the whole image) when the box reaches behind the camera. A conservative speed-up: no pixel
    outside it can deproject into the box."""
    lo, hi = np.asarray(box_min_m, float), np.asarray(box_max_m, float)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    inv = np.linalg.inv(T_base_cam)
    pc = corners @ inv[:3, :3].T + inv[:3, 3]
    if np.any(pc[:, 2] <= 1e-3):
        return None
    k = intrinsics
    u = k.fx * pc[:, 0] / pc[:, 2] + k.cx
    v = k.fy * pc[:, 1] / pc[:, 2] + k.cy
    u0, u1 = np.clip([np.floor(u.min()) - margin_px, np.ceil(u.max()) + margin_px + 1], 0, k.width).astype(
        int
    )
    v0, v1 = np.clip([np.floor(v.min()) - margin_px, np.ceil(v.max()) + margin_px + 1], 0, k.height).astype(
        int
    )
    return int(v0), int(v1), int(u0), int(u1)


def to_base_frame(points_m: np.ndarray, T_base_cam: np.ndarray) -> np.ndarray:
    """Points (N, 3) [m] in the camera frame -> (N, 3) in the robot base frame."""
    R, t = T_base_cam[:3, :3], T_base_cam[:3, 3]
    x, y, z = points_m[:, 0], points_m[:, 1], points_m[:, 2]
    # Written out: a (N, 3) @ (3, 3) product goes through BLAS threads, slower here than this.
    return np.stack([R[i, 0] * x + R[i, 1] * y + R[i, 2] * z + t[i] for i in range(3)], axis=1)


def crop_box(points_m: np.ndarray, box_min_m, box_max_m) -> np.ndarray:
    """(N,) bool: points inside the axis-aligned box [m] (robot base frame)."""
    return np.all((points_m >= np.asarray(box_min_m)) & (points_m <= np.asarray(box_max_m)), axis=1)


def rgb_to_hsv(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """uint8 colours (N, 3) -> (hue [deg, 0-360), saturation [0-1], value [0-1])."""
    c = rgb.astype(np.float32) / 255.0
    mx, mn = c.max(axis=1), c.min(axis=1)
    delta = mx - mn
    safe = np.where(delta > 0, delta, 1.0)
    r, g, b = c[:, 0], c[:, 1], c[:, 2]
    h = np.where(mx == r, (g - b) / safe % 6.0, np.where(mx == g, (b - r) / safe + 2.0, (r - g) / safe + 4.0))
    h = np.where(delta > 0, h * 60.0, 0.0)
    s = np.where(mx > 0, delta / np.where(mx > 0, mx, 1.0), 0.0)
    return h, s, mx


def crop_hsv(rgb: np.ndarray, hue_deg, sat_min: float, val_min: float) -> np.ndarray:
    """(N,) bool: colours (N, 3) uint8 inside the clay's HSV window (hue low > high wraps through 0).

    Looked up in a table of all 2^24 colours (16 MB, built once per window), so a whole image costs
    one gather instead of the HSV arithmetic per pixel."""
    table = _hsv_table(tuple(float(h) for h in hue_deg), float(sat_min), float(val_min))
    c = np.asarray(rgb, dtype=np.uint8).reshape(-1, 3).astype(np.int32)
    return table[(c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]]


def in_hsv_window(rgb: np.ndarray, hue_deg, sat_min: float, val_min: float) -> np.ndarray:
    """The HSV test itself, computed per colour: (N,) bool for colours (N, 3) uint8."""
    h, s, v = rgb_to_hsv(rgb)
    lo, hi = hue_deg
    in_hue = (h >= lo) & (h <= hi) if lo <= hi else (h >= lo) | (h <= hi)
    return in_hue & (s >= sat_min) & (v >= val_min)


@lru_cache(maxsize=4)
def _hsv_table(hue_deg: tuple, sat_min: float, val_min: float) -> np.ndarray:
    gb = np.stack(np.meshgrid(np.arange(256), np.arange(256), indexing="ij"), -1).reshape(-1, 2)
    table = np.empty(1 << 24, dtype=bool)
    rgb = np.empty((len(gb), 3), dtype=np.uint8)
    rgb[:, 1:] = gb
    for r in range(256):
        rgb[:, 0] = r
        table[r << 16 : (r + 1) << 16] = in_hsv_window(rgb, hue_deg, sat_min, val_min)
    return table


def remove_outliers(points_m: np.ndarray, n_neighbors: int = 16, std_ratio: float = 2.5) -> np.ndarray:
    """(N,) bool: statistical outlier removal (Open3D); False where a point's mean distance to its
    ``n_neighbors`` nearest neighbours is more than ``std_ratio`` std above the cloud's mean."""
    import open3d as o3d

    keep = np.zeros(len(points_m), dtype=bool)
    if len(points_m) <= n_neighbors:
        keep[:] = True
        return keep
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points_m, dtype=np.float64)))
    _, idx = pcd.remove_statistical_outlier(nb_neighbors=n_neighbors, std_ratio=std_ratio)
    keep[np.asarray(idx, dtype=np.int64)] = True
    return keep


def voxel_thin(points_m: np.ndarray, voxel_m: float, rng: np.random.Generator) -> np.ndarray:
    """Indices into ``points_m`` (N, 3): one point per occupied ``voxel_m`` voxel, picked at random."""
    if len(points_m) == 0:
        return np.zeros(0, dtype=np.int64)
    order = rng.permutation(len(points_m))
    keys = np.floor(points_m[order] / voxel_m).astype(np.int64)
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
    _, first = np.unique(flat, return_index=True)
    return order[first]


def downsample_exact(points_m: np.ndarray, n_points: int = N_POINTS, voxel_m: float = 0.002, seed: int = 0):
    """Indices (n_points,) into ``points_m`` (N, 3): a uniform downsampling to exactly ``n_points``.

    One point per occupied voxel (seeded random pick), then ``n_points`` of those uniformly at random
    (seeded). With too few occupied voxels the voxel is halved once, then raw points are drawn; with
    fewer than ``n_points`` points in all, points repeat (drawn with replacement).
    """
    n = len(points_m)
    if n == 0:
        raise ValueError("downsample_exact: the cloud is empty")
    if n_points < 1:
        raise ValueError(f"n_points must be >= 1, got {n_points}")
    rng = np.random.default_rng(seed)
    for voxel in (voxel_m, voxel_m / 2):
        reps = voxel_thin(points_m, voxel, rng)
        if len(reps) >= n_points:
            return reps[rng.choice(len(reps), n_points, replace=False)]
    return rng.choice(n, n_points, replace=n < n_points)


# ----------------------------------------------------------------------------------- fusion
@dataclass
class CameraCloud:
    """One camera's clay points after cropping and outlier removal (base frame, after ICP for the wrist).

    points_m (N, 3) float64 [m]; pixel (N,) flat pixel index into the frame; eye_m (3,) the camera's
    position [m] (before ICP); counts: points left
    after each stage ("valid" depth pixels, "hsv", "box", "voxel", "outliers").
    """

    camera: str
    points_m: np.ndarray
    pixel: np.ndarray
    eye_m: np.ndarray
    counts: dict = field(default_factory=dict)


@dataclass
class Fusion:
    """What :func:`fuse_detailed` did.

    cloud: (n_points, 3) float32 [m] base frame; source_camera (n_points,) index into ``cameras``,
    source_pixel (n_points,) flat pixel index in that camera's frame; clouds: per-camera
    :class:`CameraCloud`; icp: the wrist correction (None if not run); timings_s: seconds per stage;
    warnings: the messages raised as :class:`PerceptionWarning`.
    """

    cloud: np.ndarray
    cameras: list[str]
    source_camera: np.ndarray
    source_pixel: np.ndarray
    clouds: dict
    icp: IcpResult | None
    timings_s: dict
    warnings: list


def camera_cloud(
    frame: CameraFrame, spec: CameraSpec, rig: Rig, timings: dict | None = None, seed: int = 0
) -> CameraCloud:
    """Deproject, transform, crop (box, colour), thin to one point per ``rig.voxel_m`` voxel (seeded)
    and remove outliers in one frame -> :class:`CameraCloud`. Thinning first keeps the outlier
    removal and ICP cheap and evens out the pixel density before the cameras are merged."""
    timings = {} if timings is None else timings
    t0 = time.perf_counter()
    if (frame.width, frame.height) != (spec.width, spec.height):
        raise ValueError(
            f"camera {spec.name!r}: frame is {frame.width}x{frame.height}, "
            f"the rig says {spec.width}x{spec.height}"
        )
    T = camera_pose(frame, spec)
    # The colour window is tested on the pixels whose rays can reach the crop box, before
    # deprojecting: far fewer points to transform than every valid pixel.
    v0, v1, u0, u1 = box_roi(T, frame.intrinsics, rig.crop_min_m, rig.crop_max_m) or (
        0,
        frame.height,
        0,
        frame.width,
    )
    pixels = np.zeros((frame.height, frame.width), dtype=bool)
    sub = frame.rgb[v0:v1, u0:u1].reshape(-1, 3)
    pixels[v0:v1, u0:u1] = crop_hsv(sub, rig.hue_deg, rig.sat_min, rig.val_min).reshape(v1 - v0, u1 - u0)
    near, far = rig.depth_range_m
    with np.errstate(invalid="ignore"):
        n_valid = int(np.count_nonzero((frame.depth_m > max(near, 0.0)) & (frame.depth_m < far)))
    counts = {"valid": n_valid, "hsv": int(pixels.sum())}
    t1 = time.perf_counter()
    pts, _, pix = deproject(frame, rig.depth_range_m, pixels)
    pts = to_base_frame(pts, T)
    tb = time.perf_counter()
    keep = crop_box(pts, rig.crop_min_m, rig.crop_max_m)
    pts, pix = pts[keep], pix[keep]
    counts["box"] = len(pts)
    t2 = time.perf_counter()
    keep = voxel_thin(pts, rig.voxel_m, np.random.default_rng(seed))
    pts, pix = pts[keep], pix[keep]
    counts["voxel"] = len(pts)
    keep = remove_outliers(pts, rig.outlier_neighbors, rig.outlier_std)
    pts, pix = pts[keep], pix[keep]
    counts["outliers"] = len(pts)
    t3 = time.perf_counter()
    for name, dt in (("crop", t1 - t0 + t2 - tb), ("deproject", tb - t1), ("outliers", t3 - t2)):
        timings[name] = timings.get(name, 0.0) + dt
    return CameraCloud(spec.name, pts, pix, T[:3, 3].copy(), counts)


def _icp_input(clouds: list[CameraCloud], voxel_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Voxel-downsampled points and camera-facing normals of some camera clouds, concatenated."""
    import open3d as o3d

    pts, nrm = [], []
    for cc in clouds:
        if len(cc.points_m) == 0:
            continue
        p = np.asarray(
            o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cc.points_m)).voxel_down_sample(voxel_m).points
        )
        pts.append(p)
        nrm.append(estimate_normals(p, cc.eye_m, radius_m=4 * voxel_m))
    return np.concatenate(pts), np.concatenate(nrm)


def fuse_detailed(frames: list[CameraFrame], rig: Rig, n_points: int = N_POINTS, seed: int = 0) -> Fusion:
    """Run the whole pipeline on one observation's frames -> :class:`Fusion` (see the module docstring).

    Errors (ValueError) name the camera: a frame of a camera the rig lacks, a wrong image size, a
    wrist frame without ``T_base_ee``, or no clay in any camera. A camera that sees no clay or has
    no valid depth only warns (:class:`PerceptionWarning`).
    """
    if not frames:
        raise ValueError("fuse: no camera frames given")
    timings: dict = {}
    messages: list[str] = []

    def warn(msg: str) -> None:
        messages.append(msg)
        warnings.warn(msg, PerceptionWarning, stacklevel=3)

    seen = set()
    clouds: dict[str, CameraCloud] = {}
    for frame in frames:
        if not isinstance(frame, CameraFrame):
            raise ValueError(f"fuse: expected CameraFrame objects, got {type(frame).__name__}")
        spec = rig.camera(frame.camera)
        if frame.camera in seen:
            raise ValueError(f"camera {frame.camera!r}: more than one frame in one observation")
        seen.add(frame.camera)
        cc = camera_cloud(frame, spec, rig, timings, seed=[seed, rig.cameras.index(spec)])
        if cc.counts["valid"] == 0:
            warn(
                f"camera {spec.name!r}: no valid depth (every pixel is 0, NaN or outside the depth "
                "range); it adds nothing"
            )
        elif len(cc.points_m) == 0:
            warn(
                f"camera {spec.name!r}: sees no clay (no pixel in the crop box and colour window); "
                "it adds nothing"
            )
        clouds[spec.name] = cc

    t0 = time.perf_counter()
    icp = None
    wrist = rig.wrist
    if wrist is not None and wrist.name in clouds and len(clouds[wrist.name].points_m):
        fixed = [clouds[c.name] for c in rig.fixed if c.name in clouds]
        w = clouds[wrist.name]
        if sum(len(f.points_m) for f in fixed) < MIN_ICP_POINTS or len(w.points_m) < MIN_ICP_POINTS:
            warn(
                f"camera {wrist.name!r}: too few clay points for ICP; the wrist cloud stays at its "
                "end-effector pose"
            )
        else:
            wp, wn = _icp_input([w], 1.5 * rig.voxel_m)
            fp, fn = _icp_input(fixed, 1.5 * rig.voxel_m)
            icp = icp_align_wrist(wp, fp, wn, fn, rig.icp_max_corr_m)
            if icp.shift_m > rig.icp_max_correction_m or icp.angle_deg > rig.icp_max_correction_deg:
                warn(
                    f"camera {wrist.name!r}: ICP correction of {icp.shift_m * 1000:.1f} mm / "
                    f"{icp.angle_deg:.1f} deg "
                    "exceeds the rig's limit; not applied"
                )
                icp = None
            else:
                w.points_m = to_base_frame(w.points_m, icp.T)
    timings["icp"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    names = [n for n in clouds if len(clouds[n].points_m)]
    if not names:
        raise ValueError(f"no camera saw any clay (cameras: {sorted(clouds)}); is the clay in the crop box?")
    merged = np.concatenate([clouds[n].points_m for n in names])
    cam_idx = np.concatenate([np.full(len(clouds[n].points_m), i) for i, n in enumerate(names)])
    pix = np.concatenate([clouds[n].pixel for n in names])
    if len(merged) < n_points:
        warn(f"only {len(merged)} clay points from all cameras; points repeat to make {n_points}")
    pick = downsample_exact(merged, n_points, rig.voxel_m, seed)
    timings["downsample"] = time.perf_counter() - t0
    return Fusion(
        cloud=merged[pick].astype(np.float32),
        cameras=names,
        source_camera=cam_idx[pick],
        source_pixel=pix[pick],
        clouds=clouds,
        icp=icp,
        timings_s=timings,
        warnings=messages,
    )


def fuse_printing_warnings(
    frames: list[CameraFrame], rig: Rig, n_points: int = N_POINTS, seed: int = 0
) -> Fusion:
    """:func:`fuse_detailed`, its warnings printed as one line each on stderr (command-line use)."""
    import sys

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fusion = fuse_detailed(frames, rig, n_points, seed)
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    return fusion


@contextlib.contextmanager
def perception_warnings_as_lines(prefix: str = "", stream=None):
    """Within the block, each distinct :class:`PerceptionWarning` becomes one line ``warning: PREFIX
    MESSAGE (N observations)`` on ``stream`` (default stderr) at its end, not a raw Python warning per
    observation (a camera evaluation fuses hundreds). Other warnings are shown as usual."""
    counts: dict[str, int] = {}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", PerceptionWarning)
        try:
            yield
        finally:
            for w in caught:
                if issubclass(w.category, PerceptionWarning):
                    counts[str(w.message)] = counts.get(str(w.message), 0) + 1
                else:
                    warnings.showwarning(w.message, w.category, w.filename, w.lineno)
    stream = stream or sys.stderr
    for msg, n in counts.items():
        print(f"warning: {prefix}{msg}" + (f" ({n} observations)" if n > 1 else ""), file=stream)


def fuse(frames: list[CameraFrame], rig: Rig, n_points: int = N_POINTS, seed: int = 0) -> np.ndarray:
    """Fused clay cloud (n_points, 3) float32 [m], robot base frame, from one observation's frames."""
    return fuse_detailed(frames, rig, n_points, seed).cloud
