"""Policy benchmarks: training step time per preset (with the trainer's fused AdamW and, in the same
process, the multi-tensor one it replaced), and replanning latency (encode state + goal, sample a
16 x 8 chunk) for DDPM-100 and DDIM-10 with each encoder preset.

    .venv/bin/python benchmarks/bench_policy.py [--device cpu|cuda] [--repeats 5] [--train-steps 3]
        [--skip-paper]

Target: DDIM-10 replanning <= 50 ms with the small PointNet (cpu-small) on a 2-core CPU. Prints the
ratio DDPM-100 / DDIM-10. Weights are a seeded random init (timing does not depend on training).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from pinchbot.config import load_config
from pinchbot.data.normalizer import Normalizer
from pinchbot.data.sampler import TrainingSampler
from pinchbot.data.synthetic import synthetic_episode
from pinchbot.frames import HOME_ACTION
from pinchbot.policy.modeling import PolicyModel
from pinchbot.policy.policy import PinchBotPolicy
from pinchbot.policy.train import TrainConfig


def _sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize()


def train_step_ms(preset: str, device, steps: int, episodes, fused: bool = True) -> tuple[float, TrainConfig]:
    cfg = load_config(TrainConfig, preset)
    normalizer = Normalizer.fit(episodes, cfg.sampler.rotation_step_deg)
    sampler = TrainingSampler(episodes, normalizer, cfg.sampler, device=device)
    torch.manual_seed(0)
    model = PolicyModel(cfg.spec()).to(device).train()
    kind = {"fused": True} if fused else {"foreach": True}
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-4, **kind)
    times = []
    for i in range(steps + 1):
        _sync(device)
        t0 = time.perf_counter()
        loss = model(sampler.sample_batch(cfg.train.batch_size))
        loss.backward()
        opt.step()
        opt.zero_grad(set_to_none=True)
        _sync(device)
        if i:  # the first step warms up allocators and kernels
            times.append(time.perf_counter() - t0)
    return 1000 * statistics.median(times), cfg


def replan_ms(
    preset: str, encoder: tuple[str, str] | None, scheduler: str, n_steps: int, device, repeats: int, episode
) -> float:
    overrides = [f"policy.inference_scheduler={scheduler}", f"policy.num_inference_steps={n_steps}"]
    if encoder is not None:
        overrides += [f"policy.encoder.name={encoder[0]}", f"policy.encoder.preset={encoder[1]}"]
    cfg = load_config(TrainConfig, preset, overrides)
    torch.manual_seed(0)
    model = PolicyModel(cfg.spec())
    policy = PinchBotPolicy(model, Normalizer.fit([episode]), device=device, seed=0)
    obs = {"point_cloud": episode.clouds[0], "agent_pos": HOME_ACTION, "goal": episode.clouds[-1]}
    policy.predict_chunk(obs)  # warm-up
    times = []
    for _ in range(repeats):
        _sync(device)
        t0 = time.perf_counter()
        policy.predict_chunk(obs)
        _sync(device)
        times.append(time.perf_counter() - t0)
    return 1000 * statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--train-steps", type=int, default=3)
    ap.add_argument("--skip-paper", action="store_true", help="skip the (slow on CPU) paper-size networks")
    ap.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch CPU threads (1: on a shared 2-core machine more threads oversubscribe it)",
    )
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    name = (
        torch.cuda.get_device_name(device)
        if device.type == "cuda"
        else f"CPU, {torch.get_num_threads()} threads"
    )
    print(f"device: {name}")
    episodes = [synthetic_episode(25, 2048, seed=s, diameter_m=d) for s, d in [(0, 0.08), (1, 0.12)]]

    print("\ntraining step (forward + backward + AdamW, median):")
    for preset in ["cpu-small"] + ([] if args.skip_paper else ["paper"]):
        ms, cfg = train_step_ms(preset, device, args.train_steps, episodes)
        ms_foreach, _ = train_step_ms(preset, device, args.train_steps, episodes, fused=False)
        print(
            f"  {preset:9s} batch {cfg.train.batch_size:3d}, {cfg.sampler.n_points} points, "
            f"{cfg.policy.encoder.name} {cfg.policy.encoder.preset} + U-Net {cfg.policy.down_dims}: "
            f"{ms:8.1f} ms/step (multi-tensor AdamW {ms_foreach:.1f}: {ms_foreach / ms:.2f}x)"
        )

    print("\nreplanning latency (encode state + goal, sample 16 x 8; median):")
    rows = [
        ("cpu-small", ("pointnet", "small")),
        ("cpu-small", ("pointbert", "small")),
        ("cpu-small", ("pointnet", "paper")),
        ("cpu-small", ("pointbert", "paper")),
    ]
    if not args.skip_paper:
        rows.append(("paper", None))
    for preset, enc in rows:
        cfg = load_config(TrainConfig, preset)
        enc_name = f"{enc[0]} {enc[1]}" if enc else f"{cfg.policy.encoder.name} {cfg.policy.encoder.preset}"
        ep = episodes[0]
        ddpm = replan_ms(preset, enc, "ddpm", 100, device, max(1, args.repeats // 2), ep)
        ddim = replan_ms(preset, enc, "ddim", 10, device, args.repeats, ep)
        target = "  (target <= 50 ms)" if enc == ("pointnet", "small") else ""
        print(
            f"  {preset:9s} {enc_name:15s} U-Net {str(cfg.policy.down_dims):15s} "
            f"{cfg.sampler.n_points:4d} pts: "
            f"DDPM-100 {ddpm:8.1f} ms | DDIM-10 {ddim:7.1f} ms | ratio {ddpm / ddim:5.1f}x{target}"
        )
    np.set_printoptions()


if __name__ == "__main__":
    main()
