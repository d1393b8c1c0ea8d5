"""The voxel clay against the MPM continuum: the same pinches in both, their results compared.

The MPM backend follows the config's type: ``NewtonMPMConfig`` runs NVIDIA Newton's implicit MPM
(``pinchbot.sim.mpm.newton_mpm``, the default, the ``[mpm]`` extra), ``MPMConfig`` the package's own
MLS-MPM (``pinchbot.sim.mpm.mls_mpm``); both are read out the same way (docs/mpm.md).

A case is an initial cylinder height and a few physical actions ``[x, y, z, Rx, Ry, Rz, d]`` (m,
deg): single pinches (the first pinch of a demonstration, varied in d, Rx, z and position) and short
sequences (the first pinches of a demonstration, replayed open loop). Per case and backend: the final
surface (2048 and dense samples, same seeds), volume, and at the last pinch the wall's thickness
along the closing axis through the TCP and the wall height there (the highest surface point near
it); between the backends CD / EMD (``pinchbot.metrics``) and the differences of those changes.
Units in names (mm, cm^3).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
from scipy.ndimage import map_coordinates

from pinchbot.frames import STAGE_CENTER_XY_M, STAGE_TOP_Z_M
from pinchbot.metrics import SAMPLING_FLOOR_MM, chamfer_mm, emd_mm
from pinchbot.sim.demonstrator import demonstrate
from pinchbot.sim.gripper import ToolPose
from pinchbot.sim.mpm.mls_mpm import MPMClay, MPMConfig
from pinchbot.sim.mpm.newton_mpm import NewtonMPMClay, NewtonMPMConfig
from pinchbot.sim.world import ClayWorld, SimConfig, clip_to_workspace
from pinchbot.utils.io import atomic_save_figure, atomic_write_bytes

THICKNESS_REACH_M = 0.03  # the thickness line runs +- this along the closing axis from the TCP
WALL_DISC_M = 0.008  # the wall height is read within this distance of the TCP (xy)


@dataclass
class Case:
    """One comparison: ``actions`` (T, 7) from a fresh cylinder of ``height_m``; split train / test."""

    name: str
    height_m: float
    actions: np.ndarray
    split: str = "test"


def default_cases(kind: str = "all", height_m: float = 0.06, seed: int = 0) -> list[Case]:
    """The comparison set from demonstration ``seed`` (a 10 cm bowl from a ``height_m`` cylinder).

    kind: ``quick`` (its first pinch), ``single`` (that pinch varied: d, Rx, z, position),
    ``sequence`` (its first 3 pinches), or ``all``. Single pinches alternate train / test.
    """
    if kind not in ("quick", "single", "sequence", "all"):
        raise ValueError(f"cases must be quick, single, sequence or all, got {kind!r}")
    actions = demonstrate(height_m, 0.10, seed).actions[:, :7].astype(np.float64)
    base = actions[0]

    def vary(name, split, **delta):
        a = base.copy()
        for key, value in delta.items():
            a[{"dx": 0, "dy": 1, "dz": 2, "drx": 3, "dd": 6}[key]] += value
        return Case(name, height_m, a[None], split)

    singles = [
        Case("base", height_m, base[None], "train"),
        vary("d+6mm", "test", dd=0.006),
        vary("d-4mm", "train", dd=-0.004),
        vary("z+15mm", "test", dz=0.015),
        vary("z+8mm", "train", dz=0.008),
        vary("Rx+15deg", "test", drx=15.0),
        vary("Rx-15deg", "train", drx=-15.0),
        vary("x-6mm", "test", dx=-0.006),
    ]
    sequence = [Case("sequence-3", height_m, actions[:3], "test")]
    return {"quick": singles[:1], "single": singles, "sequence": sequence, "all": singles + sequence}[kind]


def occupancy_line(occ, origin, h, points_m) -> np.ndarray:
    """Trilinear occupancy (n,) at world points (n, 3) [m] of a grid of cells ``h`` from ``origin``."""
    idx = (np.asarray(points_m) - origin) / h - 0.5
    return map_coordinates(occ, idx.T, order=1, mode="constant", cval=0.0)


def wall_measures(occ, origin, h, dense, action) -> dict:
    """At the pinch ``action``: clay thickness [mm] along the closing axis through the TCP (occupancy
    clipped at full cells), and wall height [mm]: the highest point of the dense surface sample
    ``dense`` (N, 3) [m] within WALL_DISC_M of the TCP (xy), above the stage (0 if none)."""
    a, _ = clip_to_workspace(action)
    pose = ToolPose.from_action(a[:7])
    step = h / 4
    t = np.arange(-THICKNESS_REACH_M, THICKNESS_REACH_M, step)
    line = pose.position_m + t[:, None] * pose.closing_axis
    thickness = float(np.clip(occupancy_line(occ, origin, h, line), 0, 1).sum() * step)
    dense = np.asarray(dense, dtype=np.float64)
    near = np.linalg.norm(dense[:, :2] - pose.position_m[:2], axis=1) <= WALL_DISC_M
    height = float(dense[near, 2].max() - STAGE_TOP_Z_M) if near.any() else 0.0
    return {"thickness_mm": 1000 * thickness, "wall_height_mm": 1000 * height}


def _state(world, occ, origin, h, action, n_points, n_dense, seed) -> dict:
    out = {
        "cloud": world.sample_surface(n_points, seed=seed),
        "dense": world.sample_surface(n_dense, seed=seed + 1),
        "volume_cm3": 1e6 * world.volume_m3(),
    }
    out.update(wall_measures(occ, origin, h, out["dense"], action))
    return out


def run_voxel(case: Case, sim: SimConfig | None = None, n_points=2048, n_dense=8192, seed=0) -> dict:
    """The case in the voxel clay -> before / after states (clouds, volume, wall measures), seconds."""
    w = ClayWorld(sim or SimConfig(), seed=seed)
    w.reset(case.height_m)
    last = case.actions[-1]
    before = _state(w, w.occ, w.origin, w.h, last, n_points, n_dense, seed)
    t0 = time.perf_counter()
    for a in case.actions:
        w.pinch(a)
    seconds = time.perf_counter() - t0
    after = _state(w, w.occ, w.origin, w.h, last, n_points, n_dense, seed)
    return {"before": before, "after": after, "seconds": seconds}


def backend_name(config: MPMConfig) -> str:
    """``newton`` (Newton's implicit MPM, ``NewtonMPMConfig``) or ``own`` (the package's MLS-MPM)."""
    return "newton" if isinstance(config, NewtonMPMConfig) else "own"


def make_mpm_clay(config: MPMConfig | None = None, seed: int = 0) -> MPMClay:
    """The MPM clay of ``config``'s backend (default: Newton's, which needs the ``[mpm]`` extra)."""
    config = NewtonMPMConfig() if config is None else config
    return NewtonMPMClay(config, seed) if isinstance(config, NewtonMPMConfig) else MPMClay(config, seed)


def run_mpm(case: Case, config: MPMConfig | None = None, n_points=2048, n_dense=8192, seed=0) -> dict:
    """The case in the MPM clay of ``config``'s backend -> as ``run_voxel``, plus the substeps it took."""
    m = make_mpm_clay(config, seed)
    m.reset(case.height_m)
    last = case.actions[-1]
    before = _state(m, *m.occupancy(), last, n_points, n_dense, seed)
    t0 = time.perf_counter()
    substeps = sum(m.pinch(a)["substeps"] for a in case.actions)
    seconds = time.perf_counter() - t0
    after = _state(m, *m.occupancy(), last, n_points, n_dense, seed)
    return {"before": before, "after": after, "seconds": seconds, "substeps": substeps}


def case_metrics(voxel: dict, mpm: dict) -> dict:
    """The voxel result against the MPM one: shape distances and the differences of the changes."""
    va, ma = voxel["after"], mpm["after"]
    out = {
        "cd_mm": chamfer_mm(va["cloud"], ma["cloud"]),
        "emd_mm": emd_mm(va["cloud"], ma["cloud"]),
        "cd_dense_mm": chamfer_mm(va["dense"], ma["dense"]),
        "voxel_moved_cd_dense_mm": chamfer_mm(va["dense"], voxel["before"]["dense"]),
        "mpm_moved_cd_dense_mm": chamfer_mm(ma["dense"], mpm["before"]["dense"]),
    }
    for key in ("thickness_mm", "wall_height_mm"):
        dv = va[key] - voxel["before"][key]
        dm = ma[key] - mpm["before"][key]
        name = key[: -len("_mm")]
        out[f"voxel_{name}_change_mm"], out[f"mpm_{name}_change_mm"] = dv, dm
        out[f"{name}_change_diff_mm"] = dv - dm
    for name, r in (("voxel", voxel), ("mpm", mpm)):
        v0, v1 = r["before"]["volume_cm3"], r["after"]["volume_cm3"]
        out[f"{name}_volume_change_pct"] = 100 * (v1 - v0) / v0
        out[f"{name}_seconds"] = r["seconds"]
    out["mpm_substeps"] = mpm["substeps"]
    return out


SUMMARY_KEYS = ("cd_mm", "emd_mm", "cd_dense_mm", "thickness_change_diff_mm", "wall_height_change_diff_mm")


def summarise(rows: list[dict]) -> dict:
    """Mean and max |.| of the comparison metrics over the cases, and the speed ratio."""
    out = {}
    for key in SUMMARY_KEYS:
        values = np.abs([r[key] for r in rows])
        out[f"{key}_mean"], out[f"{key}_max"] = float(values.mean()), float(values.max())
    out["mpm_volume_change_pct_max"] = float(np.max(np.abs([r["mpm_volume_change_pct"] for r in rows])))
    mpm_s = sum(r["mpm_seconds"] for r in rows)
    vox_s = sum(r["voxel_seconds"] for r in rows)
    out["speedup"] = mpm_s / max(vox_s, 1e-9)
    out["sampling_floor_mm"] = dict(SAMPLING_FLOOR_MM)
    return out


def compare(cases, mpm_config=None, sim_config=None, n_points=2048, n_dense=8192, seed=0, log=print):
    """Run every case in both backends -> (report dict, per-case results for the figure)."""
    mpm_config = mpm_config or NewtonMPMConfig()
    sim_config = sim_config or replace(mpm_config.sim)
    rows, results = [], []
    for case in cases:
        voxel = run_voxel(case, sim_config, n_points, n_dense, seed)
        mpm = run_mpm(case, mpm_config, n_points, n_dense, seed)
        row = {"name": case.name, "split": case.split, "n_pinches": len(case.actions)}
        row.update(case_metrics(voxel, mpm))
        rows.append(row)
        results.append((case, voxel, mpm))
        log(
            f"{case.name}: CD {row['cd_mm']:.2f} mm (dense {row['cd_dense_mm']:.2f}), "
            f"EMD {row['emd_mm']:.2f} mm, MPM {row['mpm_seconds']:.1f} s / {row['mpm_substeps']} substeps, "
            f"voxel {row['voxel_seconds']:.3f} s"
        )
    report = {
        "format": "pinchbot-mpm-compare",
        "mpm_backend": backend_name(mpm_config),
        "mpm_cell_mm": 1000 * mpm_config.cell_m,
        "voxel_cell_mm": 1000 * sim_config.cell_m,
        "n_points": n_points,
        "n_dense": n_dense,
        "seed": seed,
        "cases": rows,
        "summary": summarise(rows),
        "actions": {case.name: case.actions.tolist() for case in cases},
        "heights_m": {case.name: case.height_m for case in cases},
        "splits": {case.name: case.split for case in cases},
    }
    return report, results


def cross_section(cloud, action, half_width_m=0.0025) -> np.ndarray:
    """Points of ``cloud`` (N, 3) [m] within ``half_width_m`` of the vertical plane through the stage
    centre and the TCP of ``action`` -> (n, 2): signed radius along the plane and height above the
    stage [mm]."""
    c = np.asarray(STAGE_CENTER_XY_M)
    u = np.asarray(action[:2]) - c
    u = u / max(np.linalg.norm(u), 1e-9)
    rel = np.asarray(cloud)[:, :2] - c
    off = rel[:, 0] * -u[1] + rel[:, 1] * u[0]
    keep = np.abs(off) <= half_width_m
    r = rel[keep] @ u
    return 1000 * np.stack([r, np.asarray(cloud)[keep, 2] - STAGE_TOP_Z_M], 1)


def comparison_figure(results, path, titles=("voxel clay", "MPM")):
    """Cross-sections (dense clouds) of every case's result, voxel clay and MPM side by side, over
    the initial state (grey); the TCP of the last pinch is marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(results), 2, figsize=(9, 2.6 * len(results)), squeeze=False)
    for row, (case, voxel, mpm) in enumerate(results):
        last = case.actions[-1]
        tcp_r = 1000 * np.linalg.norm(np.asarray(last[:2]) - np.asarray(STAGE_CENTER_XY_M))
        for col, (title, res) in enumerate(zip(titles, (voxel, mpm))):
            ax = axes[row, col]
            before = cross_section(res["before"]["dense"], last)
            after = cross_section(res["after"]["dense"], last)
            ax.scatter(before[:, 0], before[:, 1], s=1, c="0.8", label="before")
            ax.scatter(after[:, 0], after[:, 1], s=1, c="C0" if col == 0 else "C3", label="after")
            ax.plot([tcp_r], [1000 * (last[2] - STAGE_TOP_Z_M)], "k+", ms=8)
            ax.set_aspect("equal")
            ax.set_xlim(-70, 70)
            ax.set_ylim(-2, 100)
            ax.set_title(f"{case.name}: {title}", fontsize=9)
            ax.set_xlabel("radius along the pinch [mm]", fontsize=8)
            ax.set_ylabel("height [mm]", fontsize=8)
    fig.tight_layout()
    return atomic_save_figure(fig, path)


def save_results(results, path) -> None:
    """The clouds and measures of every case and backend (before / after) as one .npz, keys
    ``case/backend/state/field`` (what ``pinchbot.sim.mpm.calibrate`` reads back)."""
    import io

    arrays = {}
    for case, voxel, mpm in results:
        for backend, res in (("voxel", voxel), ("mpm", mpm)):
            for state in ("before", "after"):
                for key, value in res[state].items():
                    arrays[f"{case.name}/{backend}/{state}/{key}"] = np.asarray(value)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def load_results(path) -> dict:
    """``save_results``'s file -> {case: {backend: {state: {field: array}}}}."""
    out: dict = {}
    with np.load(path) as data:
        for key in data.files:
            case, backend, state, name = key.split("/")
            value = data[key]
            out.setdefault(case, {}).setdefault(backend, {}).setdefault(state, {})[name] = (
                value if value.ndim else float(value)
            )
    return out
