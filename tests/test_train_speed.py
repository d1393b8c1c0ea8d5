"""The training speed-ups (docs/training.md): on by default where they help, and off they are the old
step exactly; the plateau stop."""

import subprocess
import sys

import pytest
import torch
from diffusers.training_utils import EMAModel
from tiny_configs import TINY_POLICY

from pinchbot.config import ConfigError, load_config
from pinchbot.data.synthetic import synthetic_episode
from pinchbot.pipeline.budgets import BUDGETS, CPU_RECIPE_STEPS
from pinchbot.pipeline.demo import demo_budget
from pinchbot.policy.modeling import PolicyModel
from pinchbot.policy.train import (
    PolicyTrainer,
    TrainConfig,
    _data,
    cpu_has_bf16,
    resolve_compile,
    resolve_precision,
    train_policy,
)
from pinchbot.utils.training import lr_schedule, read_run_info

OFF = ["train.precision=fp32", "train.compile=false", "train.ema_every=1"]


@pytest.fixture(scope="module")
def episodes():
    return [synthetic_episode(10, 64, seed=s, diameter_m=d) for s, d in [(0, 0.08), (1, 0.12)]]


def _cfg(*overrides) -> TrainConfig:
    return load_config(TrainConfig, None, TINY_POLICY + list(overrides))


def test_bf16_is_the_default_where_the_cpu_computes_it_natively_and_fp32_elsewhere():
    cfg = _cfg()
    assert cfg.train.precision == "auto"
    want = "bf16" if cpu_has_bf16() else "fp32"
    assert resolve_precision("auto", "cpu") == want
    assert resolve_precision("fp32", "cpu") == "fp32" and resolve_precision("bf16", "cpu") == "bf16"
    assert resolve_precision("auto", "cuda") == "fp32"  # not measured on a GPU yet: gpu_check.py
    # This project's machines have AVX-512 BF16 (lscpu): the speed-up is on here.
    flags = open("/proc/cpuinfo").read().split()
    assert cpu_has_bf16() == ("avx512_bf16" in flags or "amx_bf16" in flags)
    assert resolve_compile("auto", "cpu") is False and resolve_compile(True, "cpu") is True


def test_the_demo_trains_with_the_fast_recipe():
    budget = demo_budget(quick=False)
    cfg = load_config(TrainConfig, budget.train_preset, list(budget.train_overrides))
    assert cfg.train.batch_size >= 64 and cfg.train.precision == "auto"
    assert cfg.policy.action_frame == "polar-step" and cfg.policy.ring_direction
    assert cfg.policy.prediction_type == "sample"  # DP3's clean-chunk target (docs/training.md)
    # The cpu budget's tables train the same recipe for fewer steps (their plan's 3 hours); the paper
    # budget keeps the paper's noise target.
    cpu = load_config(TrainConfig, BUDGETS["cpu"].train_preset, list(BUDGETS["cpu"].train_overrides))
    pc = cpu.policy
    assert (pc.action_frame, pc.ring_direction, pc.prediction_type) == ("polar-step", True, "sample")
    assert cpu.train.steps == CPU_RECIPE_STEPS < cfg.train.steps and pc.termination == "chunk"
    assert cpu.train.stop_at_plateau and not cfg.train.stop_at_plateau  # the tables stop at the plateau
    assert cpu.train.batch_size == cfg.train.batch_size and cpu.train.lr == cfg.train.lr
    paper = load_config(TrainConfig, BUDGETS["paper"].train_preset, list(BUDGETS["paper"].train_overrides))
    assert paper.policy.prediction_type == "epsilon" and paper.policy.action_frame == "world"


def test_with_the_switches_off_a_step_is_the_old_step_bit_for_bit(episodes):
    """The old trainer's step, written out: sample, fp32 forward, backward, fused AdamW, schedule, EMA."""
    cfg = _cfg("train.steps=4", "train.warmup_steps=1", *OFF)
    tc = cfg.train
    torch.manual_seed(tc.seed)
    _, sampler = _data(cfg, episodes, "cpu", tc.seed)
    trainer = PolicyTrainer(cfg, sampler, tc.steps)
    got = [float(trainer.step()) for _ in range(tc.steps)]

    torch.manual_seed(tc.seed)
    _, sampler = _data(cfg, episodes, "cpu", tc.seed)
    model = PolicyModel(cfg.spec())
    opt = torch.optim.AdamW(model.parameters(), lr=tc.lr, weight_decay=tc.weight_decay, fused=True)
    schedule = lr_schedule(opt, tc.lr_scheduler, tc.warmup_steps, tc.steps)
    ema = EMAModel(model.parameters(), decay=tc.ema_max_decay, use_ema_warmup=True, power=tc.ema_power)
    g_data = torch.Generator().manual_seed(tc.seed * 7919 + 1)
    g_noise = torch.Generator().manual_seed(tc.seed * 7919 + 2)
    want = []
    for _ in range(tc.steps):
        model.train()
        loss = model(sampler.sample_batch(tc.batch_size, generator=g_data), generator=g_noise)
        loss.backward()
        opt.step()
        schedule.step()
        opt.zero_grad(set_to_none=True)
        ema.step(model.parameters())
        want.append(float(loss.detach()))
    assert got == want
    for (name, a), b in zip(trainer.unwrapped.state_dict().items(), model.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=name)
    assert trainer.precision == "fp32" and not trainer.compiled


def _losses(episodes, *overrides, steps=30):
    cfg = _cfg(f"train.steps={max(steps, 1)}", "train.warmup_steps=1", "train.lr=3e-3", *overrides)
    torch.manual_seed(0)
    _, sampler = _data(cfg, episodes, "cpu", 0)
    trainer = PolicyTrainer(cfg, sampler, cfg.train.steps)
    return trainer, [float(trainer.step()) for _ in range(steps)]


def test_bf16_trains_in_bf16_on_fp32_weights_and_follows_the_fp32_loss(episodes):
    trainer, _ = _losses(episodes, "train.precision=bf16", steps=0)
    seen = []
    hook = trainer.unwrapped.unet.final.register_forward_hook(lambda m, i, o: seen.append(o.dtype))
    trainer.step()
    hook.remove()
    assert seen == [torch.bfloat16]  # the forward pass ran in bf16 ...
    assert all(p.dtype == torch.float32 for p in trainer.unwrapped.parameters())  # ... on fp32 weights
    _, bf16 = _losses(episodes, "train.precision=bf16")
    _, fp32 = _losses(episodes, "train.precision=fp32")
    assert bf16 != fp32
    mean_bf16, mean_fp32 = sum(bf16[-10:]) / 10, sum(fp32[-10:]) / 10
    assert abs(mean_bf16 - mean_fp32) < 0.1 * mean_fp32, (mean_bf16, mean_fp32)


def test_ema_every_k_updates_the_average_every_k_steps_only(episodes):
    cfg = _cfg("train.steps=4", "train.warmup_steps=1", "train.ema_every=2", *OFF[:2])
    _, sampler = _data(cfg, episodes, "cpu", 0)
    trainer = PolicyTrainer(cfg, sampler, 4)
    counts = []
    for _ in range(4):
        trainer.step()
        counts.append(trainer.ema.optimization_step)
    assert counts == [0, 1, 1, 2]


def test_compile_is_in_place_and_keeps_the_weight_names(episodes):
    """torch.compile (off by default: minutes of compilation for ~10 % on the CPU) wraps the encoder and
    the U-Net in place, so checkpoints keep their names; compilation itself happens at the first step
    (its speed is measured by benchmarks/bench_train.py, not here)."""
    _, sampler = _data(_cfg(), episodes, "cpu", 0)
    eager = PolicyTrainer(_cfg(*OFF), sampler, 4)
    compiled = PolicyTrainer(_cfg("train.compile=true", *OFF[:1]), sampler, 4)
    assert compiled.compiled and not eager.compiled
    assert compiled.unwrapped.unet._compiled_call_impl is not None
    assert compiled.unwrapped.encoder._compiled_call_impl is not None
    assert list(compiled.unwrapped.state_dict()) == list(eager.unwrapped.state_dict())


def test_a_run_stops_at_its_loss_plateau_and_says_so(episodes, tmp_path):
    # A tolerance of 100 %: the plateau is reached at the first checkpoint with two full windows.
    rule = [
        "train.log_every=1",
        "train.checkpoint_every=4",
        "train.stop_at_plateau=true",
        "train.plateau_window=3",
    ]
    cfg = _cfg("train.steps=40", "train.plateau_rel_tol=1.0", *rule)
    run = train_policy(cfg, episodes, tmp_path / "run", progress=False)
    info = read_run_info(run)
    assert info["finished"] is True and info["step"] == 8 and info["plateau_step"] == 6
    assert info["plateau"] == {"window": 3, "rel_tol": 1.0}
    assert train_policy(cfg, episodes, run, progress=False) == run  # finished: returned as is
    strict = _cfg("train.steps=8", "train.plateau_rel_tol=0.0", *rule)
    info = read_run_info(train_policy(strict, episodes, tmp_path / "strict", progress=False))
    assert info["step"] == 8 and "plateau_step" not in info  # no plateau: the planned steps


@pytest.mark.parametrize(
    "override, words",
    [
        ("train.precision=fp16", "train.precision"),
        ("train.compile=maybe", "train.compile"),
        ("train.threads=0", "train.threads"),
        ("train.ema_every=0", "train.ema_every"),
        ("train.plateau_window=-1", "train.plateau_window"),
        ("train.malloc=jemalloc", "train.malloc"),
    ],
)
def test_bad_speed_settings_are_one_line_errors(override, words):
    with pytest.raises((ConfigError, ValueError), match=words):
        _cfg(override)


# A fresh interpreter (the allocator's settings are the process's for good). Each "step" allocates
# buffers of 1..8 MiB, as a training step its activations, and frees them: the minor page faults of 10
# steps after the first, per step.
_FAULTS = """
import resource, sys, torch
from pinchbot.utils.malloc import set_malloc
print(set_malloc(sys.argv[1]))
def step():
    bufs = [torch.empty(n << 18).fill_(1.0) for n in range(1, 9)]
    del bufs
step()
f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(10):
    step()
print((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0) // 10)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc")
def test_keep_reuses_freed_buffers_where_the_system_allocator_faults_them_in_again():
    def faults(mode: str) -> tuple[str, int]:
        out = subprocess.run(
            [sys.executable, "-c", _FAULTS, mode], check=True, capture_output=True, text=True
        ).stdout.split()
        return out[0], int(out[1])

    # glibc hands the freed buffers back to the kernel (trimmed heap, mmapped chunks) and faults them
    # in again (~1100 a step of 9216 pages); kept, they are reused (~100). On a loaded machine the
    # kernel's own reclaim (DAMON, kswapd) can take kept pages back between steps too (seen once: 691
    # against 1126 under two training jobs), so up to three paired tries; an allocator setting that
    # did nothing fails all three.
    tries = []
    for _ in range(3):
        (said, system), (in_effect, kept) = faults("system"), faults("keep")
        assert said == "system" and in_effect == "keep"
        tries.append((system, kept))
        if system > 4 * kept:
            break
    assert system > 4 * kept, tries


def test_a_run_records_the_allocator_it_trained_with(episodes, tmp_path):
    run = train_policy(_cfg("train.steps=2"), episodes, tmp_path / "run", progress=False)
    assert read_run_info(run)["speed"]["malloc"] == ("keep" if sys.platform.startswith("linux") else "system")
