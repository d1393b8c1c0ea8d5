"""The own MPM clay (pinchbot.sim.mpm.mls_mpm, `--backend own`) and the voxel-vs-MPM comparison (sim compare).

Coarse resolutions (8 mm grid) and a faster finger (mach 0.1) keep these CI-sized; the figures at
finer resolutions are benchmarks/bench_mpm.py's.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from pinchbot.cli import main
from pinchbot.metrics import SAMPLING_FLOOR_MM, chamfer_mm
from pinchbot.sim.mpm.compare import wall_measures
from pinchbot.sim.mpm.mls_mpm import MPMClay, MPMConfig
from pinchbot.sim.world import ClayWorld, cylinder_radius_m

COARSE = dict(cell_m=0.008, mach=0.1)
# The first pinch of demonstration seed 0 (6 cm cylinder, 10 cm bowl), as float32 like the demonstrator's.
PINCH = np.array([0.6627864, -0.0026441, 0.1159474, -1.0713388, -2.530843, 93.39728, 0.0141446])


def _pinched(seed=0):
    m = MPMClay(MPMConfig(**COARSE), seed=seed)
    m.reset(0.06)
    info = m.pinch(PINCH)
    return m, info


def test_mpm_pinch_conserves_volume_within_2_percent_and_is_deterministic():
    a, info = _pinched()
    b, _ = _pinched()
    assert info["substeps"] > 100
    assert abs(info["volume_change_m3"]) / 150e-6 < 0.02
    # The visible volume (occupancy clipped at full cells) is lower: particles that a fingertip overruns
    # pack into a layer under it without compressing (docs/mpm.md, "Limits"); 7-8 % at 5-8 mm.
    occ, _, h = a.occupancy()
    assert 0.85 < float(np.minimum(occ, 1).sum(dtype=np.float64)) * h**3 / 150e-6 <= 1.0
    assert np.array_equal(a.x, b.x) and np.array_equal(a.F, b.F)
    assert np.array_equal(a.sample_surface(512, seed=3), b.sample_surface(512, seed=3))
    # The fingers moved clay: the pinched surface is well beyond the sampling floor from the cylinder.
    fresh = MPMClay(MPMConfig(**COARSE))
    fresh.reset(0.06)
    moved = chamfer_mm(a.sample_surface(2048, seed=1), fresh.sample_surface(2048, seed=1))
    assert moved > 1.5 * SAMPLING_FLOOR_MM["cd"]


def test_mpm_clay_at_rest_holds_its_shape_under_gravity():
    m = MPMClay(MPMConfig(**COARSE))
    m.reset(0.08)
    x0 = m.x.copy()
    m._run(300, False, np.eye(3), np.zeros(3), np.zeros(3), 0.04, 0.0, np.zeros((2, 3)))
    assert np.abs(m.x - x0).max() < 1e-4  # 0.1 mm: the yield stress carries an 8 cm column


def test_wall_thickness_through_the_cylinder_centre_is_its_diameter():
    w = ClayWorld()
    w.reset(0.06)
    centre_pinch = np.array([0.630, -0.0054, 0.125, 0.0, 0.0, 0.0, 0.01])
    got = wall_measures(w.occ, w.origin, w.h, w.sample_surface(8192, seed=0), centre_pinch)
    assert got["thickness_mm"] == pytest.approx(2000 * cylinder_radius_m(0.06, 150e-6), abs=2.5)
    assert got["wall_height_mm"] == pytest.approx(60.0, abs=1.5)


def test_sim_compare_runs_one_pinch_end_to_end_and_calibrate_refuses_a_set_without_held_out_cases(
    tmp_path, capsys
):
    out = tmp_path / "cmp"
    args = ["sim", "compare", "--out", str(out), "--cases", "quick", "--cell-mm", "8", "--mach", "0.1"]
    args += ["--backend", "own"]
    assert main(args + ["--dense", "4096"]) == 0
    report = json.loads((out / "compare.json").read_text())
    (row,) = report["cases"]
    assert row["name"] == "base" and row["mpm_substeps"] > 100
    assert abs(row["mpm_volume_change_pct"]) < 2.0
    # Both backends moved the clay (beyond the sampling floor from the unpinched cylinder).
    assert row["mpm_moved_cd_dense_mm"] > SAMPLING_FLOOR_MM["cd"]
    assert row["voxel_moved_cd_dense_mm"] > SAMPLING_FLOOR_MM["cd"]
    assert np.isfinite([row["cd_mm"], row["emd_mm"], row["thickness_change_diff_mm"]]).all()
    assert (out / "compare.png").stat().st_size > 10_000 and (out / "clouds.npz").is_file()
    assert main(args) == 2  # exists, no --overwrite
    assert main(["sim", "calibrate", str(out)]) == 2
    assert "needs train and test cases" in capsys.readouterr().err
