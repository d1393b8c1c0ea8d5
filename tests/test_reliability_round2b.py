"""Issue 32, round two, the rest: cases 10 (silent acceptances), 11 (the steering env worker dies with its
parent), 14 (a missing extra through the real entry point) and 16 (messages). One tiny trained policy
for the module; real processes where the case is about processes or imports."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from processes import sigkill_and_survivors

from pinchbot.cli import main
from pinchbot.data.synthetic import synthetic_episode

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A 4-step PointNet policy trained on an oracle store (run.json names it)."""
    from tiny_configs import tiny_oracle_run

    return tiny_oracle_run(tmp_path_factory.mktemp("policy"))


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


# -- case 10: a policy's observation mode, record's settings, a goal of one point -------------------------
def test_a_policy_run_on_another_observation_mode_than_it_was_trained_on_is_refused_naming_both(
    tiny_run, tmp_path, capsys
):
    from pinchbot.perception.rig import DEFAULT_RIG_PATH
    from pinchbot.policy.run_dir import check_observation, training_observation

    # Recorded at training (run.json), so the check holds after the training store has moved.
    assert json.loads((tiny_run / "run.json").read_text())["observation"] == "oracle"
    assert training_observation(tiny_run) == "oracle"
    ev = tmp_path / "ev"
    assert main(["eval", "--policy", str(tiny_run), "--out", str(ev), "--observation", "cameras"]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "trained on oracle observations, not cameras" in line and "--allow-other-observation" in line
    assert not ev.exists()  # refused before any work
    run = ["run", "--robot", "sim", "--policy", str(tiny_run), "--goal", "9", "--out", str(tmp_path / "r")]
    assert main([*run, "--rig", str(DEFAULT_RIG_PATH)]) == 2  # the simulator seen through the cameras
    assert "trained on oracle observations, not cameras" in _one_line(capsys.readouterr().err)
    said = check_observation(tiny_run, "cameras", allow=True)  # the flag: a warning line naming both
    assert said.startswith("warning:") and "oracle" in said and "cameras" in said
    info = json.loads((tiny_run / "run.json").read_text())
    camera_run = tmp_path / "camera_run"
    camera_run.mkdir()
    (camera_run / "run.json").write_text(json.dumps({**info, "observation": "cameras"}))  # recorded wins
    with pytest.raises(ValueError, match="trained on cameras observations, not oracle"):
        check_observation(camera_run, "oracle")
    assert check_observation(camera_run, "cameras") is None


def test_record_again_with_other_settings_says_which_and_a_one_point_goal_is_refused(
    tiny_run, tmp_path, capsys
):
    out = tmp_path / "rec.zarr"
    rec = ["record", "--robot", "sim", "--hand", "scripted", "--out", str(out), "--max-pinches", "1"]
    assert main([*rec, "--diameter", "10"]) == 0
    capsys.readouterr()
    assert main([*rec, "--diameter", "10"]) == 0  # the same settings: says there is nothing to do
    assert "already holds 1 episode(s) of these settings" in capsys.readouterr().out
    assert main([*rec, "--diameter", "9", "--height-cm", "7"]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "other settings" in line and "diameter_m: 0.1 -> 0.09" in line and "height_m" in line, line
    rig = tmp_path / "rig.yaml"  # (case 10's board lift: refused before any image or rig is read)
    calibrate = ["calibrate", str(tmp_path / "none.png"), "--rig", str(rig), "--camera", "fixed_1"]
    assert main([*calibrate, "--board-lift-mm", "-500"]) == 2
    assert "--board-lift-mm must be within 0-500 mm" in _one_line(capsys.readouterr().err)
    goal = tmp_path / "one.npy"
    np.save(goal, np.array([[0.6, 0.0, 0.03]]))
    run = [
        "run",
        "--robot",
        "sim",
        "--policy",
        str(tiny_run),
        "--goal",
        str(goal),
        "--out",
        str(tmp_path / "r"),
    ]
    assert main(run) == 2
    line = _one_line(capsys.readouterr().err)
    assert str(goal) in line and "1 point(s)" in line and "at least 64" in line


# -- case 11: the steering env worker dies with its parent -------------------------------------------------
def test_a_sigkilled_steer_process_leaves_no_env_worker(tmp_path):
    psutil = pytest.importorskip("psutil")
    pytest.importorskip("stable_baselines3")
    marker = tmp_path / "worker_started"
    # The env factory stands for a long env step: the worker is busy (not waiting on its pipe) when the
    # parent dies. It lives in a module of its own: spawned workers import it by name.
    (tmp_path / "slow_env.py").write_text(
        f"import time\nfrom pathlib import Path\n\ndef make():\n    Path({str(marker)!r}).touch()\n"
        "    time.sleep(60)\n"
    )
    script = (
        "import slow_env\nfrom pinchbot.steer.vec import worker_vec_env\nworker_vec_env([slow_env.make])\n"
    )
    env = {**ENV, "PYTHONPATH": f"{REPO}{os.pathsep}{tmp_path}"}
    proc = subprocess.Popen([sys.executable, "-c", script], env=env)
    children = []
    try:
        deadline = time.time() + 90
        while not marker.exists() and proc.poll() is None and time.time() < deadline:
            time.sleep(0.1)
        assert marker.exists(), "the env worker never started"
        children = psutil.Process(proc.pid).children(recursive=True)
        assert children
    finally:
        assert not sigkill_and_survivors(proc, children, wait_s=5)


# -- case 14: a missing extra through the real entry point -------------------------------------------------
_BLOCKED = """
import sys
from pinchbot.cli import main
for module, args in {cases!r}:
    saved = sys.modules.get(module)
    sys.modules[module] = None  # `import module` now raises ImportError, as without the extra
    print("rc", main(args), flush=True)
    print("--", file=sys.stderr, flush=True)
    sys.modules.pop(module)
    if saved is not None:
        sys.modules[module] = saved
"""


def test_a_missing_extra_is_one_line_exit_2_through_the_command_line(tiny_run, tmp_path):
    steer = ["steer", "--policy", str(tiny_run), "--out", str(tmp_path / "st"), "--steps", "2"]
    ev = ["eval", "--policy", "demonstrator", "--out", str(tmp_path / "ev"), "--executor", "ray"]
    cases = [
        ("stable_baselines3", steer),
        ("onnxruntime", steer),
        ("ray", [*ev, "--runs", "1", "--goals", "9"]),
    ]
    r = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(_BLOCKED.format(cases=cases))],
        env=ENV,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["rc", "2"] * 3, (r.stdout, r.stderr)
    errs = r.stderr.split("--\n")[:3]
    for err, needle in zip(errs, ("Stable-Baselines3", "onnxruntime", "Ray"), strict=True):
        line = _one_line(err)
        assert needle in line and "pip install 'pinchbot[" in line, line
    assert not (tmp_path / "st").exists() and not (tmp_path / "ev").exists()


# -- case 16: messages ------------------------------------------------------------------------------------
def test_messages_overrides_after_options_refusals_inputs_first_and_no_raw_warnings(
    tiny_run, tmp_path, capsys
):
    from pinchbot.cli import _parse, build_parser
    from pinchbot.data.legacy import export_legacy
    from pinchbot.perception.pipeline import PerceptionWarning, perception_warnings_as_lines

    # an override after an option is an override; a stray word is the sub-command's error, not the top's
    parser = build_parser()
    args = _parse(parser, ["eval", "--policy", "demonstrator", "runs=1", "--out", "x", "goals_cm=[9]"])
    assert args.overrides == ["runs=1", "goals_cm=[9]"]
    with pytest.raises(SystemExit):
        _parse(parser, ["eval", "--policy", "demonstrator", "--out", "x", "--bogus"])
    err = capsys.readouterr().err
    assert "pinchbot eval: error: unrecognized arguments: --bogus" in err and "COMMAND ..." not in err
    # a motion the settings refuse: fix the config, not "run the same command to resume"; then the fixed
    # command runs in the same folder (nothing ran under the refused settings)
    out = tmp_path / "r"
    run = ["run", "--robot", "sim", "--policy", str(tiny_run), "--goal", "9", "--out", str(out)]
    run += ["--max-actions", "1", "--goal-cache", str(tmp_path / "goals")]
    assert main([*run, "safety.box_high_m=[0.31,0.35,0.6]"]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "observe refused" in line and "fix the robot config" in line and "resume" not in line, line
    assert main(run) == 0
    capsys.readouterr()
    # steer-compare and demo --update-readme check their inputs before any work
    cmp_out, demo_out = tmp_path / "cmp", tmp_path / "demo"
    for args, word in (
        (["steer-compare", "--policy", str(tiny_run), "--runs", "0", "--out", str(cmp_out)], "--runs"),
        (["steer-compare", "--policy", str(tiny_run), "--goals", "20", "--out", str(cmp_out)], "20 cm"),
        (
            ["steer-compare", "--policy", str(tiny_run), "--steered", "a/x", "b/x", "--out", str(cmp_out)],
            "'x'",
        ),
        (["demo", "--quick", "--out", str(demo_out), "--update-readme", str(tmp_path / "NO.md")], "NO.md"),
    ):
        assert main(args) == 2, args
        assert word in _one_line(capsys.readouterr().err)
    (tmp_path / "README.md").write_text("# no block\n")
    assert (
        main(["demo", "--quick", "--out", str(demo_out), "--update-readme", str(tmp_path / "README.md")]) == 2
    )
    assert "no demo-result block" in _one_line(capsys.readouterr().err)
    assert not cmp_out.exists() and not demo_out.exists()
    # import-legacy --skip-bad: its SKIPPED line, no Python warning beside it
    src = export_legacy([synthetic_episode(3, n_points=64, seed=k) for k in range(2)], tmp_path / "src")
    cloud = np.load(src / "Trajectory1" / "unnormalized_pointcloud2.npy")
    cloud[0, 0] = np.nan
    np.save(src / "Trajectory1" / "unnormalized_pointcloud2.npy", cloud)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a raw warning would end the command here
        assert (
            main(
                [
                    "import-legacy",
                    str(src),
                    "--out",
                    str(tmp_path / "l.zarr"),
                    "--skip-bad",
                    "--n-points",
                    "64",
                ]
            )
            == 0
        )
    assert "Trajectory1: SKIPPED" in capsys.readouterr().out
    # a camera evaluation's perception warnings: one clean line per distinct message
    lines = []

    class Stream:
        def write(self, s):
            lines.extend(x for x in s.splitlines() if x)

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with perception_warnings_as_lines("goal090mm_run0: ", Stream()):
            for _ in range(3):
                warnings.warn("camera 'fixed_1': sees no clay", PerceptionWarning, stacklevel=1)
    assert lines == ["warning: goal090mm_run0: camera 'fixed_1': sees no clay (3 observations)"]
