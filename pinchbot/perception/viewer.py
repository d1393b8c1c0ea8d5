"""Looking at perception: a Rerun recording (``.rrd``) of observations over time, and PNG renders.

Per observation (timeline ``observation``): each camera's pose and pinhole, its colour and depth
images, its clay cloud; the fused cloud; and the gripper's pinch pose (an arrow along the approach
axis and the closing axis). Open the file with ``rerun FILE.rrd`` (``pip install 'pinchbot[viz]'``).
Entity paths: ``world/cameras/<name>/image``, ``world/clouds/<name>``, ``world/fused``, ``world/pinch``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pinchbot.perception.frames import CameraFrame
from pinchbot.perception.pipeline import Fusion, camera_pose, fuse_printing_warnings
from pinchbot.perception.recording import FrameRecorder
from pinchbot.perception.rig import Rig
from pinchbot.utils.io import atomic_save_figure

INSTALL_HINT = "pip install 'pinchbot[viz]'"
CLAY_RGB = (196, 112, 72)


def _rerun():
    try:
        import rerun as rr
    except ImportError:
        raise ImportError(f"the viewer needs rerun-sdk, the [viz] extra: {INSTALL_HINT}") from None
    return rr


class RerunLog:
    """Write observations into a ``.rrd`` file: ``RerunLog(path, rig)``, ``.log(...)``, ``.close()``.

    The file is written next to ``path`` and renamed into place by ``close()`` (atomic)."""

    def __init__(self, path, rig: Rig, application_id: str = "pinchbot_perception"):
        rr = _rerun()
        self.rr, self.rig, self.path = rr, rig, Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.path.with_name(f".{self.path.name}.tmp")
        self.rec = rr.RecordingStream(application_id)
        self.rec.save(str(self._tmp))
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    def log(self, k: int, frames: list[CameraFrame], fusion: Fusion | None = None, pinch_pose=None) -> None:
        """Observation ``k``: its frames, the per-camera and fused clouds of ``fusion`` [m, base
        frame], and ``pinch_pose`` (4x4 tool pose of the next pinch, optional)."""
        rr, rec = self.rr, self.rec
        rec.set_time("observation", sequence=int(k))
        for f in frames:
            spec = self.rig.camera(f.camera)
            T = camera_pose(f, spec)
            if fusion is not None and spec.mount == "wrist" and fusion.icp is not None:
                T = fusion.icp.T @ T
            base = f"world/cameras/{f.camera}"
            rec.log(base, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
            rec.log(base, rr.Pinhole(image_from_camera=f.intrinsics.K, resolution=[f.width, f.height]))
            rec.log(f"{base}/image", rr.Image(f.rgb))
            depth = np.nan_to_num(f.depth_m, nan=0.0)
            rec.log(f"{base}/depth", rr.DepthImage(depth, meter=1.0))
        if fusion is not None:
            for name, cc in fusion.clouds.items():
                rec.log(f"world/clouds/{name}", rr.Points3D(cc.points_m, radii=0.0006))
            rec.log("world/fused", rr.Points3D(fusion.cloud, colors=CLAY_RGB, radii=0.0008))
        if pinch_pose is not None:
            T = np.asarray(pinch_pose, dtype=np.float64)
            origins = np.repeat(T[None, :3, 3] - 0.03 * T[None, :3, 2], 2, axis=0)
            vectors = np.stack([0.03 * T[:3, 2], 0.02 * T[:3, 1]])
            rec.log(
                "world/pinch",
                rr.Arrows3D(origins=origins, vectors=vectors, colors=[(40, 90, 220), (220, 60, 40)]),
            )

    def close(self) -> Path:
        import os

        self.rec.flush()
        self.rec.disconnect()
        os.replace(self._tmp, self.path)
        return self.path


def save_observation_png(frames: list[CameraFrame], fusion: Fusion | None, path, title: str = "") -> Path:
    """One PNG: the camera images in a row above the fused cloud (three views) -> ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(frames)
    fig = plt.figure(figsize=(3.0 * max(n, 3), 6.2))
    for i, f in enumerate(frames):
        ax = fig.add_subplot(2, max(n, 3), i + 1)
        ax.imshow(f.rgb)
        ax.set_title(f.camera, fontsize=9)
        ax.axis("off")
    if fusion is not None:
        c = fusion.cloud
        for j, (elev, azim, name) in enumerate(((25, -60, "oblique"), (89, -90, "top"), (0, -90, "side"))):
            ax = fig.add_subplot(2, 3, 4 + j, projection="3d")
            ax.scatter(c[:, 0], c[:, 1], c[:, 2], s=1, c=[np.array(CLAY_RGB) / 255.0])
            ax.view_init(elev=elev, azim=azim)
            ax.set_title(f"fused ({len(c)} points), {name}", fontsize=9)
            ax.set_box_aspect(np.ptp(c, axis=0) + 1e-6)
            ax.set_axis_off()
    if title:
        fig.suptitle(title)
    return atomic_save_figure(fig, path)


def view_observations(
    steps, rig: Rig, out, png_dir=None, frames_out=None, max_steps: int | None = None
) -> Path:
    """Fuse each ``(frames, pinch pose or None)`` of ``steps`` and log it into the Rerun file ``out``
    (see the module docstring); optionally one PNG per observation into ``png_dir`` and the frames as
    a recorded-frames folder ``frames_out``. Prints one line per observation; returns the file."""
    recorder = FrameRecorder(frames_out, rig) if frames_out else None
    log = RerunLog(out, rig)
    try:
        for k, (frames, pinch) in enumerate(steps):
            if max_steps is not None and k >= max_steps:
                break
            fusion = fuse_printing_warnings(frames, rig, seed=k)
            log.log(k, frames, fusion, pinch)
            if recorder is not None:
                recorder.add(frames)
            if png_dir:
                save_observation_png(
                    frames, fusion, Path(png_dir) / f"observation_{k:03d}.png", f"observation {k}"
                )
            per_camera = np.mean([len(c.points_m) for c in fusion.clouds.values()])
            print(f"observation {k}: {len(fusion.cloud)} points, {per_camera:.0f} per camera")
    finally:
        path = log.close()
    return path
