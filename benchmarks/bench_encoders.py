"""Encoder benchmark: parameter counts, forward time (batch 1 and 64, 2048 points), pre-training steps/s.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_encoders.py [--device cpu|cuda] [--repeats 3]

(On a 2-core machine shared with other jobs one thread is faster than two: threads contend.)

Forward times are the median of ``--repeats`` timed calls after one warm-up, in eval mode under
``torch.no_grad``. A pre-training step is one AdamW step of encoder + reconstruction decoder on a batch
of the built-in corpus (batch and point counts printed with the figure).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from pinchbot.models.chamfer import chamfer_distance_batched
from pinchbot.models.encoders import EncoderConfig, build_encoder, count_parameters
from pinchbot.models.pretrain import PretrainConfig, build_autoencoder
from pinchbot.models.sources import open_source, sample_batch


def _sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize()


def _time(fn, device, repeats):
    fn()
    _sync(device)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        _sync(device)
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--train-steps", type=int, default=5, help="timed pre-training steps per encoder")
    args = ap.parse_args()
    device = torch.device(args.device)
    print(f"device {device}, torch {torch.__version__}, threads {torch.get_num_threads()}")
    source = open_source("builtin:n=64,clay=0")
    print(f"{'encoder':<18}{'params':>12}{'out':>6}{'fwd B=1 [ms]':>14}{'fwd B=64 [ms]':>15}  pre-training")
    for name in ("pointnet", "pointbert"):
        for preset in ("small", "paper"):
            cfg = EncoderConfig(name=name, preset=preset)
            torch.manual_seed(0)
            enc = build_encoder(cfg).to(device).eval()
            times = {}
            for b in (1, 64):
                x = torch.rand(b, 2048, 3, device=device) - 0.5
                with torch.no_grad():
                    times[b] = _time(lambda x=x, enc=enc: enc(x), device, args.repeats)
            # pre-training steps/s: small presets at the demo's sizes, paper presets at the defaults
            batch, n_points, dec = (16, 2048, 512) if preset == "small" else (32, 2048, 1024)
            pcfg = PretrainConfig(
                encoder=cfg, batch_size=batch, n_points=n_points, decoder_points=dec, decoder_hidden=dec
            )
            model = build_autoencoder(pcfg).to(device).train()
            opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
            rng = np.random.default_rng(0)

            def step(model=model, opt=opt, rng=rng, batch=batch, n_points=n_points):
                x = torch.from_numpy(sample_batch(source, batch, n_points, rng)).to(device)
                loss = chamfer_distance_batched(model(x), x).mean()
                opt.zero_grad()
                loss.backward()
                opt.step()

            step_s = _time(step, device, args.train_steps)
            print(
                f"{name + '-' + preset:<18}{count_parameters(enc):>12,}{enc.out_dim:>6}"
                f"{1000 * times[1]:>14.1f}"
                f"{1000 * times[64]:>15.1f}  {1 / step_s:6.2f} steps/s (batch {batch}, {n_points} pts, "
                f"decoder {dec} pts)"
            )


if __name__ == "__main__":
    main()
