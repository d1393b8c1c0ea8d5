"""Kinesthetic recording into the training store (killed mid-episode, resumed), a policy trained on it,
and `pinchbot run --robot sim` giving exactly the episode `pinchbot eval` gives; Ctrl-C and robot
errors stop the robot and leave a resumable record."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from tiny_configs import CLOSED_LOOP_POLICY

from pinchbot.cli import main
from pinchbot.control.projection import ProjectionConfig
from pinchbot.control.rollout import RolloutConfig
from pinchbot.data.store import EpisodeStore
from pinchbot.eval import eval_dir
from pinchbot.frames import HOME_ACTION
from pinchbot.robot.config import load_robot_config
from pinchbot.robot.interface import RobotError
from pinchbot.robot.record import journal_root, read_recording
from pinchbot.robot.run import EpisodeSpec, run_on_robot
from pinchbot.robot.sim_backend import SimRobot
from pinchbot.robot.sources import SimOracleSource
from pinchbot.sim.demonstrator import demonstrate

HEIGHT, DIAMETER, PINCHES = 0.06, 0.09, 5
VOLATILE = ("wall_time_s", "planning_time_s", "execution_time_s")


def _strip(obj):
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if k not in VOLATILE}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj


@pytest.fixture(scope="module")
def demos():
    """What the scripted hand plays: the demonstrator's episodes with seeds 0 and 1."""
    return [demonstrate(HEIGHT, DIAMETER, seed=s) for s in (0, 1)]


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """`pinchbot record --robot sim` with a scripted hand, SIGKILLed during its second episode."""
    out = tmp_path_factory.mktemp("record") / "demos.zarr"
    cmd = [sys.executable, "-m", "pinchbot.cli", "record", "--robot", "sim", "--hand", "scripted"]
    cmd += ["--out", str(out), "--episodes", "2", "--max-pinches", str(PINCHES), "--diameter", "9"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    second = journal_root(out) / "ep001"
    try:
        deadline = time.time() + 240
        while time.time() < deadline and len(list(second.glob("step_*.json"))) < 2:
            time.sleep(0.02)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    killed = {"store": EpisodeStore(out).episodes(), "recording": read_recording(out)}
    subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return out, killed


def test_a_killed_recording_keeps_every_completed_pinch_readable(recording, demos):
    _, killed = recording
    assert len(killed["store"]) == 1  # the first episode was ended and stored
    ended, pending = killed["recording"]
    assert len(ended) == 1 and pending is not None and 2 <= pending.length < PINCHES
    # every completed pinch of the unfinished episode: its action and the cloud after it
    t = pending.length
    np.testing.assert_array_equal(pending.actions, demos[1].actions[:t])
    np.testing.assert_array_equal(pending.clouds, demos[1].clouds[: t + 1])


def test_a_scripted_recording_is_the_demonstration_it_plays_and_resumes_exactly(recording, demos):
    out, _ = recording
    store = EpisodeStore(out)
    assert len(store) == 2 and store.summary()["sources"] == {"sim": 2}
    for k, demo in enumerate(demos):
        ep = store.episode(k)
        np.testing.assert_array_equal(ep.actions, demo.actions[:PINCHES])
        np.testing.assert_array_equal(ep.clouds, demo.clouds[: PINCHES + 1])  # the resumed one too
        assert ep.initial_height_m == HEIGHT and ep.info["complete"]


@pytest.fixture(scope="module")
def tiny_policy(recording, tmp_path_factory):
    """A few training steps on the recorded store: `pinchbot train` takes it as it is."""
    from pinchbot.config import load_config
    from pinchbot.policy.train import TrainConfig, train_policy

    cfg = load_config(TrainConfig, None, CLOSED_LOOP_POLICY)
    return train_policy(cfg, str(recording[0]), tmp_path_factory.mktemp("policy") / "run", progress=False)


def test_pinchbot_run_on_the_simulator_gives_exactly_the_evaluation_episode(tiny_policy, tmp_path):
    import torch

    from pinchbot.eval.runner import EvalConfig, evaluate

    cache = tmp_path / "goals"
    cfg = EvalConfig(goals_cm=(9.0,), runs=1, heights_m=(HEIGHT,), rollout=RolloutConfig(max_actions=3))
    (ev,) = evaluate(tiny_policy, tmp_path / "eval", cfg, cache_dir=cache, progress=False)
    threads = torch.get_num_threads()
    try:
        args = [
            "run",
            "--robot",
            "sim",
            "--policy",
            str(tiny_policy),
            "--goal",
            "9",
            "--height",
            str(HEIGHT * 100),
        ]
        args += ["--max-actions", "3", "--out", str(tmp_path / "run"), "--goal-cache", str(cache)]
        assert main(args) == 0
    finally:
        torch.set_num_threads(threads)
    name = "goal090mm_run0"
    run = json.loads((tmp_path / "run" / "episodes" / f"{name}.json").read_text())
    assert ev["n_actions"] >= 1
    assert _strip({k: run[k] for k in ev if k != "clouds_file"}) == _strip(
        {k: v for k, v in ev.items() if k != "clouds_file"}
    )
    with (
        np.load(tmp_path / "eval" / "episodes" / f"{name}.npz") as a,
        np.load(tmp_path / "run" / "episodes" / f"{name}.npz") as b,
    ):
        np.testing.assert_array_equal(a["clouds"], b["clouds"])
        np.testing.assert_array_equal(a["goal"], b["goal"])
    assert len(run["pinches"]) == run["n_actions"] and all(p["safety"]["ok"] for p in run["pinches"])


class NextPinch:
    """A stateless closed-loop stand-in for a policy: the action after the one just executed."""

    def __init__(self, actions):
        self.actions = np.concatenate([actions, -np.ones((len(actions), 1))], axis=1)
        self.actions[-1, 7] = 1.0

    def reset(self):
        pass

    def select_action(self, obs):
        prev = obs["agent_pos"][:7]
        if np.allclose(prev, HOME_ACTION[:7]):
            return self.actions[0].copy()
        k = int(np.argmin(np.abs(self.actions[:, :7] - prev).sum(axis=1)))
        return self.actions[min(k + 1, len(self.actions) - 1)].copy()


class FaultyArm(SimRobot):
    """The simulator, raising ``fault`` once during the approach of pinch ``at`` (Ctrl-C, a reflex...)."""

    def __init__(self, cfg, at, fault):
        super().__init__(cfg)
        self.at, self.fault = at, fault

    def execute(self, waypoints, on_segment=None):
        def hook(i, w):
            if on_segment is not None:
                on_segment(i, w)
            if self.fault is not None and w.phase == "approach" and self.world.n_pinches == self.at:
                fault, self.fault = self.fault, None
                raise fault

        super().execute(waypoints, hook)


@pytest.mark.parametrize("fault", [KeyboardInterrupt(), RobotError("cartesian reflex")])
def test_an_interrupted_run_stops_opens_and_resumes_from_the_last_executed_pinch(fault, demos, tmp_path):
    demo = demos[0]
    robot = FaultyArm(load_robot_config("robot-sim"), at=2, fault=fault)
    spec = EpisodeSpec("ep", demo.clouds[-1], HEIGHT, env_seed=0, policy_seed=0)
    policy = NextPinch(demo.actions[:PINCHES])
    cfg = RolloutConfig(projection=ProjectionConfig(enabled=False))
    with pytest.raises(type(fault)):
        run_on_robot(robot, SimOracleSource(), policy, spec, tmp_path, eval_dir, cfg)
    assert robot.n_stops == 1 and robot.state().gap_m == 0.04 and robot.world.n_pinches == 2
    partial = json.loads((tmp_path / "episodes" / "ep.partial.json").read_text())
    assert partial["complete"] is False and partial["n_actions"] == 2
    assert partial["interrupted"][0]["phase"] == "approach" and partial["interrupted"][0]["step"] == 2
    rec = run_on_robot(
        robot, SimOracleSource(), policy, spec, tmp_path, eval_dir, cfg
    )  # the same command again
    assert rec["complete"] and rec["resumed_at"] == [2] and rec["n_actions"] == PINCHES
    np.testing.assert_allclose(
        np.array([s["action"] for s in rec["steps"]])[:, :7], demo.actions[:PINCHES], atol=1e-6
    )
    assert not (tmp_path / "episodes" / "ep.partial.json").exists()
    with np.load(tmp_path / "episodes" / "ep.npz") as z:
        np.testing.assert_array_equal(z["clouds"], demo.clouds[: PINCHES + 1])  # as if never interrupted


def test_the_keyboard_prompt_records_typed_pinches_and_undo_restores_the_clay(
    tmp_path, monkeypatch, capsys, demos
):
    import io

    first, second = (" ".join(repr(float(v)) for v in a) for a in demos[0].actions[:2])
    # start; a wrong key; pinch (a wrong pose first); a stray pinch, undone; the second pinch; end; abort
    typed = ["n", "x", "n", "0.6 0.0", first, "n", first, "u", "n", second, "e", "a"]
    monkeypatch.setattr(sys, "stdin", io.StringIO("\n".join(typed) + "\n"))
    out = tmp_path / "typed.zarr"
    assert main(["record", "--robot", "sim", "--out", str(out), "--height", str(HEIGHT * 100)]) == 0
    ep = EpisodeStore(out).episode(0)
    np.testing.assert_array_equal(ep.actions, demos[0].actions[:2])
    np.testing.assert_array_equal(ep.clouds, demos[0].clouds[:3])  # as if the stray pinch never happened
    printed = capsys.readouterr().out
    assert "keys: n = next pinch" in printed and "seven numbers" in printed


def test_a_dry_run_prints_and_records_the_pose_sequence_and_moves_nothing(tiny_policy, tmp_path, capsys):
    import torch

    threads = torch.get_num_threads()
    try:
        args = ["run", "--robot", "sim", "--policy", str(tiny_policy), "--goal", "9", "--dry-run"]
        args += [
            "--max-actions",
            "2",
            "--out",
            str(tmp_path / "dry"),
            "--goal-cache",
            str(tmp_path / "goals"),
        ]
        assert main(args) == 0
    finally:
        torch.set_num_threads(threads)
    printed = capsys.readouterr().out
    rec = json.loads((tmp_path / "dry" / "episodes" / "goal090mm_run0.json").read_text())
    assert rec["dry_run"] and rec["robot"] == "sim (dry run)" and rec["n_actions"] == 2
    for p in rec["pinches"]:
        phases = [w["phase"] for w in p["waypoints"]]
        assert phases[phases.index("travel") :][:3] == ["travel", "approach", "close"]
        for w in p["waypoints"]:
            assert f"{w['phase']:9s} {w['kind']:7s}" in printed
    with np.load(tmp_path / "dry" / "episodes" / "goal090mm_run0.npz") as z:
        assert all(np.array_equal(c, z["clouds"][0]) for c in z["clouds"])  # the clay never changed


def test_recording_never_writes_over_a_store_it_did_not_record(tmp_path, capsys):
    from pinchbot.data.store_writer import write_episodes
    from pinchbot.data.synthetic import synthetic_episode

    out = write_episodes(tmp_path / "collected.zarr", [synthetic_episode(n_actions=3, seed=0)])
    before = EpisodeStore(out).episodes()[0]
    args = ["record", "--robot", "sim", "--hand", "scripted", "--max-pinches", "1", "--out", str(out)]
    assert main(args) == 2
    assert "not a `pinchbot record` session" in capsys.readouterr().err
    np.testing.assert_array_equal(EpisodeStore(out).episodes()[0].clouds, before.clouds)
