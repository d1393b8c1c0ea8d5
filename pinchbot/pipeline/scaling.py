"""Data scaling: a budget's recipe trained on N demonstrations, evaluated on fixed goals, vs N.

``pinchbot experiment scaling --out DIR --demos 10,20,50`` builds, for every N, the demo's pipeline
(``pinchbot.pipeline.demo``: a budget's recipe, default ``cpu``: the demo's for fewer steps, the DP3 PointNet
goal-conditioned diffusion policy pre-trained on reconstruction) in ``DIR/n<N>/`` with N
demonstrations (the experiments' collection: diameters evenly over 7-12 cm, heights drawn with seed
0, demonstrator seeds 0..N-1), sharing the pre-trained encoder and the goal cache of ``DIR``. Every
policy is evaluated on the same held-out goals: 8/10/12 cm and the off-grid 9/11 cm, 3 runs each
from 5.5/6.5/7.5 cm cylinders. ``DIR/tables/scaling.md|csv`` and ``DIR/figures/scaling.png``: final
CD, diameter error, self-stop rate and # actions against N, each as the mean and the standard
deviation over the episodes (for the self-stop rate, of the 0/1 stops).

A ``pinchbot demo --observation oracle`` folder has the N = 20 case's collection and encoder (its
``data``, ``pretrain`` and ``goals`` may be copied into ``DIR/n0020`` and ``DIR``); its policy is
trained for 4000 steps where the ``cpu`` budget trains 2500 (``CPU_RECIPE_STEPS``): it is not the
N = 20 policy (do not copy its ``runs``). Each step is cached and resumable like
the other experiments.
"""

from __future__ import annotations

import csv
import io
from dataclasses import replace
from pathlib import Path

import numpy as np

from pinchbot.eval.eval_dir import final_metrics, load_episodes
from pinchbot.eval.stats import mean_std_n
from pinchbot.pipeline.budgets import Budget, Variant
from pinchbot.pipeline.demo import DEMO_TRAIN_OVERRIDES
from pinchbot.pipeline.experiments import Experiment
from pinchbot.utils.io import atomic_save_figure, atomic_write_text
from pinchbot.utils.lock import FolderLock

SCALING_GOALS_CM = (8.0, 9.0, 10.0, 11.0, 12.0)
SCALING_RUNS = 3
DEFAULT_DEMOS = (10, 20, 50)
METRICS = (
    ("final CD [mm]", lambda r: final_metrics(r)["cd_mm"]),
    ("diameter error [mm]", lambda r: final_metrics(r)["diameter_abs_err_mm"]),
    ("self-stop rate", lambda r: float(r["stop_reason"] == "gamma")),
    ("# actions", lambda r: float(r["n_actions"])),
)


def scaling_budget(base: Budget, n_demos: int, goals_cm=SCALING_GOALS_CM, runs=SCALING_RUNS) -> Budget:
    """``base`` with ``n_demos`` demonstrations, the demo's termination (the plateau rule, inference
    only: the weights are those of ``base``'s recipe), evaluated on the scaling goals."""
    if n_demos < 1:
        raise ValueError(f"--demos must be positive numbers of demonstrations, got {n_demos}")
    overrides = tuple(base.train_overrides) + tuple(
        o for o in DEMO_TRAIN_OVERRIDES if o not in base.train_overrides
    )
    return replace(
        base,
        name=f"{base.name}-n{n_demos}",
        n_demos=n_demos,
        goals_cm=tuple(goals_cm),
        runs=runs,
        train_overrides=overrides,
    )


def run_scaling(
    out: str | Path,
    base: Budget,
    demos=DEFAULT_DEMOS,
    workers: int | None = None,
    goals_cm=SCALING_GOALS_CM,
    runs: int = SCALING_RUNS,
) -> list[Path]:
    """Train and evaluate the demo's recipe for every N in ``demos``; -> table and figure paths."""
    out = Path(out)
    demos = sorted({int(n) for n in demos})
    if not demos or demos[0] < 1:
        raise ValueError(f"--demos must be positive numbers of demonstrations, got {demos}")
    variant = Variant("pointnet")
    lock = FolderLock(out, "the experiment folder").acquire()  # noqa: F841  (held until this call returns)
    rows = []
    for n in demos:
        budget = scaling_budget(base, n, goals_cm, runs)
        exp = Experiment(out / f"n{n:04d}", budget, workers=workers, shared=out)
        eval_dir = exp.evaluation(variant, projection=True)
        records = load_episodes(eval_dir)
        rows.append((n, {label: mean_std_n(f(r) for r in records) for label, f in METRICS}))
    tables = write_table(out / "tables", rows, base.name, goals_cm, runs)
    return [*tables, plot_scaling(out / "figures", rows, base.name)]


def _cell(m, s) -> str:
    if m is None:
        return "—"
    return f"{m:.2f}" + ("" if s is None else f" ± {s:.2f}")


def write_table(folder: Path, rows: list, budget: str, goals_cm, runs: int) -> list[Path]:
    labels = [label for label, _ in METRICS]
    md = [
        f"Data scaling (budget {budget}): mean ± std over the episodes of goals "
        f"{'/'.join(f'{g:g}' for g in goals_cm)} cm x {runs} runs.\n",
        "| # demos | " + " | ".join(labels) + " | episodes |",
        "|---" * (len(labels) + 2) + "|",
    ]
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["n_demos", *[f"{label} {k}" for label in labels for k in ("mean", "std")], "episodes"])
    for n, stats in rows:
        episodes = stats[labels[0]][2]
        md.append(f"| {n} | " + " | ".join(_cell(*stats[lb][:2]) for lb in labels) + f" | {episodes} |")
        w.writerow([n, *[v for lb in labels for v in stats[lb][:2]], episodes])
    folder.mkdir(parents=True, exist_ok=True)
    atomic_write_text(folder / "scaling.md", "\n".join(md) + "\n")
    atomic_write_text(folder / "scaling.csv", buf.getvalue())
    return [folder / "scaling.md", folder / "scaling.csv"]


def plot_scaling(folder: Path, rows: list, budget: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(METRICS), figsize=(3.2 * len(METRICS), 3.0))
    n = np.array([r[0] for r in rows], float)
    for ax, (label, _) in zip(axes, METRICS):
        mean = np.array([np.nan if r[1][label][0] is None else r[1][label][0] for r in rows], float)
        std = np.array([np.nan if r[1][label][1] is None else r[1][label][1] for r in rows], float)
        ax.errorbar(n, mean, yerr=np.nan_to_num(std), marker="o", capsize=3)
        ax.set_xscale("log")
        ax.set_xticks(n, [str(int(v)) for v in n])
        ax.minorticks_off()  # (log axis: no 3x10^1-style labels between the N)
        ax.set_xlabel("# demonstrations")
        ax.set_title(label, fontsize=10)
        ax.grid(alpha=0.3)
    fig.suptitle(f"data scaling, budget {budget} (mean ± std over episodes)", fontsize=10)
    fig.tight_layout()
    folder.mkdir(parents=True, exist_ok=True)
    return atomic_save_figure(fig, folder / "scaling.png")
