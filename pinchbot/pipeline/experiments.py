"""The paper's experiments in simulation, one command each: ``pinchbot experiment NAME --out DIR``.

Everything an experiment needs is built on demand and cached under ``DIR`` so that a second run, or
another experiment in the same folder, reuses it (an existing finished item is never redone; an
interrupted one resumes):

    DIR/data/demos.zarr        training demonstrations (demonstrator, seeds 0..n-1; eval seeds >= 17000)
    DIR/pretrain/<encoder>/    reconstruction-pre-trained encoders (built-in offline corpus)
    DIR/runs/<variant>/        trained policies (encoder x guidance x conditioning x objective x pre-training)
    DIR/evals/<variant>[-noproj]/  closed-loop evaluations (episode JSON + clouds)
    DIR/goals/                 the held-out goal demonstrations, shared by every evaluation
    DIR/tables/                table1/2/3 .md + .csv;   DIR/figures/  PNGs

Every table ends with a "Demonstrator (reference)" row: the scripted demonstrator's own run towards
each goal with another seed, i.e. how close a good closed-loop sculptor gets in this simulator (the
goals are themselves demonstrator results, so this row is the simulator's variability floor).

Budgets (:data:`BUDGETS`): ``small`` fits one experiment in <= 45 minutes on a 2-core CPU (few
demonstrations, small encoders and U-Net, a few hundred training steps, DDIM-10 inference, 2 runs
per goal); ``cpu`` trains every policy like the demo's (6000 steps) and evaluates 9 episodes per cell
(Tables I-III and the figures: 1 h 43 min on 2 idle cores with ``jobs=2``); ``paper`` is the full
protocol (20 demonstrations, paper-size networks, 3 runs) for a GPU; ``tiny`` is a smoke test of the
whole pipeline.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from pinchbot.config import load_config
from pinchbot.control.projection import ProjectionConfig
from pinchbot.control.rollout import RolloutConfig
from pinchbot.data.store_writer import write_episodes
from pinchbot.eval import eval_dir as ed
from pinchbot.eval.claims import claims_table
from pinchbot.eval.goals import goal_specs
from pinchbot.eval.runner import EvalConfig, evaluate
from pinchbot.eval.tables import TableRow, ablation_table, actions_table, results_table
from pinchbot.frames import BOWL_DIAMETER_RANGE_M, CYLINDER_HEIGHT_RANGE_M
from pinchbot.models.encoders import EncoderConfig
from pinchbot.models.pretrain import PretrainConfig, pretrain
from pinchbot.pipeline.budgets import BUDGETS, Budget, Variant, table1_spec, table3_spec, variant_overrides
from pinchbot.pipeline.paper_figures import shapes_figures, tsne_figure
from pinchbot.policy.run_dir import read_run_info
from pinchbot.policy.train import TrainConfig, train_policy
from pinchbot.sim.camera_episodes import observe_store
from pinchbot.sim.demonstrator import demonstrate
from pinchbot.sim.env import OBSERVATIONS
from pinchbot.utils.executor import LocalExecutor
from pinchbot.utils.io import atomic_write_json, check_marked_block, read_json, replace_marked_block
from pinchbot.utils.lock import FolderLock

# Planning figures, measured on 2 idle cores (docs/experiments.md, "Running them"; docs/training.md):
# the cpu-small networks' training speed [samples/s] by encoder and batch size, one policy at a time
# (torch's default 2 threads) and per policy when two train at a time (``--jobs 2``, one thread each):
# batch 16 fp32 (the cpu budget until 2026-12-21; bf16 and ``train.malloc=keep`` make them lower
# bounds) and batch 64 with bf16 and ``train.malloc=keep`` (the recipe). Other batch sizes take the
# nearest. Then one closed-loop action of an evaluation episode [s, one worker] and one demonstration /
# demonstrator episode [s].
CPU_TRAIN_SAMPLES_PER_S = {
    16: {"pointnet": 184.0, "pointbert": 122.0},
    64: {"pointnet": 370.0, "pointbert": 135.0},
}
CPU_TRAIN_SAMPLES_PER_S_2JOBS = {
    16: {"pointnet": 176.0, "pointbert": 72.0},
    64: {"pointnet": 290.0, "pointbert": 80.0},
}


def train_samples_per_s(encoder: str, batch_size: int, jobs: int = 1) -> float:
    """The planning figure for a policy of ``encoder`` at ``batch_size`` (the nearest measured batch)
    when ``jobs`` train at a time (more than 2 count as 2: the figures are for 2 cores)."""
    rates = CPU_TRAIN_SAMPLES_PER_S if jobs == 1 else CPU_TRAIN_SAMPLES_PER_S_2JOBS
    return rates[min(rates, key=lambda batch: abs(batch - batch_size))][encoder]


# Pre-training steps/s (its own batch: ``pretrain_overrides``), measured with the fp32 trainer.
CPU_PRETRAIN_STEPS_PER_S = {"pointnet": 11.5, "pointbert": 7.6}
CPU_EVAL_S_PER_ACTION = {"oracle": 0.25, "cameras": 0.45}
DEMONSTRATION_S = 1.5


@dataclass
class Experiment:
    """Shared cache and builders of one experiment folder.

    shared: a folder whose ``pretrain/`` and ``goals/`` are used instead of ``out``'s (the scaling
    experiment's sub-experiments share one pre-trained encoder and one goal cache)."""

    out: Path
    budget: Budget
    workers: int | None = None
    log: list = field(default_factory=list)
    shared: Path | None = None

    def __post_init__(self):
        self.out = Path(self.out)
        if self.budget.observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {OBSERVATIONS}, got {self.budget.observation!r}")
        self.out.mkdir(parents=True, exist_ok=True)
        # Policies and evaluations are cached by variant name: one folder holds one observation mode.
        mark = self.out / "observation.txt"
        seen = mark.read_text().strip() if mark.exists() else None
        if seen not in (None, self.budget.observation):
            raise ValueError(
                f"{self.out} holds results with {seen} observations; use another --out for "
                f"--observation {self.budget.observation}"
            )
        if seen is None:
            mark.write_text(self.budget.observation + "\n")
        check_budget_record(self.out, self.budget)
        self.shared = Path(self.shared) if self.shared is not None else self.out

    def say(self, msg: str) -> None:
        print(f"[experiment {time.strftime('%H:%M:%S')}] {msg}", flush=True)

    # ---------------------------------------------------------------- data, encoders, policies
    def demos(self) -> Path:
        """The training demonstrations' store; with ``budget.observation == "cameras"`` the same
        demonstrations seen through the simulated camera rig (``data/demos-cameras.zarr``)."""
        path = self._oracle_demos()
        if self.budget.observation == "cameras":
            workers = self.workers or self.budget.workers
            return observe_store(path, path.with_name("demos-cameras.zarr"), workers=workers, say=self.say)
        return path

    def _oracle_demos(self) -> Path:
        path = self.out / "data" / "demos.zarr"
        if path.exists():
            return path
        b = self.budget
        rng = np.random.default_rng(0)
        diameters = np.linspace(*BOWL_DIAMETER_RANGE_M, b.n_demos) if b.n_demos > 1 else np.array([0.10])
        heights = rng.uniform(*CYLINDER_HEIGHT_RANGE_M, b.n_demos)
        self.say(f"collecting {b.n_demos} demonstrations (seeds 0..{b.n_demos - 1})")
        eps = [
            demonstrate(height_m=float(h), diameter_m=float(d), seed=i)
            for i, (h, d) in enumerate(zip(heights, diameters))
        ]
        write_episodes(path, eps)
        return path

    def _encoder_dir(self, encoder: str) -> tuple[Path, bool]:
        """(the pre-trained encoder's folder, whether its pre-training finished)."""
        out = self.shared / "pretrain" / encoder
        return out, (out / "encoder.safetensors").exists() and (out / "metrics.json").exists()

    def pretrained_encoder(self, encoder: str) -> Path:
        out, done = self._encoder_dir(encoder)
        if done:
            return out
        self.say(f"pre-training {encoder} ({self.budget.pretrain_steps} steps)")
        cfg = PretrainConfig(
            encoder=EncoderConfig(name=encoder, preset=self.budget.encoder_preset),
            steps=self.budget.pretrain_steps,
            device="auto",
            **dict(self.budget.pretrain_overrides),
        )
        pretrain(cfg, out, resume=True, progress=True)
        return out

    def _run(self, v: Variant) -> tuple[Path, dict | None]:
        """(the variant's run folder, its run.json or None)."""
        run = variant_run_dir(self.out, v)
        return run, read_run_info(run) if run.exists() else None

    def train_config(self, v: Variant, pretrained: Path | None = None) -> TrainConfig:
        """The variant's training config under this budget (``pretrained``: the encoder to start from)."""
        overrides = list(self.budget.train_overrides) + variant_overrides(v, self.budget)
        if pretrained is not None:
            overrides.append(f"policy.pretrained={pretrained}")
        return load_config(TrainConfig, self.budget.train_preset, overrides)

    def policy(self, v: Variant, progress: bool = True) -> Path:
        run, info = self._run(v)
        if info and info.get("finished"):
            return run
        cfg = self.train_config(v, self.pretrained_encoder(v.encoder) if v.pretrained else None)
        data = self.demos()
        self.say(f"training {v.name}")
        train_policy(cfg, data, run, resume=True, progress=progress)
        return run

    def _prepare(self, variants) -> None:
        """What policies trained in worker processes share, built here first, once: the
        demonstrations and the pre-trained encoders."""
        self.demos()
        for enc in sorted({v.encoder for v in variants if v.pretrained}):
            self.pretrained_encoder(enc)

    def policy_in_worker(self, v: Variant) -> Path:
        """:meth:`policy` in a fresh worker process with this one's torch threads (the demo's). The
        slower training measured in the process that had collected and pre-trained (4.8 against 6.2
        steps/s) was the allocator's, not the process's: a fresh worker still trained at 4.2 steps/s
        until ``train.malloc=keep`` (docs/training.md); the worker keeps the training's allocator
        settings out of the demo's own process."""
        import torch

        run, info = self._run(v)
        if info and info.get("finished"):
            return run
        self._prepare([v])
        item = (self.out, self.budget, self.shared, v, True)
        threads = torch.get_num_threads()
        for _ in LocalExecutor(1, fresh=True).map_unordered(_train_job, [item], _torch_threads, (threads,)):
            pass
        return run

    def _untrained(self, spec: list) -> list[Variant]:
        return [
            v for v in dict.fromkeys(v for _, v, _ in spec) if not (self._run(v)[1] or {}).get("finished")
        ]

    def train_missing(self, spec: list, jobs: int = 1) -> None:
        """Train the policies of these table rows that are not finished yet, ``jobs`` at a time, each in
        its own process with ``cpu_count // jobs`` torch threads (PointBERT's first: they take
        longest). ``jobs=1`` does nothing here: :meth:`rows` trains each policy when it needs it, in
        this process. The demonstrations and pre-trained encoders are built first, once. A policy's
        numbers depend on its torch thread count (the floating-point order), not on the order of jobs.
        """
        if not isinstance(jobs, int) or jobs < 1:
            raise ValueError(f"jobs must be an integer >= 1, got {jobs!r}")
        todo = self._untrained(spec)
        if jobs == 1 or not todo:
            return
        self._prepare(todo)
        todo.sort(key=lambda v: train_samples_per_s(v.encoder, self.train_config(v).train.batch_size, jobs))
        threads = max(1, (os.cpu_count() or 1) // jobs)
        self.say(f"training {len(todo)} policies, {jobs} at a time ({threads} torch thread(s) each)")
        items = [(self.out, self.budget, self.shared, v, False) for v in todo]
        executor = LocalExecutor(min(jobs, len(todo)))
        for n, (i, _) in enumerate(
            executor.map_unordered(_train_job, items, initializer=_torch_threads, initargs=(threads,)), 1
        ):
            self.say(f"trained {todo[i].name} ({n}/{len(todo)})")

    # ---------------------------------------------------------------- evaluations
    def evaluation(self, v: Variant, projection: bool = True, goals_cm=None) -> Path:
        run = self.policy(v)
        b = self.budget
        eval_dir = self._eval_dir(v, projection)
        cfg = EvalConfig(
            goals_cm=tuple(goals_cm or b.goals_cm),
            runs=b.runs,
            heights_m=b.heights_m,
            workers=self.workers or b.workers,
            observation=b.observation,
            rollout=RolloutConfig(max_actions=b.max_actions, projection=ProjectionConfig(enabled=projection)),
        )
        self.say(f"evaluating {eval_dir.name}")
        evaluate(run, eval_dir, cfg, cache_dir=self.shared / "goals")
        return eval_dir

    def _eval_dir(self, v: Variant, projection: bool) -> Path:
        return variant_eval_dir(self.out, v, projection)

    def rows(self, spec: list, goals_cm=None) -> list[TableRow]:
        """Evaluate (training what is missing) every row of a table spec (see :func:`table1_spec`)."""
        return [
            TableRow(labels, self.evaluation(v, proj, goals_cm), self._run(v)[0]) for labels, v, proj in spec
        ]

    def demonstrator_row(self, goals_cm=None) -> TableRow:
        """The scripted demonstrator's own runs towards the same goals (another seed): a reference row
        showing how close a good closed-loop sculptor gets in this simulator."""
        b = self.budget
        eval_dir = self.out / "evals" / "demonstrator"
        cfg = EvalConfig(
            goals_cm=tuple(goals_cm or b.goals_cm), runs=b.runs, heights_m=b.heights_m, workers=1
        )
        evaluate("demonstrator", eval_dir, cfg, cache_dir=self.shared / "goals")
        return TableRow(("Demonstrator", "(reference)"), eval_dir)

    # ---------------------------------------------------------------- the plan
    def plan(self, spec: list, goals_cm=None, jobs: int = 1) -> tuple[list[str], float | None]:
        """What evaluating these table rows (see :func:`table1_spec`) still has to do, one line per
        item, and an upper-bound estimate of its wall time [s] on 2 idle cores (None where the budget
        is not the cpu-small recipe on a CPU, whose speeds were measured: a GPU's are not). jobs: as
        :meth:`train_missing` (more than 2 count as 2: the estimate is for 2 cores)."""
        return self.plan_parts([(spec, goals_cm)], jobs)

    def plan_parts(self, parts: list, jobs: int = 1) -> tuple[list[str], float | None]:
        """:meth:`plan` of several tables at once: ``parts`` = [(table spec, goals_cm or None)]; a
        policy or an episode two tables share (Table III's full method is Table I's binary row) is
        counted once."""
        b = self.budget
        measured = b.device == "cpu" and b.train_preset == "cpu-small"
        workers = self.workers or b.workers
        spec = [row for part, _ in parts for row in part]
        parallel = min(jobs, 2)
        lines, total = [], 0.0

        def item(text: str, seconds: float, share: float = 1.0) -> None:
            nonlocal total
            total += seconds * share
            lines.append(f"{text} (~{format_minutes(seconds)})" if measured else text)

        if not (self.out / "data" / "demos.zarr").exists():
            item(f"collect {b.n_demos} demonstrations", b.n_demos * DEMONSTRATION_S)
        encoders = {v.encoder for _, v, _ in spec if v.pretrained}
        for enc in sorted(encoders):
            if not self._encoder_dir(enc)[1]:
                item(
                    f"pre-train {enc} ({b.pretrain_steps} steps)",
                    b.pretrain_steps / CPU_PRETRAIN_STEPS_PER_S[enc],
                )
        for v in self._untrained(spec):
            _, info = self._run(v)
            tc = self.train_config(v).train
            if tc.epochs is not None:
                lines.append(f"train {v.name}: train.epochs={tc.epochs}")
                continue
            left = tc.steps - int(info.get("step", 0) if info else 0)
            rate = train_samples_per_s(v.encoder, tc.batch_size, parallel)
            item(f"train {v.name}: {left} steps", left * tc.batch_size / rate, share=1 / parallel)
        # Evaluation folder -> (action cap, {episode name: goal spec}); the demonstrator's last.
        wanted: dict = {}
        demonstrator: dict = {}
        for part, goals_cm in parts:
            specs = {s.name: s for s in goal_specs(tuple(goals_cm or b.goals_cm), b.runs, b.heights_m)}
            for _, v, proj in part:
                wanted.setdefault(self._eval_dir(v, proj), (b.max_actions, {}))[1].update(specs)
            demonstrator.update(specs)
        wanted[self.out / "evals" / "demonstrator"] = (None, demonstrator)
        for done, (actions, specs) in wanted.items():
            missing = [s for s in specs.values() if ed.read_record(ed.episode_paths(done, s.name)[0]) is None]
            if missing:
                per = (
                    DEMONSTRATION_S
                    if actions is None
                    else actions * CPU_EVAL_S_PER_ACTION[b.observation] / workers
                )
                cap = "" if actions is None else f", at most {actions} actions each"
                item(f"evaluate {done.name}: {len(missing)} episodes{cap}", len(missing) * per)
        return lines, (total if measured else None)

    def say_plan(self, spec: list, goals_cm=None, jobs: int = 1) -> None:
        lines, seconds = self.plan(spec, goals_cm, jobs)
        est = f", about {format_minutes(seconds)} at most on 2 idle cores" if seconds is not None else ""
        est += f" ({jobs} policies trained at a time)" if jobs > 1 else ""
        self.say(f"plan: {len(lines)} items{est}" + "".join(f"\n    {x}" for x in lines))

    def table1_rows(self) -> list[TableRow]:
        return self.rows(table1_spec())

    def table3_rows(self) -> list[TableRow]:
        return self.rows(table3_spec(), goals_cm=(10.0,))


def variant_run_dir(out: str | Path, v: Variant) -> Path:
    """The training run folder of a variant's policy in an experiment folder."""
    return Path(out) / "runs" / v.name


def variant_eval_dir(out: str | Path, v: Variant, projection: bool = True) -> Path:
    """The evaluation folder of a variant (``-noproj``: evaluated without collision projection)."""
    return Path(out) / "evals" / (v.name + ("" if projection else "-noproj"))


# The README's generated block of the claims' summary (``pinchbot experiment claims --update-readme``).
CLAIMS_README_START = "<!-- claims:start (written by `pinchbot experiment claims --update-readme`) -->"
CLAIMS_README_END = "<!-- claims:end -->"
_CLAIMS_BLOCK = "claims block"


def check_claims_readme(readme: str | Path) -> None:
    """A one-line error, before any work, when ``readme`` cannot take the claims' block."""
    check_marked_block(readme, CLAIMS_README_START, CLAIMS_README_END, _CLAIMS_BLOCK)


EXPERIMENT_LOG = "experiments.json"  # each experiment's runs and wall times, in the experiment folder


def _experiment_log(out: Path) -> dict:
    log = out / EXPERIMENT_LOG
    return read_json(log) if log.exists() else {}


def claims_readme_block(out: Path, table) -> str:
    """The README's block: where the numbers come from (the folder's budgets and the first recorded
    wall time of ``experiment all`` in it, from ``out/experiments.json``: the run from an empty folder
    when the chain made the folder) and the claims' summary by finding."""
    log = _experiment_log(out)
    budgets = sorted({r["budget"] for v in log.values() for r in v["runs"]})
    source = f"budget {', '.join(budgets) or 'not recorded'}"
    chain_runs = log.get("all", {}).get("runs", [])
    if chain_runs:
        source += f"; the first `experiment all` run in it took {chain_runs[0]['wall_time_s'] / 3600:.2f} h"
    return f"From the experiment folder's `tables/claims.md` ({source}):\n\n{table.summary_markdown()}"


def write_claims(out: str | Path, metrics=("cd",), readme: str | Path | None = None) -> list[Path]:
    """``experiment claims``: the paper's claims of Tables I-III tested on the evaluations already in
    ``out`` (it trains and evaluates nothing; :mod:`pinchbot.eval.claims`); writes
    ``out/tables/claims.md`` and ``claims.json`` and returns their paths. ``readme``: also rewrite
    that file's claims block (:data:`CLAIMS_README_START` ... :data:`CLAIMS_README_END`) with the
    summary by finding."""
    out = Path(out)
    if readme is not None:
        check_claims_readme(readme)
    if not (out / "evals").is_dir():
        raise ValueError(
            f"{out} holds no evaluations: run `pinchbot experiment table1` and `table3` with --out {out}"
            " first"
        )
    rows = {}
    for table, spec in (("I", table1_spec()), ("II", table1_spec()), ("III", table3_spec())):
        for labels, v, proj in spec:
            rows[(table, labels)] = TableRow(labels, variant_eval_dir(out, v, proj), variant_run_dir(out, v))
    # Not while another process writes the folder: its evaluations would be read half-finished.
    with FolderLock(out, "the experiment folder"):
        table = claims_table(rows, metrics)
        paths = list(table.write(out / "tables"))
    if readme is not None:
        block = claims_readme_block(out, table)
        paths.append(
            replace_marked_block(readme, CLAIMS_README_START, CLAIMS_README_END, block, _CLAIMS_BLOCK)
        )
    return paths


def run_experiment(
    name: str,
    out: str | Path,
    budget: str = "small",
    workers: int | None = None,
    device: str | None = None,
    observation: str | None = None,
    goals_cm=None,
    heights_m=None,
    jobs: int = 1,
    plan_only: bool = False,
    readme: str | Path | None = None,
) -> list[Path]:
    """Run experiment ``name`` (table1 | table2 | table3 | fig-shapes | fig-tsne | claims); returns
    written paths. ``claims`` only reads the folder (:func:`write_claims`; ``readme``: also rewrite
    that file's claims block, for ``claims`` only); ``plan_only`` prints the
    plan (what is not cached yet, with its time estimate) and returns without running anything.

    jobs: policies trained at a time, each in its own process (see :meth:`Experiment.train_missing`;
    2 on a 2-core CPU trained Table III's six policies in 0.77 of the one-at-a-time estimate).

    observation: what the policies are trained and evaluated on ("oracle" | "cameras"; default the
    budget's): with cameras the demonstrations are observed through the simulated rig.
    goals_cm / heights_m: evaluation goals [cm] (7-12) and initial heights [m] (0.05-0.08) instead of
    the budget's (table3 keeps its single 10 cm goal unless ``goals_cm`` is given).
    """
    if readme is not None and name != "claims":
        raise ValueError(
            f"--update-readme goes with `experiment claims` (it writes the claims' summary), not {name}"
        )
    if name == "claims":
        paths = [] if plan_only else write_claims(out, readme=readme)
        for p in paths[:1]:
            print(Path(p).read_text())
        return paths
    if budget not in BUDGETS:
        raise ValueError(f"budget must be one of {sorted(BUDGETS)}, got {budget!r}")
    b = BUDGETS[budget] if device is None else replace(BUDGETS[budget], device=device)
    b = b if observation is None else replace(b, observation=observation)
    if goals_cm is not None or heights_m is not None:
        # EvalConfig checks the ranges (one sentence naming the bad value).
        EvalConfig(goals_cm=goals_cm or b.goals_cm, heights_m=heights_m or b.heights_m)
        b = replace(b, goals_cm=tuple(goals_cm or b.goals_cm), heights_m=tuple(heights_m or b.heights_m))
    ablation_goals = tuple(goals_cm) if goals_cm else (10.0,)
    lock = FolderLock(out, "the experiment folder").acquire()  # noqa: F841  (held until this call returns)
    exp = Experiment(Path(out), b, workers=workers)
    t0 = time.time()
    tables = exp.out / "tables"
    if name in ("table1", "table2", "fig-shapes"):
        exp.say_plan(table1_spec(), jobs=jobs)
    elif name == "table3":
        exp.say_plan(table3_spec(), ablation_goals, jobs)
    if plan_only:
        return []
    if name in ("table1", "table2", "fig-shapes"):
        exp.train_missing(table1_spec(), jobs)
    elif name == "table3":
        exp.train_missing(table3_spec(), jobs)
    if name == "table1":
        rows = exp.table1_rows() + [exp.demonstrator_row()]
        paths = list(_with_budget(results_table(rows, b.goals_cm), b).write(tables))
    elif name == "table2":
        table = actions_table(exp.table1_rows() + [exp.demonstrator_row()])
        paths = list(_with_budget(table, b).write(tables))
    elif name == "table3":
        rows = exp.rows(table3_spec(), ablation_goals) + [exp.demonstrator_row(ablation_goals)]
        paths = list(_with_budget(ablation_table(rows, ablation_goals[0]), b).write(tables))
    elif name == "fig-shapes":
        paths = shapes_figures(exp)
    elif name == "fig-tsne":
        paths = [tsne_figure(exp)]
    else:
        raise ValueError(
            f"unknown experiment {name!r}; choose table1, table2, table3, fig-shapes, fig-tsne or claims"
        )
    for p in paths:
        if str(p).endswith(".md"):
            print(Path(p).read_text())
    record_run(exp, name, time.time() - t0, paths)
    return paths


def _torch_threads(n: int) -> None:
    import torch

    torch.set_num_threads(n)


# Budget fields that build what an experiment folder caches by name (demonstrations, encoders, policies,
# T-SNE clouds); goals, heights, runs, workers and device may differ between calls on one folder.
BUDGET_RECORD = "budget.json"
_RECIPE_FIELDS = (
    "n_demos",
    "train_preset",
    "train_overrides",
    "encoder_preset",
    "pretrain_steps",
    "pretrain_overrides",
    "max_actions",
    "tsne_rotation_step_deg",
    "tsne_max_points",
    "observation",
)


def check_budget_record(out: Path, budget: Budget) -> None:
    """Record the budget's recipe in ``out/budget.json``, or refuse one that differs from the recorded one."""
    recipe = json.loads(json.dumps({k: getattr(budget, k) for k in _RECIPE_FIELDS}))
    path = out / BUDGET_RECORD
    if not path.exists():
        atomic_write_json(path, {"budget": budget.name, "recipe": recipe})
        return
    old = read_json(path)
    old_recipe = old.get("recipe") if isinstance(old, dict) else None
    if old_recipe != recipe:
        diff = [k for k in _RECIPE_FIELDS if (old_recipe or {}).get(k) != recipe.get(k)]
        shown = ", ".join(f"{k}: {(old_recipe or {}).get(k)!r} -> {recipe.get(k)!r}" for k in diff[:3])
        raise ValueError(
            f"{out} holds results of the {old.get('budget') if isinstance(old, dict) else '?'} budget, not "
            f"{budget.name} ({shown}); use another --out for this budget"
        )


def _train_job(job: tuple) -> Path:
    """One policy of :meth:`Experiment.train_missing` or :meth:`Experiment.policy_in_worker`, in a
    worker process (a progress bar only when it trains alone: the workers share one terminal)."""
    out, budget, shared, variant, progress = job
    return Experiment(out, budget, shared=shared).policy(variant, progress=progress)


def format_minutes(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    return f"{seconds / 60:.0f} min" if seconds < 5400 else f"{seconds / 3600:.1f} h"


def _with_budget(table, budget: Budget):
    """The table with its budget (and the budget's caveat) in the caption."""
    note = f"budget {budget.name}" + (f": {budget.note}" if budget.note else "")
    return replace(table, caption=f"{table.caption} ({note})")


def record_run(exp: Experiment, name: str, seconds: float, paths: list) -> None:
    done = _experiment_log(exp.out)
    # Every run is kept: a rebuild from cached results must not hide what the first run cost.
    runs = done.get(name, {}).get("runs", [])
    runs.append(
        {
            "at": time.strftime("%Y-%m-%d %H:%M:%S"),
            "budget": exp.budget.name,
            "wall_time_s": round(seconds, 1),
        }
    )
    done[name] = {"outputs": [str(p) for p in paths], "runs": runs}
    atomic_write_json(exp.out / EXPERIMENT_LOG, done)
