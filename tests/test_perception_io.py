"""Recorded frames and `pinchbot perceive`, RealSense frames, ChArUco calibration, the Rerun viewer."""

import importlib.util

import numpy as np
import pytest
from PIL import Image

from pinchbot.cli import main
from pinchbot.metrics import chamfer_distance
from pinchbot.perception.calibration import BoardSpec, board_on_stage, render_board_view
from pinchbot.perception.pipeline import fuse, rotation_angle_deg
from pinchbot.perception.recording import FrameRecorder, Recording
from pinchbot.perception.rig import default_rig, load_rig, save_rig
from pinchbot.sim.cameras import SimCameras, random_pose_error
from pinchbot.sim.world import ClayWorld
from pinchbot.utils.io import load_cloud

RIG = default_rig()


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """Two simulated observations (a cylinder, then after one pinch) written as a recorded-frames folder."""
    path = tmp_path_factory.mktemp("rec") / "frames"
    world = ClayWorld()
    world.reset(0.06, seed=0)
    cams = SimCameras(RIG, seed=0)
    rec = FrameRecorder(path, RIG)
    shots = [cams.capture(world)]
    rec.add(shots[0])
    world.pinch([0.655, -0.005, 0.105, 0.0, 0.0, 90.0, 0.012])
    shots.append(cams.capture(world))
    rec.add(shots[1])
    return path, shots


def test_perceive_replays_a_simulated_recording(recording, tmp_path, capsys):
    path, shots = recording
    rec = Recording(path)
    assert len(rec) == 2 and [f.camera for f in rec.frames(1)] == [c.name for c in RIG.cameras]
    back = rec.frames(1)[4]
    np.testing.assert_array_equal(back.rgb, shots[1][4].rgb)
    np.testing.assert_allclose(back.depth_m, shots[1][4].depth_m, atol=1e-6)
    np.testing.assert_allclose(back.T_base_ee, shots[1][4].T_base_ee)
    assert main(["perceive", str(path), "--index", "1", "--out", str(tmp_path / "cloud.ply")]) == 0
    cloud = load_cloud(tmp_path / "cloud.ply")
    assert cloud.shape == (2048, 3)
    np.testing.assert_allclose(cloud, fuse(rec.frames(1), RIG), atol=1e-6)
    assert chamfer_distance(cloud, fuse(shots[1], RIG)) < 0.0005  # the recording keeps what the cameras saw
    assert (
        main(
            [
                "perceive",
                str(path),
                "--all",
                "--rig",
                str(path / "rig.yaml"),
                "--out",
                str(tmp_path / "c.npy"),
            ]
        )
        == 0
    )
    assert np.load(tmp_path / "c_000001.npy").shape == (2048, 3)
    assert "observation 1: 2048 points" in capsys.readouterr().out


def test_perceive_errors_are_one_line(tmp_path, capsys):
    assert main(["perceive", str(tmp_path), "--out", str(tmp_path / "c.ply")]) == 2
    assert "not a recorded-frames folder" in capsys.readouterr().err
    assert main(["perceive", str(tmp_path / "nope"), "--out", str(tmp_path / "c.ply")]) == 2
    assert "no such frames folder" in capsys.readouterr().err


def test_a_recording_is_not_overwritten_by_accident(recording):
    with pytest.raises(ValueError, match="already holds a recording"):
        FrameRecorder(recording[0], RIG)


def test_realsense_frames_convert_from_raw_arrays_and_the_missing_extra_is_named(recording):
    from pinchbot.perception.realsense import RealSenseSource, frame_from_arrays

    shots = recording[1][0]
    raw = [
        frame_from_arrays(
            RIG.camera(f.camera),
            f.rgb[..., ::-1].copy(),  # a RealSense colour stream in BGR
            np.rint(f.depth_m / 0.001).astype(np.uint16),  # z16 at the D415's default 1 mm unit
            0.001,
            T_base_ee=f.T_base_ee,
            bgr=True,
        )
        for f in shots
    ]
    np.testing.assert_array_equal(raw[0].rgb, shots[0].rgb)
    assert chamfer_distance(fuse(raw, RIG), fuse(shots, RIG)) < 0.0005
    with pytest.raises(ValueError, match="camera 'wrist': a wrist camera frame needs T_base_ee"):
        frame_from_arrays(RIG.wrist, shots[4].rgb, np.zeros((480, 640), np.uint16), 0.001)
    if importlib.util.find_spec("pyrealsense2") is None:
        with pytest.raises(ImportError, match=r"pinchbot\[realsense\]"):
            RealSenseSource(RIG)


def test_calibrate_recovers_a_camera_pose_from_simulated_charuco_views(tmp_path, capsys):
    pytest.importorskip("cv2")
    board = BoardSpec()
    spec = RIG.camera("fixed_2")
    true_pose = spec.T_base_cam @ random_pose_error(np.random.default_rng(0), 0.01, 2.0)  # 1 cm / 2 deg off
    # Two images of the board flat on the stage, the second with sensor noise.
    img = render_board_view(board, board_on_stage(board), true_pose, spec.K)
    noisy = np.clip(img + np.random.default_rng(1).normal(0, 4, img.shape), 0, 255).astype(np.uint8)
    paths = [tmp_path / "view0.png", tmp_path / "view1.png"]
    for path, im in zip(paths, (img, noisy)):
        Image.fromarray(im).save(path)
    rig_path = save_rig(RIG, tmp_path / "rig.yaml")
    assert main(["calibrate", *map(str, paths), "--rig", str(rig_path), "--camera", "fixed_2"]) == 0
    assert "corners" in capsys.readouterr().out
    got = load_rig(rig_path).camera("fixed_2").T_base_cam
    err = np.linalg.inv(true_pose) @ got
    assert np.linalg.norm(err[:3, 3]) < 0.003 and rotation_angle_deg(err) < 0.3
    assert (
        load_rig(rig_path).camera("fixed_0").T_base_cam.tolist() == RIG.camera("fixed_0").T_base_cam.tolist()
    )
    blank = tmp_path / "blank.png"
    Image.fromarray(np.full((480, 640), 90, np.uint8)).save(blank)
    assert main(["calibrate", str(blank), "--rig", str(rig_path), "--camera", "fixed_2"]) == 2
    assert "found in none of the 1 image" in capsys.readouterr().err
    assert main(["calibrate", str(blank), "--rig", str(rig_path), "--camera", "wrist"]) == 2


def test_view_writes_a_rerun_file_and_pngs(recording, tmp_path):
    pytest.importorskip("rerun")
    out = tmp_path / "view.rrd"
    assert main(["view", str(recording[0]), "--out", str(out), "--png", str(tmp_path / "png")]) == 0
    assert out.stat().st_size > 100_000 and out.read_bytes()[:4] == b"RRF2"
    assert sorted(p.name for p in (tmp_path / "png").iterdir()) == [
        "observation_000.png",
        "observation_001.png",
    ]
