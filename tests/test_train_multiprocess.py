"""Two training processes (Accelerate, gloo on the CPU) follow one process's loss curve at the same
global batch.

``accelerate launch --multi_gpu --num_processes 2 -m pinchbot.cli train ... train.device=cpu`` starts
two ranks that join a gloo process group (Accelerate's MULTI_CPU); ``accelerate launch --cpu
--num_processes 2`` without MPI starts a single process, so it is not what this tests. The run is sized
by ``train.epochs``, which divides by the number of processes: the two-process run at batch 4 per
process plans the same step count as one process at batch 8 only if both ranks really took part.
Each rank draws its own samples (its data stream is seeded by rank) and the log holds rank 0's loss,
so the curves agree statistically, not step for step: the test compares block means of the logged
loss (the regression objective, so no diffusion noise adds to the spread). That the ranks average
their gradients shows in rank 0's curve leaving the one of a lone process at batch 4 on rank 0's data
stream after the first step.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pinchbot.config import load_config
from pinchbot.data.store import write_episodes
from pinchbot.data.synthetic import synthetic_episode
from pinchbot.policy.train import TrainConfig, train_policy

TINY = [
    "sampler.n_points=48",
    "sampler.rotation_step_deg=10",
    "policy.encoder.name=pointnet",
    "policy.encoder.preset=small",
    "policy.unet_preset=small",
    "policy.down_dims=[16,32,64]",
    "policy.embed_dim=32",
    "policy.head_hidden=[64,64]",
    "policy.objective=regression",  # no diffusion noise: the loss falls within a few steps
    "train.epochs=2",  # 2 episodes x 36 rotations x 2 / global batch 8 = 18 steps
    "train.lr=2e-3",
    "train.warmup_steps=2",
    "train.device=cpu",
    "train.log_every=1",
    "train.checkpoint_every=1000",
]
STEPS = 18
BLOCK = 6  # the curve's block means over 6 steps: 3 blocks


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _losses(run: Path) -> np.ndarray:
    with open(run / "log.csv") as f:
        return np.array([float(r["loss"]) for r in csv.DictReader(f)])


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = tmp_path_factory.mktemp("mp") / "demos.zarr"
    write_episodes(path, [synthetic_episode(10, 64, seed=s, diameter_m=d) for s, d in [(0, 0.08), (1, 0.12)]])
    return path


@pytest.mark.slow
def test_two_gloo_processes_at_batch_4_follow_one_process_at_batch_8(store, tmp_path):
    accelerate = shutil.which("accelerate", path=str(Path(sys.executable).parent)) or shutil.which(
        "accelerate"
    )
    assert accelerate, "the accelerate launcher (a dependency) is not installed"
    one = tmp_path / "one"
    train_policy(
        load_config(TrainConfig, "cpu-small", TINY + ["train.batch_size=8"]), store, one, progress=False
    )
    two = tmp_path / "two"
    cmd = [
        accelerate,
        "launch",
        "--multi_gpu",
        "--num_processes=2",
        "--num_machines=1",
        "--mixed_precision=no",
        "--dynamo_backend=no",
        f"--main_process_port={_free_port()}",
        "-m",
        "pinchbot.cli",
        "train",
        "--config=cpu-small",
        f"--data={store}",
        f"--out={two}",
        "--no-progress",
        *TINY,
        "train.batch_size=4",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "CUDA_VISIBLE_DEVICES": ""}
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-3000:]

    info_one, info_two = (json.loads((r / "run.json").read_text()) for r in (one, two))
    # epochs / (batch x processes): equal only if the launch really ran 2 processes.
    assert info_one["total_steps"] == info_two["total_steps"] == STEPS
    assert info_one["finished"] and info_two["finished"]
    a, b = _losses(one), _losses(two)
    assert len(a) == len(b) == STEPS
    blocks_a, blocks_b = a.reshape(-1, BLOCK).mean(1), b.reshape(-1, BLOCK).mean(1)
    assert blocks_a[-1] < 0.8 * blocks_a[0] and blocks_b[-1] < 0.8 * blocks_b[0]  # both learn
    # Same curve within the noise of a 6-step mean of the loss at batch 4 (rank 0) and 8.
    np.testing.assert_allclose(blocks_b, blocks_a, rtol=0.25, atol=0.05)

    # The gradients are averaged over the ranks: without that, rank 0 would train exactly like one
    # process at batch 4 on rank 0's data stream (same initial weights, same batches, same schedule).
    alone = tmp_path / "alone"
    solo = TINY + ["train.batch_size=4", "train.epochs=null", f"train.steps={STEPS}"]
    train_policy(load_config(TrainConfig, "cpu-small", solo), store, alone, progress=False)
    c = _losses(alone)
    assert c[0] == pytest.approx(b[0], rel=1e-4)  # the same first batch on the same initial weights
    assert np.max(np.abs(c[1:] - b[1:]) / c[1:]) > 0.01  # then rank 1's gradients change the path
