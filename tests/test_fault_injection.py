"""Fault injection over the long-running commands: SIGKILL at seeded points, resume with the same command,
and the final artefacts equal an uninterrupted run's (bit-identical: the commands are deterministic).

Collection is covered in ``tests/test_reliability_data.py`` (killed at seeded episode counts); here:
``pinchbot train``, ``pinchbot pretrain`` and ``pinchbot eval``.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from tiny_configs import TINY_POLICY

from pinchbot.data.store_writer import write_episodes
from pinchbot.data.synthetic import synthetic_episode
from pinchbot.utils.checkpoint import load_weights

CLI = [sys.executable, "-m", "pinchbot.cli"]
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}
TINY_TRAIN = TINY_POLICY + ["train.steps=12", "train.checkpoint_every=2"]


def _kill_points(seed: int, low: int, high: int, n: int) -> list[int]:
    """n increasing seeded progress counts in [low, high) at which to kill."""
    return sorted(np.random.default_rng(seed).choice(np.arange(low, high), size=n, replace=False).tolist())


def _run_killed(cmd: list[str], progress, kill_at: list[int], timeout_s: float = 180) -> None:
    """Start ``cmd`` once per kill point, SIGKILL it when ``progress()`` reaches the point (or it ends),
    then run it once more to completion."""
    for k in kill_at:
        proc = subprocess.Popen(cmd, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        deadline = time.monotonic() + timeout_s
        try:
            while proc.poll() is None and progress() < k and time.monotonic() < deadline:
                time.sleep(0.05)
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
    done = subprocess.run(cmd, env=ENV, capture_output=True, text=True, timeout=timeout_s)
    assert done.returncode == 0, done.stderr[-2000:]


def _logged_step(path: Path) -> int:
    try:
        with open(path, newline="") as f:
            return max((int(r["step"]) for r in csv.DictReader(f)), default=0)
    except (OSError, ValueError, KeyError):
        return 0


def _same_weights(a: Path, b: Path) -> None:
    wa, _ = load_weights(a)
    wb, _ = load_weights(b)
    assert wa.keys() == wb.keys()
    for k in wa:
        assert torch.equal(wa[k], wb[k]), k


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "demos.zarr"
    write_episodes(path, [synthetic_episode(10, 64, seed=s, diameter_m=d) for s, d in [(0, 0.08), (1, 0.12)]])
    return path


def test_a_training_run_killed_twice_ends_with_the_uninterrupted_weights(tmp_path, store):
    def cmd(out):
        args = ["train", "--config", "cpu-small", "--data", str(store), "--out", str(out), "--resume"]
        args += ["--no-progress"]
        return CLI + args + TINY_TRAIN

    straight = tmp_path / "straight"
    subprocess.run(cmd(straight), env=ENV, check=True, capture_output=True)
    killed = tmp_path / "killed"
    _run_killed(cmd(killed), lambda: _logged_step(killed / "log.csv"), _kill_points(11, 1, 11, 2))
    for name in ("ema.safetensors", "model.safetensors"):
        _same_weights(straight / name, killed / name)
    assert json.loads((killed / "run.json").read_text())["finished"] is True
    assert not list(killed.glob(".*.tmp"))


def test_a_pretraining_run_killed_twice_ends_with_the_uninterrupted_encoder(tmp_path):
    args = ["--encoder", "pointnet", "--steps", "12", "--quiet", "--data", "builtin:seed=3,n=16,clay=0"]
    args += ["n_points=256", "batch_size=4"]
    args += ["eval_shapes=4"]
    args += ["checkpoint_every=2", "log_every=1", "decoder_points=128", "decoder_hidden=64", "warmup_steps=1"]

    def cmd(out):
        return CLI + ["pretrain", "--out", str(out), *args]

    straight = tmp_path / "straight"
    subprocess.run(cmd(straight), env=ENV, check=True, capture_output=True)
    killed = tmp_path / "killed"
    _run_killed(cmd(killed), lambda: _logged_step(killed / "log.csv"), _kill_points(12, 1, 11, 2))
    _same_weights(straight / "encoder.safetensors", killed / "encoder.safetensors")
    a = json.loads((straight / "metrics.json").read_text())
    b = json.loads((killed / "metrics.json").read_text())
    assert a["cd_mm_after"] == b["cd_mm_after"] and a["cd_mm_before"] == b["cd_mm_before"]


def test_a_killed_evaluation_ends_with_the_uninterrupted_episodes(tmp_path):
    goals = tmp_path / "goals"
    base = ["eval", "--policy", "demonstrator", "--goals", "8,10", "--runs", "1", "--heights", "6"]
    base += ["--goal-cache", str(goals), "--no-figures"]
    straight, killed = tmp_path / "straight", tmp_path / "killed"
    subprocess.run(CLI + base + ["--out", str(straight)], env=ENV, check=True, capture_output=True)

    def finished() -> int:
        return len(list((killed / "episodes").glob("*.json")))

    _run_killed(CLI + base + ["--out", str(killed)], finished, _kill_points(13, 1, 2, 1))
    for path in sorted((straight / "episodes").glob("*.json")):
        a, b = json.loads(path.read_text()), json.loads((killed / "episodes" / path.name).read_text())
        a.pop("wall_time_s")
        b.pop("wall_time_s")
        assert a == b, path.name
