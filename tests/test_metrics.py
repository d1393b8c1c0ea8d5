import json
import subprocess
import sys

import numpy as np
import ot
import pytest
from scipy.spatial.distance import cdist

from pinchbot import metrics
from pinchbot.frames import RZ_WINDOW_DEG, reference_rz_window, wrap_rz_deg


def test_chamfer_is_sum_of_directional_means_against_brute_force():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(300, 3)), rng.normal(size=(200, 3)) + 0.1
    d = cdist(a, b)
    assert metrics.chamfer_distance(a, b) == pytest.approx(d.min(1).mean() + d.min(0).mean(), rel=1e-9)


def test_exact_emd_agrees_with_pot():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(256, 3)), rng.normal(size=(256, 3)) * 0.5
    w = np.full(256, 1 / 256)
    assert metrics.earth_movers_distance(a, b) == pytest.approx(ot.emd2(w, w, cdist(a, b)), rel=1e-6)


def test_emd_rejects_unequal_sizes():
    with pytest.raises(ValueError, match="equal size"):
        metrics.earth_movers_distance(np.zeros((3, 3)), np.zeros((4, 3)))


@pytest.mark.parametrize(
    "bad, message",
    [(np.zeros((5, 2)), "shape"), (np.zeros((0, 3)), "empty"), (np.full((4, 3), np.nan), "NaN")],
)
def test_bad_clouds_get_clear_errors(bad, message):
    with pytest.raises(ValueError, match=message):
        metrics.chamfer_distance(bad, np.zeros((4, 3)))


def test_diameter_of_a_sampled_ring():
    rng = np.random.default_rng(2)
    theta = rng.uniform(0, 2 * np.pi, 4000)
    r = rng.uniform(0.03, 0.05, 4000)
    pts = np.stack([0.63 + r * np.cos(theta), r * np.sin(theta), rng.uniform(0, 0.05, 4000)], 1)
    expected = 2 * np.quantile(r, 0.95)
    assert metrics.bowl_diameter(pts) == pytest.approx(expected, abs=5e-4)


def test_metrics_command_prints_json(tmp_path):
    rng = np.random.default_rng(3)
    np.save(tmp_path / "a.npy", 0.02 * rng.normal(size=(64, 3)))  # a few cm: metres
    np.save(tmp_path / "b.npy", 0.02 * rng.normal(size=(64, 3)))
    np.save(tmp_path / "bad.npy", rng.normal(size=(64, 2)))
    out = subprocess.run(
        [sys.executable, "-m", "pinchbot.cli", "metrics", str(tmp_path / "a.npy"), str(tmp_path / "b.npy")],
        capture_output=True,
        text=True,
        check=True,
    )
    result = json.loads(out.stdout)
    assert set(result) >= {"cd_mm", "emd_mm", "diameter_a_mm", "diameter_b_mm"}
    bad = subprocess.run(
        [sys.executable, "-m", "pinchbot.cli", "metrics", str(tmp_path / "a.npy"), str(tmp_path / "bad.npy")],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2 and "bad.npy" in bad.stderr and "shape" in bad.stderr


def test_rz_wrap_matches_reference_on_its_domain_and_lands_in_window():
    rz = np.linspace(-180, 359.9, 5401)
    wrapped = wrap_rz_deg(rz)
    assert wrapped.min() >= RZ_WINDOW_DEG[0] and wrapped.max() <= RZ_WINDOW_DEG[1]
    # Same angle modulo 360 wherever the angle is executable.
    inside = np.remainder(rz - RZ_WINDOW_DEG[0], 360) <= RZ_WINDOW_DEG[1] - RZ_WINDOW_DEG[0]
    assert np.allclose(
        np.remainder(wrapped[inside] - rz[inside], 360.0) % 360.0, 0.0, atol=1e-9
    ) or np.allclose(np.cos(np.deg2rad(wrapped[inside] - rz[inside])), 1.0)
    dom = (rz > -180) & (rz < 359) & (np.abs(rz - 225) > 1e-6) & (np.abs(rz + 135) > 1e-6)
    assert np.allclose(wrapped[dom], reference_rz_window(rz[dom]))
