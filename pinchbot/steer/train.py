"""``steer(base_run, out_dir, SteerConfig(...))``: DSRL latent-noise steering with Stable-Baselines3 SAC.

SAC runs on :class:`pinchbot.steer.env.NoiseSteeringEnv` (action = the base policy's initial DDIM
noise / ``max_sigma``, one per replanning; the base weights stay frozen). This is DSRL's noise-space
SAC (the paper's plain variant, not its noise-aliasing DSRL-NA, which needs a second critic on the
executed actions).

The run directory (see :mod:`pinchbot.policy.steered` for what ``load_policy`` reads):

* ``policy.yaml``, ``normalizer.json``, ``ema.safetensors``: copies of the base run's;
* ``steer.json`` + ``actor.safetensors``: the actor, rewritten at every checkpoint;
* ``config.yaml``: the ``SteerConfig``, the base's hash and the current actor's (so evaluations tell
  checkpoints apart); ``goals/``: the training goal clouds (demonstrator seeds ``STEER_SEED_BASE`` + ...,
  never those of evaluation);
* ``state/``: ``sac.safetensors`` (actor, critics, targets, optimisers, entropy coefficient, every RNG
  state, counters, the episode log; via ``utils.checkpoint.save_state``), ``replay_<step>.npz`` (the
  filled replay buffer);
  nothing is pickled, SB3's own ``.save()`` zip is not used; the SAC state is written last and
  names its replay file (``replay_<step>.npz``), so a kill mid-checkpoint leaves the previous one whole;
* ``log.csv``: one row per episode (steps, pinches, return, final CD, stop, wall time);
  ``learning_curve.png``; ``run.json``: the budget when finished;
* ``tb/``: TensorBoard events against SAC transitions: per episode its return, final CD and pinches
  and SAC's losses (the mean over the episode's gradient steps), per checkpoint the simulator's share
  of the loop's wall time.

Checkpoints are taken at episode boundaries (every ``checkpoint_every`` episodes and at the end), so
a killed run, started again with the same command, continues from its last checkpoint and replays
exactly what the uninterrupted run would have done (episodes are numbered, every RNG is restored).
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib
import random
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from pinchbot.config import check, from_dict, to_dict
from pinchbot.control.rollout import RolloutConfig
from pinchbot.frames import CYLINDER_HEIGHT_RANGE_M
from pinchbot.policy import run_dir as rd
from pinchbot.policy.steered import ACTOR, STEER_SPEC, steer_spec
from pinchbot.sim.demonstrator import EXTRAPOLATED_RANGE_M, demonstrate
from pinchbot.steer.env import RewardConfig, SteerGoal
from pinchbot.steer.log import plot_learning_curve, write_log
from pinchbot.steer.vec import PIPE_ERRORS, as_loop_env, steer_vec_env
from pinchbot.utils.checkpoint import copy_verified, load_state, save_state, save_weights
from pinchbot.utils.io import atomic_write_bytes, atomic_write_json, atomic_write_text, read_json
from pinchbot.utils.lock import hold
from pinchbot.utils.tensorboard import tensorboard_writer

# Training goals are demonstrated with seeds from here (evaluation: 10_000-23_099, demonstrator
# re-runs +500_000): goal d mm, height index i, variant k -> STEER_SEED_BASE + 1000 * d + 10 * i + k.
STEER_SEED_BASE = 700_000
STATE_DIR = "state"
SAC_STATE = "sac.safetensors"
RL_EXTRA = "pip install 'pinchbot[rl]'"


@dataclass
class SteerConfig:
    """A steering run. Steps are replannings (SAC transitions), each executing up to n_action_steps pinches.

    goals_cm: goal diameters [cm], 6-13 (outside 7-12 the demonstrator's plan is extrapolated).
    heights_m: initial cylinders; goal_variants: demonstrator goals per (goal, height).
    steps: SAC transitions in all; max_sigma: noise bound in standard deviations (DSRL's action
    magnitude); net_arch / activation: actor and critic MLPs. learning_starts: uniform random noise
    first. checkpoint_every: episodes between checkpoints. env_worker: the env (decode + simulator) in
    a worker process, SAC's gradient steps in this one at the same time (the same numbers as in one
    process, ``pinchbot.steer.vec``; faster on two or more cores).
    """

    goals_cm: tuple = (6.0,)
    heights_m: tuple = (0.055, 0.065, 0.075)
    goal_variants: int = 2
    steps: int = 2000
    seed: int = 0
    max_sigma: float = 1.5
    net_arch: tuple = (256, 256)
    activation: str = "relu"
    learning_rate: float = 3e-4
    batch_size: int = 256
    learning_starts: int = 100
    discount: float = 0.97
    tau: float = 0.005
    gradient_steps: int = 1
    checkpoint_every: int = 5
    env_worker: bool = True
    reward: RewardConfig = field(default_factory=RewardConfig)
    rollout: RolloutConfig = field(default_factory=RolloutConfig)

    def __post_init__(self):
        self.goals_cm = tuple(float(g) for g in self.goals_cm)
        self.heights_m = tuple(float(h) for h in self.heights_m)
        self.net_arch = tuple(int(w) for w in self.net_arch)
        lo, hi = (100 * d for d in EXTRAPOLATED_RANGE_M)
        check(
            len(self.goals_cm) > 0 and all(lo <= g <= hi for g in self.goals_cm),
            f"steer.goals_cm must be diameters in cm within {lo:g}-{hi:g}, got {self.goals_cm}",
        )
        hlo, hhi = CYLINDER_HEIGHT_RANGE_M
        check(
            len(self.heights_m) > 0 and all(hlo <= h <= hhi for h in self.heights_m),
            f"steer.heights_m must be in {hlo:g}-{hhi:g} m, got {self.heights_m}",
        )
        check(1 <= self.goal_variants <= 10, f"steer.goal_variants must be in 1-10, got {self.goal_variants}")
        check(self.steps >= 1, f"steer.steps must be >= 1, got {self.steps}")
        check(self.max_sigma > 0, f"steer.max_sigma must be > 0, got {self.max_sigma}")
        check(self.checkpoint_every >= 1, "steer.checkpoint_every must be >= 1")
        check(self.activation in ("relu", "tanh"), f"steer.activation: relu or tanh, got {self.activation!r}")
        if isinstance(self.reward, dict):
            self.reward = from_dict(RewardConfig, self.reward, "reward.")
        if isinstance(self.rollout, dict):
            self.rollout = from_dict(RolloutConfig, self.rollout, "rollout.")


def _sb3():
    """Stable-Baselines3, once the whole ``rl`` extra is known to be there (ONNX and ONNX Runtime decode
    the frozen U-Net): a missing part is one sentence naming it and the install, before any work."""
    try:
        import stable_baselines3
    except ImportError as e:
        raise ImportError(f"pinchbot steer needs Stable-Baselines3: {RL_EXTRA}") from e
    for name in ("onnx", "onnxruntime"):
        try:
            importlib.import_module(name)
        except ImportError as e:
            raise ImportError(f"pinchbot steer needs {name} (the frozen policy's decoder): {RL_EXTRA}") from e
    return stable_baselines3


def training_goals(cfg: SteerConfig, cache_dir: Path) -> list[SteerGoal]:
    """The demonstrator goals of the run (cached as .npz in ``cache_dir``)."""
    cache_dir.mkdir(parents=True, exist_ok=True)
    goals = []
    for d in cfg.goals_cm:
        for i, h in enumerate(cfg.heights_m):
            for k in range(cfg.goal_variants):
                seed = STEER_SEED_BASE + 1000 * round(d * 10) + 10 * i + k
                path = cache_dir / f"goal_h{round(h * 1e4):04d}_d{round(d * 10):03d}mm_s{seed}.npz"
                if path.exists():
                    with np.load(path) as z:
                        cloud = z["cloud"]
                else:
                    cloud = demonstrate(h, d / 100, seed=seed, extrapolate=True).clouds[-1]
                    atomic_write_bytes(path, _npz(cloud=cloud))
                goals.append(SteerGoal(d, h, np.asarray(cloud, np.float32)))
    return goals


def _npz(**arrays) -> bytes:
    import io

    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _make_sac(env, cfg: SteerConfig):
    """SB3 SAC on ``env`` (a ``NoiseSteeringEnv`` or the loop's ``steer_vec_env``), its gradient steps
    taken by the env wrapper while the env steps (``pinchbot.steer.vec``), after ``learning_starts``
    transitions as SB3's own loop would."""
    _sb3()
    from stable_baselines3 import SAC

    env = as_loop_env(env)

    class CheckpointedSAC(SAC):
        """SAC calling ``checkpoint_hook(self)`` between loop iterations (after the last update)."""

        checkpoint_hook = None

        def collect_rollouts(self, *args, **kwargs):
            if self.checkpoint_hook is not None:
                self.checkpoint_hook(self)
            return super().collect_rollouts(*args, **kwargs)

    model = CheckpointedSAC(
        "MlpPolicy",
        env,
        learning_rate=cfg.learning_rate,
        buffer_size=cfg.steps,
        learning_starts=cfg.learning_starts,
        batch_size=cfg.batch_size,
        tau=cfg.tau,
        gamma=cfg.discount,
        train_freq=1,
        gradient_steps=0,  # taken by env.update instead
        policy_kwargs=dict(
            net_arch=list(cfg.net_arch),
            activation_fn=torch.nn.ReLU if cfg.activation == "relu" else torch.nn.Tanh,
        ),
        seed=cfg.seed,
        device="cpu",
        verbose=0,
    )

    def update():
        if model.num_timesteps > model.learning_starts:
            model.train(gradient_steps=cfg.gradient_steps, batch_size=cfg.batch_size)
            model.policy.set_training_mode(False)

    env.update = update
    return model


def _sac_state(model) -> dict:
    return {
        "policy": model.policy.state_dict(),
        "actor_opt": model.actor.optimizer.state_dict(),
        "critic_opt": model.critic.optimizer.state_dict(),
        "log_ent_coef": model.log_ent_coef.detach().clone(),
        "ent_opt": model.ent_coef_optimizer.state_dict(),
        "torch_rng": torch.get_rng_state(),
        "numpy_rng": [int(v) if i < 2 else float(v) for i, v in enumerate(np.random.get_state()[2:])],
        "numpy_rng_keys": torch.as_tensor(np.random.get_state()[1].astype(np.int64)),
        "python_rng": [list(random.getstate()[1]), random.getstate()[2]],
        "space_rng": model.action_space.np_random.bit_generator.state,
        "num_timesteps": int(model.num_timesteps),
        "n_updates": int(model._n_updates),
        "episode_num": int(model._episode_num),
    }


def _restore_sac(model, state: dict) -> None:
    model.policy.load_state_dict(state["policy"])
    model.actor.optimizer.load_state_dict(state["actor_opt"])
    model.critic.optimizer.load_state_dict(state["critic_opt"])
    with torch.no_grad():
        model.log_ent_coef.copy_(state["log_ent_coef"])
    model.ent_coef_optimizer.load_state_dict(state["ent_opt"])
    torch.set_rng_state(state["torch_rng"])
    pos, has_gauss, cached = state["numpy_rng"]
    keys = state["numpy_rng_keys"].numpy().astype(np.uint32)
    np.random.set_state(("MT19937", keys, int(pos), int(has_gauss), float(cached)))
    py_state, py_gauss = state["python_rng"]
    random.setstate((3, tuple(int(v) for v in py_state), py_gauss))
    model.action_space.np_random.bit_generator.state = state["space_rng"]
    model.num_timesteps = state["num_timesteps"]
    model._n_updates = state["n_updates"]
    model._episode_num = state["episode_num"]


_BUFFER_KEYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def _save_buffer(path: Path, buf) -> None:
    n = buf.buffer_size if buf.full else buf.pos
    atomic_write_bytes(
        path, _npz(pos=buf.pos, full=buf.full, **{k: getattr(buf, k)[:n] for k in _BUFFER_KEYS})
    )


def _load_buffer(path: Path, buf) -> None:
    with np.load(path) as z:
        for k in _BUFFER_KEYS:
            arr = z[k]
            getattr(buf, k)[: len(arr)] = arr
        buf.pos, buf.full = int(z["pos"]), bool(z["full"])


def _actor_state(model) -> dict:
    return {k: v for k, v in model.actor.state_dict().items() if k.startswith(("latent_pi.", "mu."))}


def _write_actor(out: Path, model, cfg: SteerConfig, base_sha: str, step: int):
    save_weights(out / ACTOR, _actor_state(model), {"num_timesteps": step})
    obs_dim, action_dim = model.observation_space.shape[0], model.action_space.shape[0]
    atomic_write_json(
        out / STEER_SPEC, steer_spec(obs_dim, action_dim, cfg.max_sigma, cfg.net_arch, cfg.activation)
    )
    import yaml

    doc = {"steer": to_dict(cfg), "base_sha256": base_sha, "actor_sha256": _sha(out / ACTOR), "step": step}
    atomic_write_text(out / rd.CONFIG, yaml.safe_dump(doc, sort_keys=False))


def _copy_base(base_run: Path, out: Path) -> str:
    """Copy the base run's runtime files into ``out``; -> their hash."""
    h = hashlib.sha256()
    for name in (rd.POLICY_SPEC, rd.NORMALIZER, rd.EMA):
        src = base_run / name
        if not src.exists():
            raise FileNotFoundError(f"{src}: missing; is {base_run} a finished `pinchbot train` run?")
        if not (out / name).exists():
            copy_verified(src, out / name)
        elif (out / name).read_bytes() != src.read_bytes():  # the base was retrained at the same path
            raise ValueError(
                f"{out} steers another version of {base_run} (its {name} changed since the steering run "
                "started); steer the new base into a new --out"
            )
        h.update(name.encode() + b"\0" + (out / name).read_bytes())
    return h.hexdigest()


def steer(base_run: str | Path, out_dir: str | Path, cfg: SteerConfig | None = None, progress=print) -> dict:
    """Train (or resume) a steering run; -> the run summary (also ``run.json``)."""
    cfg = cfg or SteerConfig()
    base_run, out = Path(base_run), Path(out_dir)
    _sb3()
    if not (base_run / rd.POLICY_SPEC).exists():
        raise FileNotFoundError(f"{base_run}: not a trained policy run (no {rd.POLICY_SPEC})")
    if (base_run / STEER_SPEC).exists():
        raise ValueError(f"{base_run}: is itself a steering run; steer a `pinchbot train` run")
    out.mkdir(parents=True, exist_ok=True)
    marker = out / "steer_config.json"
    # env_worker changes where the env runs, not the numbers: a run may resume either way.
    settings = {k: v for k, v in asdict(cfg).items() if k != "env_worker"}
    wanted = {"config": settings, "base": str(base_run.resolve())}
    if marker.exists():
        if read_json(marker) != json_roundtrip(wanted):
            raise ValueError(f"{out}: holds a steering run with other settings or base (see {marker})")
    elif any(out.iterdir()):
        raise FileExistsError(f"{out}: exists and is not a steering run of these settings")
    else:
        atomic_write_json(marker, wanted)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # same numbers at any core count (see eval.runner)
    try:
        with hold(out, "the steering run"):
            return _steer(base_run, out, cfg, progress)
    finally:
        torch.set_num_threads(threads)


def _steer(base_run: Path, out: Path, cfg: SteerConfig, progress) -> dict:
    base_sha = _copy_base(base_run, out)
    env = steer_vec_env(base_run, training_goals(cfg, out / "goals"), cfg)
    try:
        return _learn(env, out, cfg, base_sha, progress)
    finally:
        # after a Ctrl-C the worker has gone already: its pipe's error must not hide the interrupt
        with contextlib.suppress(*PIPE_ERRORS):
            env.close()


class _TensorBoardLog:
    """The run's TensorBoard events (``tb/``; x = SAC transitions): ``episode/return``,
    ``episode/final_cd_mm``, ``episode/pinches``; ``sac/actor_loss``, ``sac/critic_loss``,
    ``sac/ent_coef``, ``sac/ent_coef_loss`` (means over the episode's gradient steps, read from SB3's
    logger after each one); ``loop/simulator_share`` at each checkpoint."""

    SAC = ("actor_loss", "critic_loss", "ent_coef", "ent_coef_loss")

    def __init__(self, out: Path, model):
        self.writer = tensorboard_writer(out, int(model.num_timesteps))
        self.n_updates, self.sac = model._n_updates, {}

    def gradient_step(self, model) -> None:
        if self.writer is None or model._n_updates == self.n_updates:
            return
        self.n_updates = model._n_updates
        for name in self.SAC:
            value = model.logger.name_to_value.get(f"train/{name}")
            if value is not None:
                self.sac.setdefault(name, []).append(float(value))

    def episode(self, step: int, info: dict) -> None:
        if self.writer is None:
            return
        for tag, key in (
            ("return", "episode_return"),
            ("final_cd_mm", "final_cd_mm"),
            ("pinches", "pinches"),
        ):
            self.writer.add_scalar(f"episode/{tag}", float(info[key]), step)
        for name, values in self.sac.items():
            self.writer.add_scalar(f"sac/{name}", float(np.mean(values)), step)
        self.sac = {}

    def simulator_share(self, step: int, share: float) -> None:
        if self.writer is not None:
            self.writer.add_scalar("loop/simulator_share", share, step)
            self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


def _learn(env, out: Path, cfg: SteerConfig, base_sha: str, progress) -> dict:
    model = _make_sac(env, cfg)
    state_dir = out / STATE_DIR
    log, wall0 = [], 0.0
    if (state_dir / SAC_STATE).exists():
        state, meta = load_state(state_dir / SAC_STATE)
        _load_buffer(state_dir / meta["replay"], model.replay_buffer)
        _restore_sac(model, state)
        env.env_method("set_counters", meta["next_episode"], meta["pinches"], meta.get("sim_s", 0.0))
        wall0, log = meta["wall_s"], list(meta["log"])
        progress(f"steer: resuming {out} at step {model.num_timesteps} (episode {meta['next_episode']})")
    t0 = time.perf_counter()
    tb = _TensorBoardLog(out, model)

    def wall() -> float:
        return wall0 + time.perf_counter() - t0

    last = {"episodes": len(log)}

    def checkpoint(m, force=False):
        if not force and len(log) - last["episodes"] < cfg.checkpoint_every:
            return
        counters = env.env_method("counters")[0]
        if not force and counters["actions"] != 0:
            return
        state_dir.mkdir(exist_ok=True)
        # At a boundary the env has already begun the next episode: a resume replays its reset.
        next_ep = counters["episode"] if counters["actions"] == 0 else counters["next_episode"]
        # The replay buffer goes to a file of its own step; the SAC state, written last and atomically,
        # names it and holds the episode log, so a kill at any moment leaves one consistent checkpoint.
        replay = f"replay_{int(m.num_timesteps):08d}.npz"
        _save_buffer(state_dir / replay, m.replay_buffer)
        meta = {
            "next_episode": next_ep,
            "pinches": counters["pinches"],
            "sim_s": counters["sim_s"],
            "wall_s": wall(),
            "replay": replay,
            "log": log,
        }
        save_state(state_dir / SAC_STATE, _sac_state(m), meta)
        for old in state_dir.glob("replay_*.npz"):
            if old.name != replay:
                old.unlink()
        write_log(out, log)
        _write_actor(out, m, cfg, base_sha, int(m.num_timesteps))
        last["episodes"] = len(log)
        tb.simulator_share(int(m.num_timesteps), counters["sim_s"] / max(wall(), 1e-9))

    from stable_baselines3.common.callbacks import BaseCallback

    class EpisodeLog(BaseCallback):
        def _on_step(self) -> bool:
            tb.gradient_step(self.model)
            for info, done in zip(self.locals["infos"], self.locals["dones"]):
                if done and "final_cd_mm" in info:
                    log.append(
                        {
                            "episode": info["episode_index"],
                            "step": int(self.num_timesteps),
                            "pinches": info["pinches"],
                            "return": info["episode_return"],
                            "final_cd_mm": info["final_cd_mm"],
                            "n_actions": info["n_actions"],
                            "stopped": int(info["stopped"]),
                            "torn": int(info["torn"]),
                            "wall_s": wall(),
                        }
                    )
                    tb.episode(int(self.num_timesteps), info)
                    if len(log) % 10 == 0:
                        progress(
                            f"steer: step {self.num_timesteps}/{cfg.steps} episode {len(log)} "
                            f"final CD {info['final_cd_mm']:.2f} mm, {info['pinches']} pinches, "
                            f"{wall():.0f} s"
                        )
            return True

    model.checkpoint_hook = checkpoint
    # SB3's own logger: nothing written (by default it makes a folder under /tmp per learn call);
    # this run's episode log and checkpoints are its record.
    from stable_baselines3.common.logger import Logger

    model.set_logger(Logger(folder=None, output_formats=[]))
    remaining = cfg.steps - int(model.num_timesteps)
    if remaining > 0:
        model.learn(total_timesteps=remaining, callback=EpisodeLog(), reset_num_timesteps=False)
    checkpoint(model, force=True)
    tb.close()
    counters = env.env_method("counters")[0]
    summary = {
        "steps": int(model.num_timesteps),
        "episodes": len(log),
        "pinches": int(counters["pinches"]),
        "wall_s": wall(),
        "pinches_per_s": counters["pinches"] / max(wall(), 1e-9),
        # the loop's pinch rate over the simulator's own on the same pinches (1: nothing else waits)
        "simulator_share": counters["sim_s"] / max(wall(), 1e-9),
    }
    atomic_write_json(out / "run.json", summary)
    plot_learning_curve(out)
    return summary


def json_roundtrip(x):
    import json

    return json.loads(json.dumps(x))
