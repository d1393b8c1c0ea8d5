"""The shared training-run skeleton: divergence stops with the step named, Ctrl-C checkpoints, resume
refuses other data, leftovers of a killed process are removed, the state file never unpickles."""

import signal
import subprocess
import sys
import time

import pytest
import torch
from tiny_configs import TINY_POLICY

from pinchbot.config import load_config
from pinchbot.data.store_writer import write_episodes
from pinchbot.data.synthetic import synthetic_episode
from pinchbot.policy import run_dir as rd
from pinchbot.policy.train import TrainConfig, train_policy
from pinchbot.utils.checkpoint import load_state, save_state

TINY = TINY_POLICY


@pytest.fixture(scope="module")
def episodes():
    return [synthetic_episode(10, 64, seed=s, diameter_m=d) for s, d in [(0, 0.08), (1, 0.12)]]


def test_an_infinite_learning_rate_stops_training_with_an_error_naming_the_step(tmp_path, episodes):
    cfg = load_config(
        TrainConfig, None, TINY + ["train.lr=.inf", "train.steps=50", "train.checkpoint_every=1"]
    )
    with pytest.raises(ValueError, match=r"diverged: the loss is nan at step \d+"):
        train_policy(cfg, episodes, tmp_path / "run", progress=False)
    info = rd.read_run_info(tmp_path / "run")
    assert info["finished"] is False and info["step"] < 50


def test_resuming_on_other_data_is_refused_and_keeps_the_provenance(tmp_path, episodes):
    cfg = load_config(TrainConfig, None, TINY + ["train.steps=4"])
    run = train_policy(cfg, episodes, tmp_path / "run", progress=False, stop_after_steps=2)
    other = [synthetic_episode(10, 64, seed=7, diameter_m=0.1)] + episodes[1:]
    with pytest.raises(ValueError, match="other data"):
        train_policy(cfg, other, run, progress=False)
    assert rd.read_run_info(run)["data"] == "<2 episodes in memory>"
    train_policy(cfg, list(episodes), run, progress=False)  # the same content resumes
    assert rd.read_run_info(run)["finished"] is True


def test_leftovers_of_a_killed_checkpoint_are_removed_on_the_next_start(tmp_path, episodes):
    cfg = load_config(TrainConfig, None, TINY + ["train.steps=4"])
    run = train_policy(cfg, episodes, tmp_path / "run", progress=False, stop_after_steps=2)
    (run / ".checkpoint.abc123.tmp").mkdir()
    (run / ".checkpoint.abc123.tmp" / "model.safetensors").write_bytes(b"half")
    (run / ".run.json.x1.tmp").write_text("{")
    (run / "notes.txt").write_text("mine")
    train_policy(cfg, episodes, run, progress=False)
    assert not list(run.glob(".*.tmp")) and (run / "notes.txt").read_text() == "mine"


def test_ctrl_c_during_training_leaves_a_checkpoint_at_the_step_it_reached(tmp_path, episodes):
    data = tmp_path / "demos.zarr"
    write_episodes(data, episodes)
    run = tmp_path / "run"
    args = [sys.executable, "-m", "pinchbot.cli", "train", "--config", "cpu-small", "--data", str(data)]
    args += ["--out", str(run), "--no-progress", *TINY, "train.steps=100000", "train.checkpoint_every=10000"]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not (run / rd.LOG_CSV).exists():
            assert proc.poll() is None, proc.stdout.read().decode()
            time.sleep(0.2)
        while time.monotonic() < deadline and len((run / rd.LOG_CSV).read_text().splitlines()) < 4:
            time.sleep(0.1)
        proc.send_signal(signal.SIGINT)
        out = proc.communicate(timeout=60)[0].decode()
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, out
    assert "Traceback" not in out
    _, _, state = rd.load_checkpoint(run)
    logged = [int(r.split(",")[0]) for r in (run / rd.LOG_CSV).read_text().splitlines()[1:] if r.strip()]
    assert state["step"] >= 3 and state["step"] == max(logged)  # no step lost, none logged past it
    assert rd.read_run_info(run)["step"] == state["step"]


def test_a_training_state_round_trips_without_pickle(tmp_path):
    tree = {"optimizer": {"state": {0: {"exp_avg": torch.ones(3)}}, "param_groups": [{"betas": (0.9, 0.99)}]}}
    tree["rng"] = torch.get_rng_state()
    tree["ema"] = {"decay": 0.9999, "shadow_params": [torch.zeros(2, 2)], "flag": None}
    save_state(tmp_path / "s.safetensors", tree, {"step": 3})
    back, meta = load_state(tmp_path / "s.safetensors")
    assert meta == {"step": 3}
    assert back["optimizer"]["param_groups"][0]["betas"] == (0.9, 0.99)
    assert torch.equal(back["optimizer"]["state"][0]["exp_avg"], torch.ones(3))
    assert torch.equal(back["rng"], tree["rng"]) and back["ema"]["flag"] is None


def test_the_loss_curve_is_read_back_from_the_run_and_its_plateau_measured(tmp_path, episodes):
    from pinchbot.eval.plots import plot_training_losses
    from pinchbot.utils.training import loss_plateau, read_loss_curve

    cfg = load_config(TrainConfig, None, TINY + ["train.steps=12", "train.checkpoint_every=6"])
    train_policy(cfg, episodes, tmp_path / "run", progress=False)
    steps, loss = read_loss_curve(tmp_path / "run")
    assert steps == list(range(1, 13)) and all(v > 0 for v in loss)
    mean_last, change = loss_plateau(steps, loss, window=6)
    assert mean_last == pytest.approx(sum(loss[6:]) / 6)
    assert change == pytest.approx(mean_last / (sum(loss[:6]) / 6) - 1)
    assert loss_plateau(steps, loss, window=7) is None  # 12 steps hold no two windows of 7
    assert read_loss_curve(tmp_path / "none") == ([], [])
    png = plot_training_losses(
        {"tiny": tmp_path / "run", "not yet": tmp_path / "none"}, tmp_path / "l.png", 6
    )
    assert png.stat().st_size > 1000
