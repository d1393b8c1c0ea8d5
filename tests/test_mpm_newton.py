"""The MPM cross-check on NVIDIA Newton's implicit MPM (pinchbot.sim.mpm.newton_mpm, the [mpm] extra).

Coarse (8 mm grid) to stay CI-sized; the tests that run Newton skip without the extra. Warp compiles
its kernels on the first run (1-2 min on CPU, cached in ~/.cache/warp), hence ``slow``.
"""

from __future__ import annotations

import importlib.util
import json
import sys

import numpy as np
import pytest

from pinchbot.cli import main
from pinchbot.metrics import SAMPLING_FLOOR_MM, chamfer_mm
from pinchbot.sim.gripper import GripperConfig
from pinchbot.sim.mpm.mls_mpm import MPMClay, MPMConfig
from pinchbot.sim.mpm.newton_mpm import NewtonMPMClay, NewtonMPMConfig, finger_mesh

needs_newton = pytest.mark.skipif(
    importlib.util.find_spec("newton") is None, reason="needs the [mpm] extra (newton)"
)
COARSE = dict(cell_m=0.008)
# The first pinch of demonstration seed 0 (6 cm cylinder, 10 cm bowl), as in tests/test_mpm.py.
PINCH = np.array([0.6627864, -0.0026441, 0.1159474, -1.0713388, -2.530843, 93.39728, 0.0141446])


def test_finger_meshes_are_closed_outward_slabs_with_the_fingers_volume_and_faces():
    g = GripperConfig()
    faces_y = ((-g.thickness_m, g.curvature_m), (0.0, g.curvature_m + g.thickness_m))
    for finger, (y_lo, y_hi) in enumerate(faces_y):
        verts, idx = finger_mesh(g, finger)
        tri = verts[idx.reshape(-1, 3)].astype(np.float64)
        volume = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6
        assert volume == pytest.approx(g.width_m * g.thickness_m * (g.body_m + g.tip_m), rel=1e-5)
        tris = idx.reshape(-1, 3)
        edges = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), 1)
        assert set(np.unique(edges, axis=0, return_counts=True)[1]) == {2}  # closed, manifold
        assert verts[:, 1].min() == pytest.approx(y_lo) and verts[:, 1].max() == pytest.approx(y_hi)
        assert verts[:, 2].min() == pytest.approx(-g.body_m) and verts[:, 2].max() == pytest.approx(g.tip_m)


def test_sim_compare_without_the_extra_names_it(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "newton", None)  # `import newton` now raises ImportError
    args = ["sim", "compare", "--out", str(tmp_path / "c"), "--cases", "quick", "--cell-mm", "8"]
    assert main(args) == 2
    assert "pip install 'pinchbot[mpm]'" in capsys.readouterr().err
    assert not (tmp_path / "c").exists()


@needs_newton
@pytest.mark.slow
def test_newton_clay_at_rest_keeps_its_shape_and_sinks_less_than_half_a_cell_into_the_stage():
    m = NewtonMPMClay(NewtonMPMConfig(**COARSE))
    m.reset(0.06)
    x0, v0 = m.x.copy(), m.volume_m3()
    lattice = MPMClay(MPMConfig(**COARSE))
    lattice.reset(0.06)  # the same particles before Newton let them settle
    sink = lattice.x - x0
    assert 0 <= sink[:, 2].mean() < 0.5 * COARSE["cell_m"] and np.abs(sink - sink.mean(0)).max() < 3e-4
    for _ in range(10):
        m._step()
    m._read_back()
    d = m.x - x0
    assert np.abs(d - d.mean(0)).max() < 3e-4  # 0.3 mm: the yield stress carries the column
    assert abs(m.volume_m3() / v0 - 1) < 0.005
    # reset() already let it settle: the contact's sink into the stage (docs/mpm.md) happened there.
    assert abs(d[:, 2].mean()) < 1e-4


@needs_newton
@pytest.mark.slow
def test_newton_pinch_conserves_volume_within_2_percent_moves_clay_and_is_bit_deterministic_on_cpu():
    def pinched():
        m = NewtonMPMClay(NewtonMPMConfig(**COARSE, step_cells=0.5), seed=0)  # half the steps
        m.reset(0.06)
        before = m.sample_surface(2048, seed=1)
        volume = m.volume_m3()
        info = m.pinch(PINCH)
        return m, info, before, volume

    a, info, before, volume = pinched()
    b, _, _, _ = pinched()
    assert info["substeps"] > 10
    assert abs(info["volume_change_m3"]) / volume < 0.02
    assert abs(volume / 150e-6 - 1) < 0.02  # the settled cylinder holds SimConfig.volume_m3
    assert np.array_equal(a.x, b.x) and np.array_equal(a.F, b.F)
    assert np.array_equal(a.sample_surface(512, seed=3), b.sample_surface(512, seed=3))
    assert chamfer_mm(a.sample_surface(2048, seed=1), before) > 1.5 * SAMPLING_FLOOR_MM["cd"]


@needs_newton
@pytest.mark.slow
def test_sim_compare_runs_one_pinch_end_to_end_on_newton(tmp_path):
    out = tmp_path / "cmp"
    args = ["sim", "compare", "--out", str(out), "--cases", "quick", "--cell-mm", "8", "--dense", "4096"]
    assert main(args + ["--backend", "newton", "--device", "cpu"]) == 0
    report = json.loads((out / "compare.json").read_text())
    (row,) = report["cases"]
    assert report["mpm_backend"] == "newton" and row["mpm_substeps"] > 20
    assert abs(row["mpm_volume_change_pct"]) < 2.0
    assert row["mpm_moved_cd_dense_mm"] > SAMPLING_FLOOR_MM["cd"]
    assert np.isfinite([row["cd_mm"], row["emd_mm"], row["thickness_change_diff_mm"]]).all()
    assert (out / "compare.png").stat().st_size > 10_000 and (out / "clouds.npz").is_file()
