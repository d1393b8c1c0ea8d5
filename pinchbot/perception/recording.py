"""Recorded RGB-D frames: a folder that real or simulated cameras write and ``pinchbot perceive`` replays.

Layout (``format: pinchbot-frames``, version 1)::

    FRAMES_DIR/
      frames.json                 index: depth unit and, per observation, per camera, the image
                                  files, the end-effector pose T_base_ee (4x4, wrist cameras) and
                                  the capture time
      rig.yaml                    the rig the frames were taken with (``perceive --rig`` overrides)
      000000/<camera>_rgb.png     8-bit RGB colour image
      000000/<camera>_depth.png   16-bit depth aligned to colour: metres = value * depth_unit_m
                                  (0.1 mm by default, so up to 6.5 m); 0 = missing
      000001/...

``frames.json`` is rewritten atomically after every observation, so an interrupted recording keeps
every observation it finished.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from pinchbot.perception.frames import CameraFrame, Intrinsics
from pinchbot.perception.rig import Rig, load_rig, save_rig
from pinchbot.utils.io import atomic_write_bytes, atomic_write_json, read_json

FRAMES_FORMAT = "pinchbot-frames"
FRAMES_VERSION = 1
DEPTH_UNIT_M = 1e-4
INDEX = "frames.json"
RIG_FILE = "rig.yaml"


def _png_bytes(array: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def _read_png(path: Path) -> np.ndarray:
    from PIL import Image

    if not path.exists():
        raise FileNotFoundError(f"{path}: image listed in {INDEX} is missing")
    try:
        with Image.open(path) as im:
            return np.asarray(im)
    except (OSError, ValueError, SyntaxError) as e:  # PIL: UnidentifiedImageError, truncated data, ...
        raise ValueError(f"{path}: not a readable PNG image ({e})") from None


def _inside(folder: Path, name) -> Path:
    """``folder / name`` for an image path from ``frames.json``; a path that leaves the folder is refused."""
    if not isinstance(name, str):
        raise TypeError(f"image path {name!r} is not a string")
    path = (folder / name).resolve()
    if not path.is_relative_to(folder.resolve()):
        raise ValueError(f"{folder / INDEX}: image path {name!r} leaves the recording folder; refused")
    return path


class FrameRecorder:
    """Write observations (lists of :class:`CameraFrame`) into a recorded-frames folder.

    ``FrameRecorder(path, rig, overwrite=False)``; ``.add(frames)`` appends one observation and
    returns its index. A folder that already holds a recording is refused unless ``overwrite``.
    """

    def __init__(self, path, rig: Rig, overwrite: bool = False, depth_unit_m: float = DEPTH_UNIT_M):
        self.path = Path(path)
        if (self.path / INDEX).exists() and not overwrite:
            raise ValueError(f"{self.path}: already holds a recording (pass overwrite to replace it)")
        self.path.mkdir(parents=True, exist_ok=True)
        save_rig(rig, self.path / RIG_FILE)
        self.depth_unit_m = float(depth_unit_m)
        self.observations: list[dict] = []
        self._write_index()

    def add(self, frames: list[CameraFrame]) -> int:
        k = len(self.observations)
        folder = self.path / f"{k:06d}"
        entry = {}
        for f in frames:
            depth = np.nan_to_num(f.depth_m, nan=0.0, posinf=0.0, neginf=0.0)
            raw = np.clip(np.rint(depth / self.depth_unit_m), 0, 65535).astype(np.uint16)
            raw[depth <= 0] = 0
            rgb_name, depth_name = f"{k:06d}/{f.camera}_rgb.png", f"{k:06d}/{f.camera}_depth.png"
            atomic_write_bytes(folder / f"{f.camera}_rgb.png", _png_bytes(f.rgb))
            atomic_write_bytes(folder / f"{f.camera}_depth.png", _png_bytes(raw))
            i = f.intrinsics
            entry[f.camera] = {
                "rgb": rgb_name,
                "depth": depth_name,
                "intrinsics": [i.fx, i.fy, i.cx, i.cy],
                "T_base_ee": None if f.T_base_ee is None else f.T_base_ee.tolist(),
                "timestamp_s": f.timestamp_s,
            }
        self.observations.append({"cameras": entry})
        self._write_index()
        return k

    def _write_index(self) -> None:
        atomic_write_json(
            self.path / INDEX,
            {
                "format": FRAMES_FORMAT,
                "version": FRAMES_VERSION,
                "depth_unit_m": self.depth_unit_m,
                "observations": self.observations,
            },
        )


class Recording:
    """A recorded-frames folder, read back: ``len(rec)`` observations, ``rec.frames(k)``, ``rec.rig``."""

    def __init__(self, path):
        self.path = Path(path)
        index = self.path / INDEX
        if not self.path.is_dir():
            raise FileNotFoundError(f"{self.path}: no such frames folder")
        if not index.exists():
            raise ValueError(
                f"{self.path}: not a recorded-frames folder (no {INDEX}; see docs/perception.md)"
            )
        data = read_json(index)
        if not isinstance(data, dict) or data.get("format") != FRAMES_FORMAT:
            raise ValueError(f"{index}: not a {FRAMES_FORMAT} index")
        if data.get("version", FRAMES_VERSION) != FRAMES_VERSION:
            raise ValueError(
                f"{index}: version {data.get('version')!r} of the frames format; this PinchBot reads version "
                f"{FRAMES_VERSION}"
            )
        try:
            self.depth_unit_m = float(data.get("depth_unit_m", DEPTH_UNIT_M))
        except (TypeError, ValueError):
            self.depth_unit_m = float("nan")
        if not np.isfinite(self.depth_unit_m) or self.depth_unit_m <= 0:
            raise ValueError(
                f"{index}: depth_unit_m must be a positive number of metres per depth count, got "
                f"{data.get('depth_unit_m')!r}"
            )
        self.observations = data.get("observations") or []
        if not self.observations:
            raise ValueError(f"{self.path}: the recording holds no observations")

    @property
    def rig(self) -> Rig | None:
        """The rig saved with the recording (None if there is none)."""
        path = self.path / RIG_FILE
        return load_rig(path) if path.exists() else None

    def __len__(self) -> int:
        return len(self.observations)

    def frames(self, k: int) -> list[CameraFrame]:
        """Observation ``k`` as a list of :class:`CameraFrame`."""
        if not 0 <= k < len(self):
            raise ValueError(f"{self.path}: observation {k} out of range (the recording holds {len(self)})")
        out = []
        for name, e in self.observations[k]["cameras"].items():
            try:
                rgb = _read_png(_inside(self.path, e["rgb"]))
                raw = _read_png(_inside(self.path, e["depth"]))
                if rgb.ndim == 3 and rgb.shape[2] == 4:
                    rgb = rgb[..., :3]
                depth = raw.astype(np.float32) * np.float32(self.depth_unit_m)
                fx, fy, cx, cy = e["intrinsics"]
                intr = Intrinsics(rgb.shape[1], rgb.shape[0], fx, fy, cx, cy)
                T = None if e.get("T_base_ee") is None else np.asarray(e["T_base_ee"], dtype=np.float64)
                out.append(CameraFrame(name, np.ascontiguousarray(rgb), depth, intr, T, e.get("timestamp_s")))
            except (KeyError, TypeError) as err:
                raise ValueError(
                    f"{self.path}: observation {k}, camera {name!r}: malformed entry ({err})"
                ) from None
        return out
