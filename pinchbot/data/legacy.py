"""Import (and export, for tests) of the public PinchBot dataset layout.

Layout: ``SRC/TrajectoryK/unnormalized_pointcloudJ.npy`` ((N, 3) [m], robot base frame, J = 0..T) and
``SRC/TrajectoryK/action7d_unnormalizedJ.npy`` ((7,) ``[x, y, z, Rx, Ry, Rz, d]`` in m / deg,
J = 0..T-1); the goal of a trajectory is its last cloud.

Angle conventions are applied exactly as the reference's loader does (its ``_fix_real_action``,
run once on every raw action file before normalising): first the Rz sequence
(``frames.reference_rz_window``), then ONE Rx step (``frames.reference_rx_step``: Rx < -45 -> +360,
else Rx > 45 -> -360). The step is applied once, to the raw files only: it is not idempotent (a raw
Rx of -310.7 deg becomes 49.3 deg, the top of the real range quoted in docs/conventions.md [action],
and applying the step again would send it back), so stored episodes already hold the converted values.

Optional ``TrajectoryK/pinchbot_meta.json`` (written by ``export_legacy``, not part of the public
layout) carries initial height, goal diameter, seed and source; without it the height is estimated
from the first cloud and the diameter measured on the last one (``info`` says so).
"""

from __future__ import annotations

import json
import re
import warnings
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from pinchbot.data.episode import Episode
from pinchbot.data.store_writer import EpisodeStoreWriter
from pinchbot.frames import N_POINTS, reference_rx_step, reference_rz_window
from pinchbot.metrics import bowl_diameter
from pinchbot.utils.io import check_cloud_units

CLOUD_RE = re.compile(r"^unnormalized_pointcloud(\d+)\.npy$")
ACTION_RE = re.compile(r"^action7d_unnormalized(\d+)\.npy$")
TRAJ_RE = re.compile(r"^Trajectory(\d+)$")
META_NAME = "pinchbot_meta.json"


class LegacyFormatError(ValueError):
    """A legacy trajectory is malformed; the message names the file."""


def _load_npy(path: Path) -> np.ndarray:
    try:
        return np.load(path, allow_pickle=False)
    except Exception as e:  # corrupt header, pickled object arrays, truncated file
        raise LegacyFormatError(f"{path}: cannot be read as a plain .npy array ({e})") from e


def _indices(folder: Path, pattern: re.Pattern) -> dict[int, Path]:
    out = {}
    for p in folder.iterdir():
        m = pattern.match(p.name)
        if m:
            out[int(m.group(1))] = p
    return out


def _check_contiguous(found: dict[int, Path], folder: Path, what: str, expected: int | None = None) -> None:
    n = len(found) if expected is None else expected
    missing = sorted(set(range(n)) - set(found))
    if missing:
        example = CLOUD_RE.pattern if what == "cloud" else ACTION_RE.pattern
        raise LegacyFormatError(
            f"{folder}: {what} files have a gap or are missing at J = {missing[:10]}"
            f"{' ...' if len(missing) > 10 else ''} (expected J = 0..{n - 1}; pattern {example})"
        )
    extra = sorted(set(found) - set(range(n)))
    if extra:
        raise LegacyFormatError(
            f"{folder}: unexpected {what} files at J = {extra[:10]} (expected J = 0..{n - 1})"
        )


def apply_reference_conventions(actions: np.ndarray) -> np.ndarray:
    """(..., 7) raw actions -> the reference's Rz window then one Rx step (float64)."""
    out = np.asarray(actions, dtype=np.float64).copy()
    out[..., 5] = reference_rz_window(out[..., 5])
    out[..., 3] = reference_rx_step(out[..., 3])
    return out


def read_legacy_trajectory(
    folder: str | Path, n_points: int | None = N_POINTS, source: str = "real"
) -> tuple[Episode, dict]:
    """One ``TrajectoryK`` folder -> (Episode, report dict). Raises ``LegacyFormatError`` naming the file."""
    folder = Path(folder)
    if not folder.is_dir():
        raise LegacyFormatError(f"{folder}: not a directory")
    cloud_files = _indices(folder, CLOUD_RE)
    action_files = _indices(folder, ACTION_RE)
    if not cloud_files:
        raise LegacyFormatError(f"{folder}: no unnormalized_pointcloudJ.npy files")
    if not action_files:
        raise LegacyFormatError(f"{folder}: no action7d_unnormalizedJ.npy files")
    _check_contiguous(cloud_files, folder, "cloud", max(cloud_files) + 1)
    _check_contiguous(action_files, folder, "action", max(action_files) + 1)
    n_clouds, n_actions = len(cloud_files), len(action_files)
    if n_clouds != n_actions + 1:
        raise LegacyFormatError(
            f"{folder}: {n_clouds} clouds (J = 0..{n_clouds - 1}) and {n_actions} actions "
            f"(J = 0..{n_actions - 1}); "
            f"a trajectory needs exactly one cloud more than actions"
        )
    clouds = []
    for j in range(n_clouds):
        path = cloud_files[j]
        c = _load_npy(path)
        if c.ndim != 2 or c.shape[1] != 3 or (n_points is not None and c.shape[0] != n_points):
            want = f"({n_points}, 3)" if n_points is not None else "(N, 3)"
            raise LegacyFormatError(f"{path}: cloud of shape {c.shape}, expected {want}")
        if clouds and c.shape != clouds[0].shape:
            raise LegacyFormatError(f"{path}: cloud of shape {c.shape}, other clouds have {clouds[0].shape}")
        if not np.issubdtype(c.dtype, np.number) or not np.all(np.isfinite(c)):
            raise LegacyFormatError(f"{path}: cloud holds NaN/inf or non-numbers")
        try:
            check_cloud_units(c, str(path), in_workspace=True)
        except ValueError as e:
            raise LegacyFormatError(str(e)) from None
        clouds.append(c.astype(np.float32))
    raw = []
    for j in range(n_actions):
        path = action_files[j]
        a = _load_npy(path)
        if a.size != 7 or not np.issubdtype(a.dtype, np.number):
            raise LegacyFormatError(f"{path}: action of shape {a.shape} ({a.dtype}), expected 7 numbers")
        if not np.all(np.isfinite(a)):
            raise LegacyFormatError(f"{path}: action holds NaN/inf")
        raw.append(a.reshape(7).astype(np.float64))
    raw = np.stack(raw)
    actions = apply_reference_conventions(raw)
    clouds = np.stack(clouds)

    meta_path = folder / META_NAME
    info = {"legacy_folder": folder.name}
    if meta_path.exists():
        height, diameter, seed, source = _read_meta(meta_path, source)
    else:
        z = clouds[0][:, 2]
        height = float(np.percentile(z, 99) - np.percentile(z, 1))
        diameter = float(bowl_diameter(clouds[-1]))
        seed = -1
        info.update({"initial_height_estimated": True, "goal_diameter_measured": True})
    for what, value in (("initial height", height), ("goal diameter", diameter)):
        if not 0.0 < value < _MAX_SIZE_M:
            raise LegacyFormatError(
                f"{meta_path if meta_path.exists() else folder}: {what} {value * 100:.4g} cm is implausible "
                f"(expected 0..{_MAX_SIZE_M * 100:.0f} cm); are the clouds or the meta in millimetres?"
            )
    ep = Episode(
        clouds=clouds,
        actions=actions.astype(np.float32),
        initial_height_m=height,
        goal_diameter_m=diameter,
        seed=seed,
        source=source,
        info=info,
    )
    report = {
        "trajectory": folder.name,
        "clouds": n_clouds,
        "actions": n_actions,
        "n_points": int(clouds.shape[1]),
        "rz_changed": int(np.sum(actions[:, 5] != raw[:, 5])),
        "rx_changed": int(np.sum(actions[:, 3] != raw[:, 3])),
        "rz_range_deg": [float(actions[:, 5].min()), float(actions[:, 5].max())],
        "rx_range_deg": [float(actions[:, 3].min()), float(actions[:, 3].max())],
        "initial_height_m": height,
        "goal_diameter_m": diameter,
    }
    return ep, report


_MAX_SIZE_M = 0.5  # no clay cylinder or bowl is half a metre tall or wide


def _read_meta(path: Path, source: str) -> tuple[float, float, int, str]:
    """(initial height [m], goal diameter [m], seed, source) from ``pinchbot_meta.json``."""
    try:
        meta = json.loads(path.read_text())
    except ValueError as e:
        raise LegacyFormatError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(meta, dict):
        raise LegacyFormatError(f"{path}: expected a JSON object, got {type(meta).__name__}")
    missing = [k for k in ("initial_height_m", "goal_diameter_m") if k not in meta]
    if missing:
        raise LegacyFormatError(f"{path}: missing {', '.join(missing)} (metres)")
    try:
        height, diameter = float(meta["initial_height_m"]), float(meta["goal_diameter_m"])
        seed, source = int(meta.get("seed", -1)), str(meta.get("source", source))
    except (TypeError, ValueError) as e:
        raise LegacyFormatError(f"{path}: malformed value ({e})") from None
    if source not in ("sim", "real"):
        raise LegacyFormatError(f"{path}: source must be 'sim' or 'real', got {source!r}")
    return height, diameter, seed, source


def legacy_trajectory_folders(src_dir: str | Path) -> list[Path]:
    """``TrajectoryK`` sub-folders of ``src_dir`` in numeric order of K."""
    src = Path(src_dir)
    if not src.is_dir():
        raise FileNotFoundError(f"{src}: no such directory")
    found = sorted((int(m.group(1)), p) for p in src.iterdir() if p.is_dir() and (m := TRAJ_RE.match(p.name)))
    if not found:
        raise LegacyFormatError(f"{src}: no TrajectoryK folders (expected e.g. {src / 'Trajectory0'})")
    return [p for _, p in found]


def import_legacy(
    src_dir: str | Path,
    out: str | Path,
    skip_bad: bool = False,
    n_points: int | None = N_POINTS,
    source: str = "real",
    overwrite: bool = False,
    log: Callable[[str], None] | None = print,
) -> list[dict]:
    """Convert a legacy folder into an episode store at ``out``; returns one report per trajectory.

    An error names the file; with ``skip_bad`` it becomes a line of ``log`` (a warning when ``log`` is
    None) and the trajectory is skipped
    (its report has ``"skipped": reason``). At least one trajectory must import. Clouds must be in
    metres in the robot base frame (a millimetre cloud is an error saying so). ``out`` may not be
    ``src_dir`` or lie inside it, and ``overwrite`` replaces only an episode store.
    """

    # A skipped trajectory is said once: as the log's line when there is a log (the command line, no raw
    # Python warning beside it), else as a warning.
    warn = log is None
    log = log or (lambda s: None)
    reports = []
    writer = EpisodeStoreWriter(
        out, attrs={"imported_from": str(Path(src_dir).resolve())}, overwrite=overwrite, inputs=[src_dir]
    )
    try:
        for folder in legacy_trajectory_folders(src_dir):
            try:
                ep, rep = read_legacy_trajectory(folder, n_points=n_points, source=source)
            except LegacyFormatError as e:
                if not skip_bad:
                    raise
                if warn:
                    warnings.warn(f"skipping {folder.name}: {e}", stacklevel=2)
                log(f"{folder.name}: SKIPPED ({e})")
                reports.append({"trajectory": folder.name, "skipped": str(e)})
                continue
            writer.add(ep)
            reports.append(rep)
            (rz0, rz1), (rx0, rx1) = rep["rz_range_deg"], rep["rx_range_deg"]
            log(
                f"{rep['trajectory']}: {rep['actions']} actions, {rep['clouds']} clouds x {rep['n_points']} "
                f"points; Rz {rz0:.1f}..{rz1:.1f} deg ({rep['rz_changed']} wrapped), "
                f"Rx {rx0:.1f}..{rx1:.1f} deg ({rep['rx_changed']} stepped)"
            )
        if len(writer) == 0:
            raise LegacyFormatError(f"{src_dir}: no trajectory could be imported")
        writer.finish()
    except BaseException:
        writer.abort()
        raise
    return reports


def export_legacy(episodes: Iterable[Episode], dst_dir: str | Path, with_meta: bool = True) -> Path:
    """Write episodes in the public layout, such that ``import_legacy`` gives them back exactly.

    Rx is written as the raw value the reference's one-step convention maps back to it (Rx > 45 is
    written as Rx - 360, Rx < -45 as Rx + 360); Rz values must already lie in the executable window.
    """
    dst = Path(dst_dir)
    dst.mkdir(parents=True, exist_ok=True)
    for k, ep in enumerate(episodes):
        folder = dst / f"Trajectory{k}"
        folder.mkdir(exist_ok=True)
        for j, c in enumerate(ep.clouds):
            np.save(folder / f"unnormalized_pointcloud{j}.npy", np.asarray(c, dtype=np.float32))
        raw = np.asarray(ep.actions, dtype=np.float64).copy()
        if not np.array_equal(reference_rz_window(raw[:, 5]), raw[:, 5]):
            raise ValueError(f"episode {k}: Rz outside the executable window cannot be exported losslessly")
        raw[:, 3] = np.where(
            raw[:, 3] > 45.0, raw[:, 3] - 360.0, np.where(raw[:, 3] < -45.0, raw[:, 3] + 360.0, raw[:, 3])
        )
        for j, a in enumerate(raw):
            np.save(folder / f"action7d_unnormalized{j}.npy", a)  # float64: Rx - 360 stays exact
        if with_meta:
            (folder / META_NAME).write_text(
                json.dumps(
                    {
                        "initial_height_m": ep.initial_height_m,
                        "goal_diameter_m": ep.goal_diameter_m,
                        "seed": ep.seed,
                        "source": ep.source,
                    }
                )
            )
    return dst
