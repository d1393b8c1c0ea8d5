"""Import of the public PinchBot layout (TrajectoryK/*.npy): round trip, the reference's angle
conventions, clear errors naming the file, --skip-bad, and the dataset CLI."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from pinchbot.cli import main
from pinchbot.data.legacy import (
    LegacyFormatError,
    apply_reference_conventions,
    export_legacy,
    import_legacy,
    read_legacy_trajectory,
)
from pinchbot.data.store import EpisodeStore, read_episodes
from pinchbot.data.synthetic import synthetic_episode

N = 2048


def sim_episodes():
    """Simulator episodes when the clay world exists, synthetic ones otherwise."""
    try:
        from pinchbot.sim.demonstrator import demonstrate
    except ImportError:
        return [synthetic_episode(n, n_points=N, seed=i) for i, n in enumerate((21, 24))]
    return [demonstrate(height_m=0.06, diameter_m=0.10, seed=3)]


@pytest.fixture(scope="module")
def legacy_dir(tmp_path_factory):
    eps = sim_episodes()
    eps[0].actions[2, 3] = 47.5  # an Rx above 45 deg, like the real data's 49.3
    root = tmp_path_factory.mktemp("legacy")
    export_legacy(eps, root / "src")
    return root / "src", eps


def test_legacy_folder_from_simulator_episodes_imports_to_the_same_arrays(tmp_path, legacy_dir):
    src, eps = legacy_dir
    reports = import_legacy(src, tmp_path / "out.zarr", log=None)
    back = read_episodes(tmp_path / "out.zarr")
    assert [r["actions"] for r in reports] == [ep.length for ep in eps]
    for a, b in zip(eps, back):
        assert np.array_equal(a.clouds, b.clouds)
        assert np.array_equal(a.actions, b.actions)
        assert (b.initial_height_m, b.goal_diameter_m, b.source) == (
            a.initial_height_m,
            a.goal_diameter_m,
            a.source,
        )
    assert reports[0]["rx_changed"] == 1  # the exported Rx - 360 went through the one Rx step


def test_reference_angle_conventions_are_applied_once():
    raw = np.zeros((6, 7))
    # Rz sequence: >225 -> -360; [-135, -117) -> -117; < -120 -> +360; > 207 -> 207 (in this order)
    raw[:, 5] = [230.0, -130.0, -150.0, 210.0, 100.0, -117.0]
    # Rx: one step only (< -45 -> +360, else > 45 -> -360)
    raw[:, 3] = [-310.7, 49.3, -50.0, 10.0, 45.0, -45.0]
    out = apply_reference_conventions(raw)
    assert np.allclose(out[:, 5], [-117.0, -117.0, 207.0, 207.0, 100.0, -117.0])
    assert np.allclose(out[:, 3], [49.3, 49.3 - 360.0, 310.0, 10.0, 45.0, -45.0])


def copy_traj(src, dst):
    shutil.copytree(src, dst)
    return dst


def test_missing_file_or_gap_is_an_error_naming_the_file(tmp_path, legacy_dir):
    src, _ = legacy_dir
    t = copy_traj(src / "Trajectory0", tmp_path / "Trajectory0")
    (t / "unnormalized_pointcloud5.npy").unlink()
    with pytest.raises(LegacyFormatError, match=r"Trajectory0.*gap.*J = \[5\]"):
        read_legacy_trajectory(t)
    t2 = copy_traj(src / "Trajectory0", tmp_path / "T2" / "Trajectory0")
    n = len(list(t2.glob("action7d_unnormalized*.npy")))
    (t2 / f"unnormalized_pointcloud{n}.npy").unlink()  # the final cloud is missing
    with pytest.raises(LegacyFormatError, match="one cloud more than actions"):
        read_legacy_trajectory(t2)


def test_wrong_shape_and_nan_are_errors_naming_the_file(tmp_path, legacy_dir):
    src, _ = legacy_dir
    t = copy_traj(src / "Trajectory0", tmp_path / "Trajectory0")
    np.save(t / "unnormalized_pointcloud3.npy", np.zeros((2000, 3), np.float32))
    with pytest.raises(LegacyFormatError, match=r"unnormalized_pointcloud3\.npy.*\(2000, 3\)"):
        read_legacy_trajectory(t)
    t = copy_traj(src / "Trajectory0", tmp_path / "b" / "Trajectory0")
    a = np.load(t / "action7d_unnormalized4.npy")
    a[2] = np.nan
    np.save(t / "action7d_unnormalized4.npy", a)
    with pytest.raises(LegacyFormatError, match=r"action7d_unnormalized4\.npy.*NaN"):
        read_legacy_trajectory(t)
    t = copy_traj(src / "Trajectory0", tmp_path / "c" / "Trajectory0")
    (t / "action7d_unnormalized1.npy").write_bytes(b"not a numpy file")
    with pytest.raises(LegacyFormatError, match=r"action7d_unnormalized1\.npy"):
        read_legacy_trajectory(t)


def test_skip_bad_turns_an_error_into_a_warning_and_skips_that_trajectory(tmp_path):
    src = export_legacy([synthetic_episode(21, n_points=64, seed=k) for k in range(3)], tmp_path / "src")
    cloud = np.load(src / "Trajectory1" / "unnormalized_pointcloud2.npy")
    cloud[0, 0] = np.nan
    np.save(src / "Trajectory1" / "unnormalized_pointcloud2.npy", cloud)
    with pytest.raises(LegacyFormatError, match="Trajectory1"):
        import_legacy(src, tmp_path / "a.zarr", n_points=64, log=None)
    assert not (tmp_path / "a.zarr").exists()
    with pytest.warns(UserWarning, match="skipping Trajectory1"):
        reports = import_legacy(src, tmp_path / "b.zarr", skip_bad=True, n_points=64, log=None)
    assert [("skipped" in r) for r in reports] == [False, True, False]
    assert len(EpisodeStore(tmp_path / "b.zarr")) == 2


def test_cli_import_legacy_then_dataset_info_and_show(tmp_path, capsys):
    src = export_legacy(
        [synthetic_episode(21, n_points=128, seed=k) for k in range(2)], tmp_path / "src", with_meta=False
    )
    out = tmp_path / "real.zarr"
    assert main(["import-legacy", str(src), "--out", str(out), "--n-points", "128"]) == 0
    text = capsys.readouterr().out
    assert "Trajectory0: 21 actions, 22 clouds x 128 points" in text and "Trajectory1" in text
    assert main(["dataset", "info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["episodes"] == 2 and info["lengths"] == [21, 21] and info["sources"] == {"real": 2}
    assert 0.05 < info["goal_diameter_m"][0] < 0.15  # measured on the final cloud without meta
    png = tmp_path / "ep.png"
    assert main(["dataset", "show", str(out), "--episode", "1", "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["dataset", "show", str(out), "--episode", "5"]) == 2
    assert "out of range" in capsys.readouterr().err
    assert main(["import-legacy", str(tmp_path / "nowhere"), "--out", str(tmp_path / "x.zarr")]) == 2
