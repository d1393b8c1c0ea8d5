"""Intel RealSense cameras (pyrealsense2, the ``[realsense]`` extra) as a source of :class:`CameraFrame`.

``RealSenseSource(rig)`` opens every camera of the rig by its serial number, streams depth and
colour at the rig's resolution, and aligns depth to colour (``rs.align``), so each frame is the
same object the simulated cameras produce and ``pinchbot.perception.pipeline.fuse`` takes.
``capture(T_base_ee)`` attaches the robot's end-effector pose to the wrist camera's frame.

Without pyrealsense2 installed, constructing a source raises an ImportError naming the extra.
:func:`frame_from_arrays` (raw z16 depth + colour -> CameraFrame) is the conversion, usable alone.
"""

from __future__ import annotations

import numpy as np

from pinchbot.perception.frames import CameraFrame, Intrinsics
from pinchbot.perception.rig import CameraSpec, Rig

INSTALL_HINT = "pip install 'pinchbot[realsense]'"


def _import_rs():
    try:
        import pyrealsense2 as rs
    except ImportError:
        raise ImportError(
            f"RealSense cameras need pyrealsense2, the [realsense] extra: {INSTALL_HINT}"
        ) from None
    return rs


def frame_from_arrays(
    spec: CameraSpec,
    color: np.ndarray,
    depth_raw: np.ndarray,
    depth_scale_m: float,
    intrinsics: Intrinsics | None = None,
    T_base_ee=None,
    timestamp_s: float | None = None,
    bgr: bool = False,
) -> CameraFrame:
    """Arrays from a RealSense (or any RGB-D camera) -> :class:`CameraFrame`.

    color: (H, W, 3) uint8 (RGB, or BGR with ``bgr=True``); depth_raw: (H, W) uint16 aligned to
    colour, metres = raw * ``depth_scale_m``, 0 = missing; intrinsics: the colour stream's (default:
    the rig's). A wrist camera needs ``T_base_ee`` (4x4) at capture.
    """
    where = f"camera {spec.name!r}"
    depth_raw = np.asarray(depth_raw)
    if depth_raw.dtype != np.uint16:
        raise ValueError(f"{where}: raw depth must be uint16 (z16), got {depth_raw.dtype}")
    if not depth_scale_m > 0:
        raise ValueError(f"{where}: depth scale must be > 0 m per unit, got {depth_scale_m}")
    if spec.mount == "wrist" and T_base_ee is None:
        raise ValueError(f"{where}: a wrist camera frame needs T_base_ee (the end-effector pose at capture)")
    rgb = np.asarray(color)
    if bgr and rgb.ndim == 3:
        rgb = rgb[..., ::-1]
    depth = depth_raw.astype(np.float32) * np.float32(depth_scale_m)
    return CameraFrame(
        camera=spec.name,
        rgb=np.ascontiguousarray(rgb),
        depth_m=depth,
        intrinsics=intrinsics or Intrinsics.of(spec),
        T_base_ee=T_base_ee if spec.mount == "wrist" else None,
        timestamp_s=timestamp_s,
    )


class RealSenseSource:
    """The rig's RealSense cameras: ``capture(T_base_ee=None) -> list[CameraFrame]`` (rig order).

    Cameras are selected by the serial numbers in the rig file; one with no serial, or not
    connected, is an error naming it. ``fps`` applies to both streams; ``warmup_frames`` are dropped
    at start (auto-exposure settles). Use as a context manager or call ``close()``.
    """

    def __init__(self, rig: Rig, fps: int = 30, warmup_frames: int = 15, timeout_ms: int = 5000):
        rs = _import_rs()
        self.rig, self._rs, self.timeout_ms = rig, rs, int(timeout_ms)
        connected = {d.get_info(rs.camera_info.serial_number) for d in rs.context().query_devices()}
        self._pipes = []
        try:
            for spec in rig.cameras:
                if not spec.serial:
                    raise ValueError(f"camera {spec.name!r}: the rig file gives no serial number")
                if spec.serial not in connected:
                    raise ValueError(
                        f"camera {spec.name!r}: no RealSense with serial {spec.serial} is connected "
                        f"(connected: {sorted(connected) or 'none'})"
                    )
                cfg = rs.config()
                cfg.enable_device(spec.serial)
                cfg.enable_stream(rs.stream.depth, spec.width, spec.height, rs.format.z16, fps)
                cfg.enable_stream(rs.stream.color, spec.width, spec.height, rs.format.rgb8, fps)
                pipe = rs.pipeline()
                profile = pipe.start(cfg)
                scale = profile.get_device().first_depth_sensor().get_depth_scale()
                ci = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
                intr = Intrinsics(ci.width, ci.height, ci.fx, ci.fy, ci.ppx, ci.ppy)
                self._pipes.append((spec, pipe, rs.align(rs.stream.color), scale, intr))
            for _ in range(warmup_frames):
                for _, pipe, *_ in self._pipes:
                    pipe.wait_for_frames(self.timeout_ms)
        except BaseException:
            self.close()
            raise

    def capture(self, T_base_ee=None) -> list[CameraFrame]:
        """One frame per camera; ``T_base_ee`` (4x4, robot base frame) is the end-effector pose now."""
        frames = []
        for spec, pipe, align, scale, intr in self._pipes:
            fs = align.process(pipe.wait_for_frames(self.timeout_ms))
            depth, color = fs.get_depth_frame(), fs.get_color_frame()
            if not depth or not color:
                raise ValueError(f"camera {spec.name!r}: the RealSense returned no depth or colour frame")
            frames.append(
                frame_from_arrays(
                    spec,
                    np.asanyarray(color.get_data()),
                    np.asanyarray(depth.get_data()),
                    scale,
                    intr,
                    T_base_ee,
                    timestamp_s=fs.get_timestamp() / 1000.0,
                )
            )
        return frames

    def close(self) -> None:
        for _, pipe, *_ in self._pipes:
            try:
                pipe.stop()
            except RuntimeError:
                pass
        self._pipes = []

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
