"""Rig files and bad input: every problem gets one clear message that names the camera."""

import numpy as np
import pytest
import yaml

from pinchbot.perception.frames import CameraFrame
from pinchbot.perception.pipeline import PerceptionWarning, fuse
from pinchbot.perception.rig import (
    DEFAULT_RIG_PATH,
    default_rig,
    load_rig,
    look_at,
    make_default_rig,
    rig_to_dict,
    save_rig,
)
from pinchbot.sim.cameras import NoiseModel, SimCameras
from pinchbot.sim.world import ClayWorld

RIG = default_rig()


@pytest.fixture(scope="module")
def frames():
    world = ClayWorld()
    world.reset(0.06, seed=0)
    return SimCameras(RIG, noise=NoiseModel.perfect()).capture(world)


def test_default_rig_file_is_the_computed_geometry_and_round_trips(tmp_path):
    made, packaged = make_default_rig(), default_rig()
    assert [c.name for c in packaged.cameras] == ["fixed_0", "fixed_1", "fixed_2", "fixed_3", "wrist"]
    for a, b in zip(made.cameras, packaged.cameras):
        pose = "T_base_cam" if a.mount == "fixed" else "T_ee_cam"
        np.testing.assert_allclose(getattr(a, pose), getattr(b, pose), atol=1e-8)
    path = save_rig(packaged, tmp_path / "rig.yaml")
    assert rig_to_dict(load_rig(path)) == rig_to_dict(packaged)
    assert DEFAULT_RIG_PATH.exists()


def _write(tmp_path, data):
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d["cameras"][2].pop("fx"), r"camera 2 \('fixed_2'\): missing key\(s\) \['fx'\]"),
        (lambda d: d["cameras"][4].pop("T_ee_cam"), r"'wrist'.*needs T_ee_cam"),
        (
            lambda d: d["cameras"][1].update(T_base_cam=[[1, 0], [0, 1]]),
            r"'fixed_1'.*T_base_cam must be a finite 4x4",
        ),
        (
            lambda d: d["cameras"][1].update(T_base_cam=(2 * np.eye(4)).tolist()),
            r"'fixed_1'.*not a rigid transform",
        ),
        (lambda d: d["cameras"][0].update(mount="ceiling"), r"'fixed_0'.*mount must be"),
        (lambda d: d["cameras"][0].update(fov=60), r"'fixed_0'.*unknown key\(s\) \['fov'\]"),
        (lambda d: d["cameras"][3].update(name="fixed_0"), r"camera names must be unique"),
        (lambda d: d["cameras"].__setitem__(1, "fixed_1"), r"camera 1: must be a mapping"),
        (lambda d: d.update(cameras=[]), r"'cameras' must be a non-empty list"),
        (lambda d: d.update(crop_min_m=[0, 0]), r"crop_min_m must be a list of 3 numbers"),
        (lambda d: d.update(hsv=1), r"unknown key\(s\) \['hsv'\]"),
    ],
)
def test_a_malformed_rig_file_is_refused_naming_the_camera(tmp_path, edit, message):
    data = rig_to_dict(RIG)
    edit(data)
    with pytest.raises(ValueError, match=message):
        load_rig(_write(tmp_path, data))


def test_missing_and_unparsable_rig_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such rig file"):
        load_rig(tmp_path / "nope.yaml")
    (tmp_path / "bad.yaml").write_text("cameras: [\n")
    with pytest.raises(ValueError, match="not valid YAML"):
        load_rig(tmp_path / "bad.yaml")


def test_a_camera_that_sees_no_clay_warns_by_name(frames):
    eye = RIG.camera("fixed_1").T_base_cam[:3, 3]
    rig = load_rig(DEFAULT_RIG_PATH)
    rig.cameras[1].T_base_cam = look_at(eye, eye + [0.0, 0.5, -0.2])  # looks away from the stage
    world = ClayWorld()
    world.reset(0.06, seed=0)
    shots = SimCameras(rig, noise=NoiseModel.perfect()).capture(world)
    with pytest.warns(PerceptionWarning, match="camera 'fixed_1': sees no clay"):
        cloud = fuse(shots, rig)
    assert cloud.shape == (2048, 3)


@pytest.mark.parametrize("missing", [0.0, np.nan])
def test_zero_or_nan_depth_is_missing_and_a_blind_camera_warns(frames, missing):
    shots = list(frames)
    depth = shots[2].depth_m.copy()
    depth[::2] = missing  # half the rows missing: still fused
    shots[2] = CameraFrame("fixed_2", shots[2].rgb, depth, shots[2].intrinsics)
    assert np.isfinite(fuse(shots, RIG)).all()
    shots[3] = CameraFrame("fixed_3", shots[3].rgb, np.full_like(depth, missing), shots[3].intrinsics)
    with pytest.warns(PerceptionWarning, match="camera 'fixed_3': no valid depth"):
        assert fuse(shots, RIG).shape == (2048, 3)
    blind = [
        CameraFrame(f.camera, f.rgb, np.full_like(depth, missing), f.intrinsics, f.T_base_ee) for f in frames
    ]
    with pytest.warns(PerceptionWarning), pytest.raises(ValueError, match="no camera saw any clay"):
        fuse(blind, RIG)


def test_bad_frames_get_one_sentence_naming_the_camera(frames):
    f = frames[0]
    with pytest.raises(ValueError, match="camera 'fixed_0': empty frame"):
        CameraFrame("fixed_0", np.zeros((0, 0, 3), np.uint8), np.zeros((0, 0), np.float32), f.intrinsics)
    with pytest.raises(ValueError, match="camera 'fixed_0': depth shape"):
        CameraFrame("fixed_0", f.rgb, f.depth_m[:10], f.intrinsics)
    with pytest.raises(ValueError, match="camera 'fixed_0': rgb must be uint8"):
        CameraFrame("fixed_0", f.rgb.astype(float), f.depth_m, f.intrinsics)
    with pytest.raises(ValueError, match="camera 'side_9' is not in the rig"):
        fuse([CameraFrame("side_9", f.rgb, f.depth_m, f.intrinsics)], RIG)
    wrist = frames[-1]
    with pytest.raises(ValueError, match="camera 'wrist': a wrist frame needs T_base_ee"):
        fuse([CameraFrame("wrist", wrist.rgb, wrist.depth_m, wrist.intrinsics)], RIG)
    small = CameraFrame("fixed_0", f.rgb[:240, :320], f.depth_m[:240, :320], (615.0, 615.0, 160.0, 120.0))
    with pytest.raises(ValueError, match="camera 'fixed_0': frame is 320x240, the rig says 640x480"):
        fuse([small], RIG)
    with pytest.raises(ValueError, match="no camera frames"):
        fuse([], RIG)
