"""Training runs: every variant trains, saves, reloads, predicts; resume; killed runs; refused checkpoints."""

import itertools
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

from pinchbot.config import ConfigError, load_config
from pinchbot.data.synthetic import synthetic_episode
from pinchbot.frames import HOME_ACTION
from pinchbot.models.encoders import EncoderConfig, build_encoder, save_encoder
from pinchbot.policy import run_dir as rd
from pinchbot.policy.loading import load_policy
from pinchbot.policy.train import TrainConfig, train_policy
from pinchbot.utils.checkpoint import load_weights

TINY = TINY_POLICY + ["policy.inference_scheduler=ddim", "policy.num_inference_steps=3"]


@pytest.fixture(scope="module")
def episodes():
    return [synthetic_episode(10, 64, seed=s, diameter_m=d) for s, d in [(0, 0.08), (1, 0.12)]]


def _cfg(*overrides) -> TrainConfig:
    return load_config(TrainConfig, None, TINY + list(overrides))


def _obs(ep, subgoals: bool):
    obs = {"point_cloud": ep.clouds[0], "agent_pos": HOME_ACTION, "goal": ep.clouds[-1]}
    if subgoals:
        obs["subgoals"] = ep.clouds[[8, 10]]
    return obs


@pytest.fixture(scope="module")
def pretrained_dirs(tmp_path_factory):
    """Encoder weights in the layout `pinchbot pretrain --out` writes, one folder per encoder."""
    out = {}
    for name in ("pointnet", "pointbert"):
        cfg = EncoderConfig(name=name, preset="small", depth=1)
        torch.manual_seed(123)
        d = tmp_path_factory.mktemp(f"pretrained_{name}")
        save_encoder(build_encoder(cfg), cfg, d)
        out[name] = d
    return out


# All 16 combinations of guidance x conditioning x objective x encoder; each runs with one of the four
# (pretrained, freeze_encoder) settings, chosen (pretrained = g xor o, freeze = c xor e) so that every
# value of every switch meets every value of every other switch (all pairs covered in 16 runs instead of 64).
SWITCHES = [
    (g, c, o, e, bool(i ^ k), bool(j ^ m))
    for (i, g), (j, c), (k, o), (m, e) in itertools.product(
        enumerate(("binary", "progress")),
        enumerate(("goal", "subgoal")),
        enumerate(("diffusion", "regression")),
        enumerate(("pointnet", "pointbert")),
    )
]


@pytest.mark.parametrize(
    "guidance,conditioning,objective,encoder,pretrained,freeze",
    SWITCHES,
    ids=["-".join(str(v) for v in s) for s in SWITCHES],
)
def test_every_variant_trains_saves_reloads_and_predicts_the_same_with_the_same_seed(
    tmp_path, episodes, pretrained_dirs, guidance, conditioning, objective, encoder, pretrained, freeze
):
    action_frame = ("world", "radial", "polar")[
        SWITCHES.index((guidance, conditioning, objective, encoder, pretrained, freeze)) % 3
    ]
    overrides = [
        f"sampler.guidance={guidance}",
        f"sampler.conditioning={conditioning}",
        f"policy.objective={objective}",
        f"policy.encoder.name={encoder}",
        f"policy.freeze_encoder={str(freeze).lower()}",
        "train.steps=2",
        "train.checkpoint_every=2",
        f"policy.action_frame={action_frame}",
    ]
    if pretrained:
        overrides.append(f"policy.pretrained={pretrained_dirs[encoder]}")
    run = train_policy(_cfg(*overrides), episodes, tmp_path / "run", progress=False)
    for name in (rd.CONFIG, rd.NORMALIZER, rd.MODEL, rd.EMA, rd.LOG_CSV):
        assert (run / name).exists(), name
    obs = _obs(episodes[1], subgoals=conditioning == "subgoal")
    policy = load_policy(run, seed=7)
    assert policy.normalizer.action_frame == action_frame
    action = policy.select_action(obs)
    assert action.shape == (8,) and np.all(np.isfinite(action))
    np.testing.assert_array_equal(action, load_policy(run, seed=7).select_action(obs))
    saved, _ = load_weights(run / rd.MODEL)
    enc = {k[len("encoder.") :]: v for k, v in saved.items() if k.startswith("encoder.")}
    if pretrained and freeze:  # the pre-trained weights were loaded and stayed fixed
        ref, _ = load_weights(Path(pretrained_dirs[encoder]) / "encoder.safetensors")
        for k, v in ref.items():
            torch.testing.assert_close(enc[k], v, rtol=0, atol=0)


def test_reloaded_policy_with_the_same_seed_predicts_exactly_what_the_trained_one_did(tmp_path, episodes):
    run = train_policy(
        _cfg("train.steps=3", "train.checkpoint_every=3"), episodes, tmp_path / "run", progress=False
    )
    obs = _obs(episodes[0], subgoals=False)
    first = load_policy(run, seed=3)
    chunks = [first.predict_chunk(obs) for _ in range(2)]
    again = load_policy(run, seed=3)
    for c in chunks:
        np.testing.assert_array_equal(c, again.predict_chunk(obs))
    assert not np.array_equal(chunks[0], chunks[1])  # the noise stream moves on between replans


def test_resume_continues_from_the_last_checkpoint_with_the_same_step_and_optimiser_state(tmp_path, episodes):
    cfg = _cfg("train.steps=6", "train.checkpoint_every=2")
    straight = train_policy(cfg, episodes, tmp_path / "straight", progress=False)
    part = train_policy(cfg, episodes, tmp_path / "resumed", progress=False, stop_after_steps=3)
    _, _, state = rd.load_checkpoint(part)
    assert state["step"] == 3 and rd.read_run_info(part)["finished"] is False
    assert len(state["optimizer"]["state"]) > 0  # AdamW moments are in the checkpoint
    resumed = train_policy(cfg, episodes, part, progress=False)
    assert rd.read_run_info(resumed)["step"] == 6 and rd.read_run_info(resumed)["finished"] is True
    for name in (rd.MODEL, rd.EMA):
        a, _ = load_weights(straight / name)
        b, _ = load_weights(resumed / name)
        for k in a:
            torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=f"{name}: {k}")
    _, _, sa = rd.load_checkpoint(straight)
    _, _, sb = rd.load_checkpoint(resumed)
    for pid, moments in sa["optimizer"]["state"].items():
        for key in ("exp_avg", "exp_avg_sq", "step"):
            torch.testing.assert_close(moments[key], sb["optimizer"]["state"][pid][key], rtol=0, atol=0)
    assert sa["lr_scheduler"]["last_epoch"] == sb["lr_scheduler"]["last_epoch"] == 6
    steps = [int(r.split(",")[0]) for r in (resumed / rd.LOG_CSV).read_text().splitlines()[1:]]
    assert steps == list(range(1, 7))  # no duplicated or missing log rows


def test_finished_run_is_returned_without_retraining_and_other_configs_are_refused(tmp_path, episodes):
    cfg = _cfg("train.steps=2", "train.checkpoint_every=2")
    run = train_policy(cfg, episodes, tmp_path / "run", progress=False)
    mtime = (run / rd.MODEL).stat().st_mtime_ns
    assert train_policy(cfg, episodes, run, progress=False) == run
    assert (run / rd.MODEL).stat().st_mtime_ns == mtime
    with pytest.raises(ValueError, match="already holds a training run"):
        train_policy(cfg, episodes, run, resume=False, progress=False)
    with pytest.raises(ConfigError, match="policy.objective"):
        train_policy(_cfg("train.steps=2", "policy.objective=regression"), episodes, run, progress=False)


def test_a_pickled_checkpoint_is_refused(tmp_path, episodes):
    cfg = _cfg("train.steps=2", "train.checkpoint_every=1")
    run = train_policy(cfg, episodes, tmp_path / "run", progress=False, stop_after_steps=1)
    policy = load_policy(run)
    torch.save(policy.model, run / rd.EMA)  # a whole pickled module, as the reference saved them
    with pytest.raises(ValueError, match="pickled"):
        load_policy(run)
    torch.save({"step": 1, "code": policy.model}, run / rd.CHECKPOINT / rd.STATE)
    with pytest.raises(ValueError, match="pickled"):
        train_policy(cfg, episodes, run, progress=False)


def test_a_killed_run_loses_at_most_the_steps_since_its_last_checkpoint(tmp_path, episodes):
    from pinchbot.data.store_writer import write_episodes

    data = tmp_path / "demos.zarr"
    write_episodes(data, episodes)
    run = tmp_path / "run"
    args = [
        sys.executable,
        "-m",
        "pinchbot.cli",
        "train",
        "--config",
        "cpu-small",
        "--data",
        str(data),
        "--out",
        str(run),
        "--no-progress",
        *TINY,
        "train.steps=100000",
        "train.checkpoint_every=5",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and (rd.read_run_info(run) or {}).get("step", 0) < 10:
            assert proc.poll() is None, proc.stdout.read().decode()
            time.sleep(0.2)
        proc.send_signal(signal.SIGKILL)  # no chance to clean up: only atomic writes protect the run
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    logged = [int(r.split(",")[0]) for r in (run / rd.LOG_CSV).read_text().splitlines()[1:] if r.strip()]
    killed_at = max(logged)
    _, _, state = rd.load_checkpoint(run)
    assert killed_at >= state["step"] >= 10
    assert killed_at - state["step"] < 5 + 1  # at most the steps since the last checkpoint are lost
    cfg = load_config(TrainConfig, "cpu-small", TINY + ["train.steps=100000", "train.checkpoint_every=5"])
    out = train_policy(cfg, str(data), run, progress=False, stop_after_steps=1)
    assert rd.read_run_info(out)["step"] == state["step"] + 1
