"""A steered policy: the frozen diffusion policy with a small actor choosing its initial noise (DSRL).

Latent-noise steering (Wagenmaker et al. 2025, "Steering Your Diffusion Policy with Latent Space
Reinforcement Learning"): the deterministic DDIM sampler maps an initial noise ``w`` (horizon, 8) and
the observation to a chunk, so ``w`` is the policy's *latent action*. The actor here picks ``w`` once
per replanning from the policy's own condition vector (state embedding, previous action, goal
embedding; ``cond_dim`` floats): ``w = max_sigma * tanh(mu(mlp(cond)))``, bounded to ``max_sigma``
standard deviations of the N(0, I) the policy was trained from. The base weights are not touched.

A steering run directory (``pinchbot steer --out``) holds the base run's ``policy.yaml``,
``normalizer.json`` and ``ema.safetensors`` (copied, so it is self-contained), ``steer.json`` (the
actor's shape) and ``actor.safetensors``; ``pinchbot.load_policy`` recognises it by ``steer.json``.
The actor's layers and names are those of Stable-Baselines3's SAC actor (``latent_pi``, ``mu``), so
its deterministic action is reproduced here without the RL library.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from pinchbot.frames import ACTION_DIM
from pinchbot.policy.policy import PinchBotPolicy
from pinchbot.utils.checkpoint import load_state_dict_checked, load_weights
from pinchbot.utils.io import read_json

STEER_SPEC = "steer.json"
ACTOR = "actor.safetensors"
STEER_FORMAT = 1
ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh}


def is_steer_run(run_dir: str | Path) -> bool:
    """True when ``run_dir`` is a steering run (it holds ``steer.json``)."""
    return (Path(run_dir) / STEER_SPEC).exists()


class NoiseActor(nn.Module):
    """cond (B, obs_dim) -> tanh-bounded action (B, action_dim) in [-1, 1] (SB3 SAC actor, deterministic)."""

    def __init__(self, obs_dim: int, action_dim: int, net_arch=(256, 256), activation: str = "relu"):
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ValueError(f"actor activation must be one of {sorted(ACTIVATIONS)}, got {activation!r}")
        layers, last = [], int(obs_dim)
        for width in net_arch:
            layers += [nn.Linear(last, int(width)), ACTIVATIONS[activation]()]
            last = int(width)
        self.latent_pi = nn.Sequential(*layers)
        self.mu = nn.Linear(last, int(action_dim))

    def forward(self, cond: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.mu(self.latent_pi(cond)))


class OnnxUNet:
    """``OnnxUNet(unet, horizon, cond_dim)``: a ``ConditionalUnet1D`` exported to ONNX (in memory) and run
    by ONNX Runtime on one CPU thread (the same numbers at any core count), for batches of one; called
    like the U-Net: (sample (1, horizon, 8), timestep, cond (1, cond_dim)) -> (1, horizon, 8) tensor.
    Needs ``onnx`` (the export) and ``onnxruntime`` (``pinchbot[rl]``); ImportError without them."""

    def __init__(self, unet: nn.Module, horizon: int, cond_dim: int):
        import io

        import onnx  # noqa: F401  (torch's exporter needs it; fail here, before exporting)
        import onnxruntime

        x, c = torch.zeros(1, horizon, ACTION_DIM), torch.zeros(1, cond_dim)
        buf = io.BytesIO()
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the exporter's tracer and deprecation notes
            torch.onnx.export(
                unet.eval().cpu(),
                (x, torch.zeros(1, dtype=torch.long), c),
                buf,
                input_names=["sample", "timestep", "cond"],
                output_names=["eps"],
                dynamo=False,
            )
        opts = onnxruntime.SessionOptions()
        opts.intra_op_num_threads = opts.inter_op_num_threads = 1
        self.session = onnxruntime.InferenceSession(buf.getvalue(), opts, providers=["CPUExecutionProvider"])

    def __call__(self, sample: torch.Tensor, timestep, cond: torch.Tensor) -> torch.Tensor:
        feeds = {
            "sample": sample.detach().cpu().numpy().astype(np.float32, copy=False),
            "timestep": np.asarray(timestep, dtype=np.int64).reshape(1),
            "cond": cond.detach().cpu().numpy().astype(np.float32, copy=False),
        }
        return torch.from_numpy(self.session.run(None, feeds)[0])


class SteeredPolicy(PinchBotPolicy):
    """``PinchBotPolicy`` whose chunks start from the actor's noise; ``actor=None``: the base's own noise.

    ``observe(obs)`` -> the actor's observation (cond_dim,) float32; ``decode(cond, action, obs)`` -> the
    chunk (horizon, 8) in physical units for an action in [-1, 1]^(horizon*8). Same action queue as the base.
    """

    def __init__(self, model, normalizer, actor: NoiseActor | None, max_sigma: float, device="cpu", seed=0):
        super().__init__(model, normalizer, device=device, seed=seed)
        if not max_sigma > 0:
            raise ValueError(f"max_sigma must be > 0, got {max_sigma}")
        self.max_sigma = float(max_sigma)
        self.actor = actor.to(self.device).eval() if actor is not None else None
        self.obs_dim = int(model.cond_dim)
        self.action_dim = int(self.horizon * ACTION_DIM)
        self._decoder = None

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed=seed)
        if seed is not None:
            self._point_choice.clear()  # the cloud subsets follow the seed, as in a freshly loaded policy

    def observe(self, observation: dict) -> np.ndarray:
        """The condition vector (cond_dim,) float32 of an observation (the actor's input)."""
        with torch.no_grad():
            cond = self.model.condition(self._observation_batch(observation))
        return cond[0].float().cpu().numpy()

    def decode(self, cond, action, observation: dict) -> np.ndarray:
        """cond (cond_dim,) of ``observation`` and action (horizon*8,) in [-1, 1] -> chunk (horizon, 8)
        in physical units (``to_physical``: the observation's previous action anchors a "polar-step"
        chunk and the canonical rotation)."""
        a = np.clip(np.asarray(action, dtype=np.float32).reshape(self.horizon, ACTION_DIM), -1.0, 1.0)
        c = torch.as_tensor(np.asarray(cond, dtype=np.float32)[None], device=self.device)
        noise = torch.as_tensor(self.max_sigma * a[None], device=self.device)
        with torch.no_grad():
            chunk = self.model.sample(c, self.scheduler, self.generator, noise=noise, unet=self.decoder())[0]
        return self.to_physical(chunk, observation)

    def decoder(self):
        """The denoising network ``decode`` runs. For a diffusion policy on the CPU with ONNX Runtime
        installed (``pinchbot[rl]``): the base's U-Net exported to ONNX once, on the first call
        (:class:`OnnxUNet`), which runs a batch of one in 0.3-0.4x the time of the eager U-Net (most of
        an eager call is the dispatch of small layers; ``benchmarks/bench_steer.py``) and agrees with it
        to ~1e-6 (``tests/test_steer.py``); the exported copy keeps the weights of that first call (the
        base policy is frozen while it is steered). Otherwise (no ONNX Runtime, a GPU, a regression
        policy) ``None``: the model's own U-Net."""
        if self._decoder is None and self.cfg.objective == "diffusion" and self.device.type == "cpu":
            try:
                self._decoder = OnnxUNet(self.model.unet, self.horizon, self.obs_dim)
            except ImportError:
                self._decoder = False
        return self._decoder or None

    def act(self, cond) -> np.ndarray:
        """The actor's deterministic action (horizon*8,) in [-1, 1] for a condition vector."""
        c = torch.as_tensor(np.asarray(cond, dtype=np.float32)[None], device=self.device)
        with torch.no_grad():
            return self.actor(c)[0].cpu().numpy()

    def predict_chunk(self, observation: dict) -> np.ndarray:
        if self.actor is None:
            return super().predict_chunk(observation)
        cond = self.observe(observation)
        return self.decode(cond, self.act(cond), observation)


def steer_spec(obs_dim: int, action_dim: int, max_sigma: float, net_arch, activation: str) -> dict:
    """The JSON of ``steer.json``: what rebuilds the actor."""
    return {
        "format": STEER_FORMAT,
        "obs_dim": int(obs_dim),
        "action_dim": int(action_dim),
        "max_sigma": float(max_sigma),
        "net_arch": [int(w) for w in net_arch],
        "activation": activation,
    }


def load_actor(run_dir: str | Path) -> tuple[NoiseActor, dict]:
    """(actor with the run's latest weights, steer spec) of a steering run directory."""
    run = Path(run_dir)
    spec = read_json(run / STEER_SPEC)
    if spec.get("format") != STEER_FORMAT:
        raise ValueError(f"{run / STEER_SPEC}: unknown steering format {spec.get('format')!r}")
    actor = NoiseActor(spec["obs_dim"], spec["action_dim"], spec["net_arch"], spec["activation"])
    path = run / ACTOR
    if not path.exists():
        raise FileNotFoundError(f"{path}: no actor weights yet (the steering run has not checkpointed)")
    state, _ = load_weights(path)
    load_state_dict_checked(actor, state, what=str(path))
    return actor, spec


def steered_from_base(base: PinchBotPolicy, actor: NoiseActor | None, max_sigma: float) -> SteeredPolicy:
    """A ``SteeredPolicy`` sharing ``base``'s model and normaliser."""
    return SteeredPolicy(base.model, base.normalizer, actor, max_sigma, device=base.device, seed=base.seed)
