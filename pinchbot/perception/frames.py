"""One RGB-D image of one camera: what real cameras, simulated cameras and recordings all produce.

The depth image is aligned to the colour image (same size, same intrinsics). Missing depth is 0
or NaN (a RealSense reports 0); negative or infinite values are treated as missing too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pinchbot.perception.rig import CameraSpec, check_rigid


@dataclass
class Intrinsics:
    """Pinhole intrinsics of an image [px]: size and focal lengths / principal point."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def of(cls, spec: CameraSpec) -> Intrinsics:
        return cls(spec.width, spec.height, spec.fx, spec.fy, spec.cx, spec.cy)

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsic matrix [px]."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass
class CameraFrame:
    """An RGB-D frame of camera ``camera``.

    rgb: (H, W, 3) uint8 colour image.
    depth_m: (H, W) float32 depth along the optical axis [m], aligned to ``rgb``; 0 or NaN = missing.
    intrinsics: :class:`Intrinsics`, a :class:`CameraSpec`, a 3x3 matrix K or (fx, fy, cx, cy) [px].
    T_base_ee: for a wrist camera, the 4x4 end-effector pose in the robot base frame at capture
        (what the robot reported); None for fixed cameras.
    timestamp_s: capture time [s] if known.
    """

    camera: str
    rgb: np.ndarray
    depth_m: np.ndarray
    intrinsics: Intrinsics
    T_base_ee: np.ndarray | None = None
    timestamp_s: float | None = None

    def __post_init__(self):
        where = f"camera {self.camera!r}"
        rgb = np.asarray(self.rgb)
        depth = np.asarray(self.depth_m)
        if rgb.size == 0 or depth.size == 0:
            raise ValueError(f"{where}: empty frame (rgb shape {rgb.shape}, depth shape {depth.shape})")
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"{where}: rgb must have shape (H, W, 3), got {rgb.shape}")
        if rgb.dtype != np.uint8:
            raise ValueError(f"{where}: rgb must be uint8, got {rgb.dtype}")
        if depth.shape != rgb.shape[:2]:
            raise ValueError(f"{where}: depth shape {depth.shape} does not match rgb {rgb.shape[:2]}")
        if not np.issubdtype(depth.dtype, np.floating):
            raise ValueError(
                f"{where}: depth_m must be float metres, got {depth.dtype} (scale raw units first)"
            )
        self.rgb, self.depth_m = rgb, depth.astype(np.float32, copy=False)
        self.intrinsics = _intrinsics(self.intrinsics, rgb.shape[1], rgb.shape[0], where)
        if self.T_base_ee is not None:
            self.T_base_ee = check_rigid(self.T_base_ee, f"{where}: T_base_ee")

    @property
    def name(self) -> str:
        return self.camera

    @property
    def height(self) -> int:
        return self.rgb.shape[0]

    @property
    def width(self) -> int:
        return self.rgb.shape[1]

    def valid_depth(self) -> np.ndarray:
        """(H, W) bool: pixels with a finite depth > 0."""
        d = self.depth_m
        return np.isfinite(d) & (d > 0)


def _intrinsics(value, width: int, height: int, where: str) -> Intrinsics:
    if isinstance(value, Intrinsics):
        intr = value
    elif isinstance(value, CameraSpec):
        intr = Intrinsics.of(value)
    else:
        arr = np.asarray(value, dtype=np.float64)
        if arr.shape == (3, 3):
            intr = Intrinsics(width, height, arr[0, 0], arr[1, 1], arr[0, 2], arr[1, 2])
        elif arr.shape == (4,):
            intr = Intrinsics(width, height, *arr.tolist())
        else:
            raise ValueError(f"{where}: intrinsics must be Intrinsics, a 3x3 K or (fx, fy, cx, cy)")
    if (intr.width, intr.height) != (width, height):
        raise ValueError(
            f"{where}: intrinsics are for {intr.width}x{intr.height}, the image is {width}x{height}"
        )
    if not (intr.fx > 0 and intr.fy > 0):
        raise ValueError(f"{where}: fx and fy must be > 0 px")
    return intr
