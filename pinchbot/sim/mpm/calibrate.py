"""Fit the voxel clay's free parameter to the MPM continuum: the push distance.

The voxel clay has three free choices (``pinchbot.sim.clay`` / ``flow`` / ``world``): how far a
finger pushes clay ahead before it flows (``SimConfig.max_push_cells``), the flow's direction costs
(``flow.COST_UP / COST_SIDE / COST_DOWN``, compile-time constants of its kernels) and the tearing
threshold (``SimConfig.min_wall_m``). Only the first is fitted here: the cost weights are frozen
into the compiled (and disk-cached) kernels, and an MPM continuum without fracture cannot say where
a wall tears. The fit is a grid search on the train cases of a ``pinchbot sim compare`` run (dense
CD to the MPM result, same seeds), checked on its test cases (docs/mpm.md).
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from pinchbot.metrics import chamfer_mm
from pinchbot.sim.mpm.compare import Case, load_results, run_voxel
from pinchbot.sim.world import SimConfig

PUSH_GRID = (0, 1, 2, 3, 4, 5, 6, 8)


def _cases(report: dict) -> list[Case]:
    return [
        Case(name, report["heights_m"][name], np.asarray(actions, dtype=np.float64), report["splits"][name])
        for name, actions in report["actions"].items()
    ]


def evaluate(cases, mpm: dict, sim: SimConfig, n_points: int, n_dense: int, seed: int) -> dict:
    """Per case: CD / dense CD [mm] of the voxel result (``sim``) to the MPM one, and voxel seconds."""
    out = {}
    for case in cases:
        r = run_voxel(case, sim, n_points, n_dense, seed)
        target = mpm[case.name]["mpm"]["after"]
        out[case.name] = {
            "cd_mm": chamfer_mm(r["after"]["cloud"], target["cloud"]),
            "cd_dense_mm": chamfer_mm(r["after"]["dense"], target["dense"]),
            "seconds": r["seconds"],
        }
    return out


def _mean(rows: dict, cases, split: str, key: str) -> float:
    values = [rows[c.name][key] for c in cases if c.split == split]
    return float(np.mean(values)) if values else float("nan")


def calibrate_push(report: dict, clouds_path, grid=PUSH_GRID) -> dict:
    """Grid-search ``max_push_cells`` on the train cases -> the table of every value, the fitted one,
    and the held-out (test) cases before (the default) and after (the fitted value)."""
    cases = _cases(report)
    if not any(c.split == "train" for c in cases) or not any(c.split == "test" for c in cases):
        raise ValueError("calibration needs train and test cases: run `pinchbot sim compare --cases all`")
    mpm = load_results(clouds_path)
    base = SimConfig()
    n_points, n_dense, seed = report["n_points"], report["n_dense"], report["seed"]
    rows, per_value = [], {}
    for value in grid:
        t0 = time.perf_counter()
        res = evaluate(cases, mpm, replace(base, max_push_cells=value), n_points, n_dense, seed)
        per_value[value] = res
        rows.append(
            {
                "max_push_cells": value,
                "train_cd_dense_mm": _mean(res, cases, "train", "cd_dense_mm"),
                "test_cd_dense_mm": _mean(res, cases, "test", "cd_dense_mm"),
                "train_cd_mm": _mean(res, cases, "train", "cd_mm"),
                "test_cd_mm": _mean(res, cases, "test", "cd_mm"),
                "voxel_seconds": float(sum(r["seconds"] for r in res.values())),
                "wall_seconds": time.perf_counter() - t0,
            }
        )
    fitted = min(rows, key=lambda r: (r["train_cd_dense_mm"], abs(r["max_push_cells"] - base.max_push_cells)))
    default = next(r for r in rows if r["max_push_cells"] == base.max_push_cells)
    held_out = [
        {
            "case": c.name,
            "default_cd_dense_mm": per_value[base.max_push_cells][c.name]["cd_dense_mm"],
            "fitted_cd_dense_mm": per_value[fitted["max_push_cells"]][c.name]["cd_dense_mm"],
            "default_cd_mm": per_value[base.max_push_cells][c.name]["cd_mm"],
            "fitted_cd_mm": per_value[fitted["max_push_cells"]][c.name]["cd_mm"],
        }
        for c in cases
        if c.split == "test"
    ]
    return {
        "parameter": "sim.max_push_cells",
        "default": base.max_push_cells,
        "fitted": fitted["max_push_cells"],
        "grid": rows,
        "held_out": held_out,
        "held_out_improves": fitted["test_cd_dense_mm"] < default["test_cd_dense_mm"],
        "mpm_cell_mm": report["mpm_cell_mm"],
        "mpm_backend": report.get("mpm_backend", "own"),
    }


def format_table(result: dict) -> str:
    """The grid and the held-out before/after table (markdown)."""
    lines = [
        f"{result['parameter']}: default {result['default']}, fitted {result['fitted']} "
        f"(MPM {result['mpm_backend']} at {result['mpm_cell_mm']:.1f} mm); dense CD to MPM [mm]",
        "",
        "| max_push_cells | train dense CD | test dense CD | train CD (2048) | test CD (2048) | voxel s |",
        "|---|---|---|---|---|---|",
    ]
    for r in result["grid"]:
        lines.append(
            f"| {r['max_push_cells']} | {r['train_cd_dense_mm']:.2f} | {r['test_cd_dense_mm']:.2f} | "
            f"{r['train_cd_mm']:.2f} | {r['test_cd_mm']:.2f} | {r['voxel_seconds']:.2f} |"
        )
    lines += [
        "",
        "Held-out cases: before (default) / after (fitted)",
        "",
        "| case | dense CD before | dense CD after | CD before | CD after |",
        "|---|---|---|---|---|",
    ]
    for r in result["held_out"]:
        lines.append(
            f"| {r['case']} | {r['default_cd_dense_mm']:.2f} | {r['fitted_cd_dense_mm']:.2f} | "
            f"{r['default_cd_mm']:.2f} | {r['fitted_cd_mm']:.2f} |"
        )
    verdict = "improves" if result["held_out_improves"] else "does not improve"
    lines += ["", f"The fitted value {verdict} the held-out agreement."]
    return "\n".join(lines)
