"""The camera rig: which cameras look at the clay, from where, and how the clay is told apart.

A rig file (YAML, ``format: pinchbot-rig``) holds, per camera, its name, serial number (real
cameras), resolution and pinhole intrinsics (depth aligned to colour, so one set serves both) and
its pose: ``T_base_cam`` (4x4, camera-to-robot-base) for a fixed camera, or the hand-eye transform
``T_ee_cam`` (camera-to-end-effector) for the wrist camera, whose base-frame pose at capture is
``T_base_ee @ T_ee_cam``. Camera frames follow the OpenCV convention: x right, y down, z forward
(the optical axis), metres. The end-effector frame is the tool frame of ``pinchbot.frames``.

The rest of the file says how the clay is isolated and the clouds are fused (``pinchbot.perception.
pipeline``): the crop box [m, robot base frame], the HSV colour window, depth range, outlier
removal, ICP and the downsampling voxel. See docs/perception.md for the format.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from pinchbot.frames import OBSERVATION_POSE, STAGE_CENTER_XY_M, STAGE_TOP_Z_M
from pinchbot.utils.io import atomic_write_text

RIG_FORMAT = "pinchbot-rig"
RIG_VERSION = 1
DEFAULT_RIG_PATH = Path(__file__).resolve().parent.parent / "configs" / "rig-default.yaml"
MOUNTS = ("fixed", "wrist")

# D415-like colour stream at 640x480 (depth aligned to it): ~55 x 43 deg field of view.
D415_WIDTH, D415_HEIGHT, D415_F_PX = 640, 480, 615.0


@dataclass
class CameraSpec:
    """One camera of the rig.

    name: unique name (used in frames, recordings and messages).
    serial: the RealSense serial number ("" for simulated-only cameras).
    width, height: image size [px]; fx, fy, cx, cy: pinhole intrinsics [px] of the colour image
        (depth is aligned to it).
    mount: "fixed" (pose ``T_base_cam``) or "wrist" (pose ``T_ee_cam``, through the end-effector).
    T_base_cam / T_ee_cam: 4x4 rigid transforms, camera frame (OpenCV: x right, y down, z forward)
        to the robot base / end-effector frame [m].
    """

    name: str
    serial: str = ""
    width: int = D415_WIDTH
    height: int = D415_HEIGHT
    fx: float = D415_F_PX
    fy: float = D415_F_PX
    cx: float = (D415_WIDTH - 1) / 2
    cy: float = (D415_HEIGHT - 1) / 2
    mount: str = "fixed"
    T_base_cam: np.ndarray | None = None
    T_ee_cam: np.ndarray | None = None

    def __post_init__(self):
        where = f"camera {self.name!r}"
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"camera name must be a non-empty string, got {self.name!r}")
        if self.mount not in MOUNTS:
            raise ValueError(f"{where}: mount must be 'fixed' or 'wrist', got {self.mount!r}")
        if self.width < 1 or self.height < 1:
            raise ValueError(f"{where}: width and height must be >= 1 px, got {self.width}x{self.height}")
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"{where}: fx and fy must be > 0 px, got {self.fx}, {self.fy}")
        key = "T_base_cam" if self.mount == "fixed" else "T_ee_cam"
        pose = getattr(self, key)
        if pose is None:
            raise ValueError(f"{where}: a {self.mount} camera needs {key} (4x4)")
        setattr(self, key, check_rigid(pose, f"{where}: {key}"))
        other = "T_ee_cam" if self.mount == "fixed" else "T_base_cam"
        if getattr(self, other) is not None:
            raise ValueError(f"{where}: a {self.mount} camera takes {key}, not {other}")

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsic matrix [px]."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass
class Rig:
    """Cameras and the fusion settings (lengths in m, angles in deg, robot base frame).

    crop_min_m / crop_max_m: the position box that holds the clay (above the stage top).
    hue_deg: (low, high) hue window of the clay [deg]; low > high wraps through 0 (red).
    sat_min / val_min: minimum HSV saturation and value (0-1) of a clay pixel (dark pixels have no
        reliable hue: a little noise on a near-black finger gives any hue at high saturation).
    depth_range_m: depths outside (near, far) are ignored [m].
    outlier_neighbors / outlier_std: statistical outlier removal (Open3D): a point whose mean
        distance to its ``outlier_neighbors`` nearest points exceeds the mean by ``outlier_std`` std
        is dropped.
    icp_max_corr_m: the coarse-to-fine ICP correspondence distances [m].
    icp_max_correction_m / icp_max_correction_deg: a wrist correction larger than this is refused
        (warning) and the wrist cloud is kept where the end-effector pose put it.
    voxel_m: the voxel of the uniform downsampling (one measured point per occupied voxel).
    """

    cameras: list[CameraSpec]
    crop_min_m: tuple[float, float, float] = (
        STAGE_CENTER_XY_M[0] - 0.085,
        STAGE_CENTER_XY_M[1] - 0.085,
        STAGE_TOP_Z_M + 0.002,
    )
    crop_max_m: tuple[float, float, float] = (
        STAGE_CENTER_XY_M[0] + 0.085,
        STAGE_CENTER_XY_M[1] + 0.085,
        STAGE_TOP_Z_M + 0.14,
    )
    hue_deg: tuple[float, float] = (0.0, 45.0)
    sat_min: float = 0.30
    val_min: float = 0.18
    depth_range_m: tuple[float, float] = (0.15, 1.5)
    outlier_neighbors: int = 16
    outlier_std: float = 2.5
    icp_max_corr_m: tuple[float, ...] = (0.03, 0.01, 0.004)
    icp_max_correction_m: float = 0.03
    icp_max_correction_deg: float = 10.0
    voxel_m: float = 0.002

    def __post_init__(self):
        if not self.cameras:
            raise ValueError("rig: needs at least one camera")
        names = [c.name for c in self.cameras]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"rig: camera names must be unique, repeated: {dup}")
        if sum(c.mount == "wrist" for c in self.cameras) > 1:
            raise ValueError("rig: at most one wrist camera")
        self.crop_min_m = _vec(self.crop_min_m, 3, "crop_min_m")
        self.crop_max_m = _vec(self.crop_max_m, 3, "crop_max_m")
        if not all(lo < hi for lo, hi in zip(self.crop_min_m, self.crop_max_m)):
            raise ValueError(f"rig: crop_min_m {self.crop_min_m} must be below crop_max_m {self.crop_max_m}")
        self.hue_deg = _vec(self.hue_deg, 2, "hue_deg")
        self.depth_range_m = _vec(self.depth_range_m, 2, "depth_range_m")
        if not 0 <= self.depth_range_m[0] < self.depth_range_m[1]:
            raise ValueError(f"rig: depth_range_m must be 0 <= near < far, got {self.depth_range_m}")
        if not (0 <= self.sat_min <= 1 and 0 <= self.val_min <= 1):
            raise ValueError("rig: sat_min and val_min must be in [0, 1]")
        self.icp_max_corr_m = tuple(float(v) for v in self.icp_max_corr_m)
        if not self.icp_max_corr_m or min(self.icp_max_corr_m) <= 0:
            raise ValueError("rig: icp_max_corr_m must be a list of distances > 0 m")
        if self.outlier_neighbors < 1 or self.outlier_std <= 0 or self.voxel_m <= 0:
            raise ValueError("rig: outlier_neighbors >= 1, outlier_std > 0 and voxel_m > 0 are required")

    def camera(self, name: str) -> CameraSpec:
        for c in self.cameras:
            if c.name == name:
                return c
        raise ValueError(f"camera {name!r} is not in the rig (cameras: {[c.name for c in self.cameras]})")

    @property
    def fixed(self) -> list[CameraSpec]:
        return [c for c in self.cameras if c.mount == "fixed"]

    @property
    def wrist(self) -> CameraSpec | None:
        return next((c for c in self.cameras if c.mount == "wrist"), None)


def check_rigid(T, what: str) -> np.ndarray:
    """``T`` as a float64 4x4 rigid transform, or a ValueError naming ``what``."""
    try:
        arr = np.asarray(T, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a 4x4 matrix of numbers") from None
    if arr.shape != (4, 4) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be a finite 4x4 matrix, got shape {arr.shape}")
    R = arr[:3, :3]
    if (
        not np.allclose(R @ R.T, np.eye(3), atol=1e-4)
        or np.linalg.det(R) < 0
        or not np.allclose(arr[3], [0, 0, 0, 1], atol=1e-9)
    ):
        raise ValueError(
            f"{what} is not a rigid transform (rotation not orthonormal or last row not 0 0 0 1)"
        )
    return arr


def _vec(v, n: int, name: str) -> tuple:
    try:
        out = tuple(float(x) for x in v)
    except (TypeError, ValueError):
        raise ValueError(f"rig: {name} must be a list of {n} numbers, got {v!r}") from None
    if len(out) != n:
        raise ValueError(f"rig: {name} must be a list of {n} numbers, got {v!r}")
    return out


# ------------------------------------------------------------------------------------------- file
_SETTINGS = [f.name for f in dataclasses.fields(Rig) if f.name != "cameras"]
_CAMERA_KEYS = [f.name for f in dataclasses.fields(CameraSpec)]


def rig_to_dict(rig: Rig) -> dict:
    cams = []
    for c in rig.cameras:
        d = {k: getattr(c, k) for k in _CAMERA_KEYS if getattr(c, k) is not None}
        for key in ("T_base_cam", "T_ee_cam"):
            if key in d:
                d[key] = [[round(float(v), 9) for v in row] for row in d[key]]
        d["width"], d["height"] = int(c.width), int(c.height)
        for k in ("fx", "fy", "cx", "cy"):
            d[k] = float(d[k])
        cams.append(d)
    out = {"format": RIG_FORMAT, "version": RIG_VERSION, "cameras": cams}
    for k in _SETTINGS:
        v = getattr(rig, k)
        out[k] = [round(float(x), 9) for x in v] if isinstance(v, tuple) else v
    return out


def rig_from_dict(data, source: str = "rig") -> Rig:
    """Build a :class:`Rig` from a parsed rig file; every error names the file and the camera."""
    if not isinstance(data, dict):
        raise ValueError(f"{source}: a rig file must hold a mapping at the top level")
    if data.get("format", RIG_FORMAT) != RIG_FORMAT:
        raise ValueError(f"{source}: not a rig file (format {data.get('format')!r}, expected {RIG_FORMAT!r})")
    unknown = sorted(set(data) - set(_SETTINGS) - {"format", "version", "cameras"})
    if unknown:
        raise ValueError(f"{source}: unknown key(s) {unknown}; known: {['cameras', *_SETTINGS]}")
    cams_raw = data.get("cameras")
    if not isinstance(cams_raw, list) or not cams_raw:
        raise ValueError(f"{source}: 'cameras' must be a non-empty list of cameras")
    cameras = []
    for i, c in enumerate(cams_raw):
        label = f"{source}: camera {i}" + (
            f" ({c.get('name')!r})" if isinstance(c, dict) and "name" in c else ""
        )
        if not isinstance(c, dict):
            raise ValueError(f"{label}: must be a mapping of keys, got {c!r}")
        bad = sorted(set(c) - set(_CAMERA_KEYS))
        if bad:
            raise ValueError(f"{label}: unknown key(s) {bad}; known: {_CAMERA_KEYS}")
        required = ["name", "fx", "fy", "cx", "cy", "width", "height"]
        missing = [k for k in required if k not in c]
        if missing:
            raise ValueError(f"{label}: missing key(s) {missing}")
        try:
            kw = dict(c)
            kw["serial"] = str(kw.get("serial", ""))
            for k in ("width", "height"):
                if float(kw[k]) != int(kw[k]):
                    raise ValueError(f"{k} must be a whole number of pixels, got {kw[k]!r}")
                kw[k] = int(kw[k])
            for k in ("fx", "fy", "cx", "cy"):
                kw[k] = float(kw[k])
            cameras.append(CameraSpec(**kw))
        except (TypeError, ValueError) as e:
            raise ValueError(f"{label}: {e}") from None
    kwargs = {k: data[k] for k in _SETTINGS if k in data}
    try:
        return Rig(cameras=cameras, **kwargs)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{source}: {e}") from None


def load_rig(path) -> Rig:
    """Read a rig file (YAML) -> :class:`Rig`; a FileNotFoundError or a ValueError naming what is wrong."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such rig file")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise ValueError(f"{path}: not valid YAML ({str(e).splitlines()[0]})") from None
    return rig_from_dict(data, str(path))


def save_rig(rig: Rig, path) -> Path:
    """Write ``rig`` to ``path`` (YAML) atomically."""

    header = (
        "# PinchBot camera rig (see docs/perception.md): poses are 4x4 camera-to-base / camera-to-EE [m]\n"
    )
    text = yaml.dump(rig_to_dict(rig), Dumper=_RigDumper, sort_keys=False, width=120)
    atomic_write_text(path, header + text)
    return Path(path)


class _RigDumper(yaml.SafeDumper):
    """Writes flat lists of numbers (matrix rows, boxes) on one line."""


def _represent_list(dumper, data):
    flow = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)


_RigDumper.add_representer(list, _represent_list)


def rig_sha256(rig: Rig) -> str:
    """SHA-256 of a rig's content (every camera and setting as written to a file; not its path or
    comments): what evaluations and robot runs are keyed on, so an edited rig is never mixed in."""
    import hashlib
    import json

    text = json.dumps(rig_to_dict(rig), sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def default_rig() -> Rig:
    """The packaged default rig (``pinchbot/configs/rig-default.yaml``): four D415-like side
    cameras around the stage and a wrist camera looking down into the bowl from the observation pose."""
    return load_rig(DEFAULT_RIG_PATH)


# ------------------------------------------------------------------------------ default geometry
def look_at(eye_m, target_m, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera-to-base 4x4 of a camera at ``eye_m`` looking at ``target_m`` (OpenCV axes, image up ~ up)."""
    eye, target = np.asarray(eye_m, float), np.asarray(target_m, float)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: the viewing direction is parallel to 'up'")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = eye
    return T


def make_default_rig(
    distance_m: float = 0.42, elevation_deg: float = 25.0, target_height_m: float = 0.03
) -> Rig:
    """Compute the default rig's geometry (``rig-default.yaml`` is this, written by :func:`save_rig`).

    Four fixed cameras at azimuths 45, 135, 225, 315 deg around the stage centre, ``distance_m``
    away horizontally and ``elevation_deg`` above a point ``target_height_m`` over the stage; a wrist
    camera 7 cm in front of the TCP (tool x) and 9 cm above it, looking at the stage centre from the
    observation pose.
    """
    target = np.array([*STAGE_CENTER_XY_M, STAGE_TOP_Z_M + target_height_m])
    cams = []
    for i, az in enumerate((45.0, 135.0, 225.0, 315.0)):
        a, e = np.deg2rad(az), np.deg2rad(elevation_deg)
        eye = target + distance_m * np.array([np.cos(a) * np.cos(e), np.sin(a) * np.cos(e), np.sin(e)])
        cams.append(CameraSpec(name=f"fixed_{i}", serial="", mount="fixed", T_base_cam=look_at(eye, target)))
    # Wrist: look at the stage centre from the observation pose, expressed in the tool frame.
    eye_ee = np.array([0.07, 0.0, -0.09])
    T_base_ee = OBSERVATION_POSE
    eye = T_base_ee[:3, :3] @ eye_ee + T_base_ee[:3, 3]
    T_base_cam = look_at(eye, [*STAGE_CENTER_XY_M, STAGE_TOP_Z_M + 0.01], up=(1.0, 0.0, 0.0))
    cams.append(CameraSpec(name="wrist", mount="wrist", T_ee_cam=np.linalg.inv(T_base_ee) @ T_base_cam))
    return Rig(cameras=cams)
