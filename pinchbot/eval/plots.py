"""Figures from evaluation files: metric curves, filmstrips, final shapes, T-SNE (PNG, atomic).

Shapes are drawn as a vertical cross-section through the bowl's axis (points within ``SLAB_M`` of
the x-z plane through the axis), which shows the wall profile (height, flare, thickness) better
than a silhouette. The goal is drawn in grey beneath the state.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pinchbot.eval.eval_dir import clouds_path, final_metrics, load_episodes
from pinchbot.metrics import bowl_axis_xy
from pinchbot.utils.io import atomic_save_figure
from pinchbot.utils.training import loss_plateau, plateau_step, read_loss_curve

SLAB_M = 0.006


def _figure(*args, **kwargs):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt, *plt.subplots(*args, **kwargs)


def _save(plt, fig, path) -> Path:
    return atomic_save_figure(fig, path, bbox_inches="tight")


def _section(ax, cloud, colour, axis_xy=None, size=2.5, label=None):
    """Draw the x-z cross-section of ``cloud`` (N, 3) [m] in mm, centred on the bowl axis."""
    c = np.asarray(cloud, dtype=np.float64)
    axis = bowl_axis_xy(c) if axis_xy is None else axis_xy
    keep = np.abs(c[:, 1] - axis[1]) < SLAB_M
    ax.scatter(1000 * (c[keep, 0] - axis[0]), 1000 * c[keep, 2], s=size, c=colour, label=label, linewidths=0)
    ax.set_aspect("equal")


def _padded(series: list[list[float]]) -> np.ndarray:
    """Episodes of unequal length -> (E, T) with each padded by its last value (the shape stays)."""
    t = max(len(s) for s in series)
    return np.array([list(s) + [s[-1]] * (t - len(s)) for s in series], dtype=np.float64)


def plot_metric_curves(variants: dict, out_png: str | Path, goal_cm: float | None = None) -> Path:
    """CD and EMD to the goal over the episode (mean ± std over episodes) for each variant.

    variants: {label: eval_dir}. EMD per step exists only for evaluations run with
    ``emd_every_step``; otherwise only the final EMD is drawn (a marker at the mean action count).
    """
    plt, fig, (ax_cd, ax_emd) = _figure(1, 2, figsize=(11, 4))
    colours = plt.cm.tab20(np.linspace(0, 1, 20))
    for k, (label, eval_dir) in enumerate(variants.items()):
        recs = load_episodes(eval_dir, goal_cm)
        if not recs:
            continue
        cd = _padded([[r["initial"]["cd_mm"]] + [s["cd_mm"] for s in r["steps"]] for r in recs])
        x = np.arange(cd.shape[1])
        (line,) = ax_cd.plot(x, cd.mean(0), label=label, color=colours[k % 20])
        ax_cd.fill_between(
            x, cd.mean(0) - cd.std(0), cd.mean(0) + cd.std(0), alpha=0.1, color=line.get_color()
        )
        if all(s["emd_mm"] is not None for r in recs for s in r["steps"]) and recs[0]["initial"].get(
            "emd_mm"
        ):
            emd = _padded([[r["initial"]["emd_mm"]] + [s["emd_mm"] for s in r["steps"]] for r in recs])
            ax_emd.plot(np.arange(emd.shape[1]), emd.mean(0), color=line.get_color(), label=label)
        n = np.mean([r["n_actions"] for r in recs])
        ax_emd.errorbar(
            [n],
            [np.mean([final_metrics(r)["emd_mm"] for r in recs])],
            yerr=[np.std([final_metrics(r)["emd_mm"] for r in recs])],
            fmt="o",
            color=line.get_color(),
        )
    goal = f" ({goal_cm:g} cm goal)" if goal_cm is not None else ""
    ax_cd.set(xlabel="actions executed", ylabel="CD to goal [mm]", title="Chamfer distance" + goal)
    ax_emd.set(xlabel="actions executed", ylabel="EMD to goal [mm]", title="Earth mover's distance" + goal)
    ax_cd.legend(fontsize=7)
    return _save(plt, fig, out_png)


def plot_training_losses(runs: dict, out_png: str | Path, window: int = 1000) -> Path:
    """Training loss against step for each run (log scale), each labelled with its plateau figure:
    the mean loss of the last ``window`` steps, how much lower it is than the ``window`` before, and
    the step at which it reached the plateau (:func:`pinchbot.utils.training.plateau_step`, marked
    with a dot) or "no plateau".

    runs: {label: run_dir} (runs without a ``log.csv`` yet are left out)."""
    plt, fig, ax = _figure(figsize=(8, 4.5))
    for label, run_dir in runs.items():
        steps, loss = read_loss_curve(run_dir)
        if not steps:
            continue
        plateau = loss_plateau(steps, loss, window)
        reached = plateau_step(list(zip(steps, loss)), window)
        if plateau is not None:
            label = f"{label}: {plateau[0]:.3f}, {100 * plateau[1]:+.1f} % over the last {window}"
            label += f", plateau at {reached}" if reached is not None else ", no plateau"
        (line,) = ax.plot(steps, loss, label=label, linewidth=1)
        if reached is not None:
            ax.plot([reached], [loss[steps.index(reached)]], "o", color=line.get_color(), markersize=4)
    ax.set(xlabel="training step", ylabel="loss (per logged interval)", yscale="log", title="Training loss")
    ax.legend(fontsize=7)
    return _save(plt, fig, out_png)


def plot_filmstrip(npz_path: str | Path, out_png: str | Path, n_frames: int = 8, title: str = "") -> Path:
    """Cross-sections of an episode's clouds at ``n_frames`` evenly spaced steps, the goal in grey."""
    with np.load(npz_path) as z:
        clouds, goal = z["clouds"], z["goal"]
    idx = np.unique(np.linspace(0, len(clouds) - 1, min(n_frames, len(clouds))).round().astype(int))
    plt, fig, axes = _figure(
        1, len(idx) + 1, figsize=(2.2 * (len(idx) + 1), 2.6), squeeze=False, sharex=True, sharey=True
    )
    axis = bowl_axis_xy(goal)
    for ax, i in zip(axes[0], idx):
        _section(ax, goal, "0.85", axis)
        _section(ax, clouds[i], "tab:brown", axis)
        ax.set_title(f"after {i} actions", fontsize=8)
        ax.tick_params(labelsize=6)
    _section(axes[0][-1], goal, "0.3", axis)
    axes[0][-1].set_title("goal", fontsize=8)
    axes[0][-1].tick_params(labelsize=6)
    fig.suptitle(title or Path(npz_path).stem, fontsize=9)
    return _save(plt, fig, out_png)


def plot_final_shapes(grid: dict, out_png: str | Path, title: str = "") -> Path:
    """Final shapes per variant (rows) and goal (columns), over the goal.

    grid: {(row_label, column_label): npz_path or None}; a missing episode leaves the cell empty.
    """
    rows = list(dict.fromkeys(k[0] for k in grid))
    cols = list(dict.fromkeys(k[1] for k in grid))
    plt, fig, axes = _figure(
        len(rows),
        len(cols),
        figsize=(2.8 * len(cols), 2.4 * len(rows)),
        squeeze=False,
        sharex=True,
        sharey=True,
    )
    for (r, c), path in grid.items():
        ax = axes[rows.index(r)][cols.index(c)]
        if path is not None and Path(path).exists():
            with np.load(path) as z:
                goal, final = z["goal"], z["clouds"][-1]
            axis = bowl_axis_xy(goal)
            _section(ax, goal, "0.8", axis)
            _section(ax, final, "tab:brown", axis)
        ax.tick_params(labelsize=6)
        if rows.index(r) == 0:
            ax.set_title(str(c), fontsize=9)
        if cols.index(c) == 0:
            ax.set_ylabel(str(r), fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    return _save(plt, fig, out_png)


def plot_tsne(panels: dict, out_png: str | Path) -> Path:
    """T-SNE panels: {label: (xy (M, 2), final_diameter_mm (M,), progress (M,) in [0, 1])}.

    Two rows like the paper's Fig. 6: coloured by the trajectory's final diameter (top) and by the
    progress along the trajectory (bottom).
    """
    plt, fig, axes = _figure(2, len(panels), figsize=(3.2 * len(panels), 6), squeeze=False)
    for j, (label, (xy, diam, prog)) in enumerate(panels.items()):
        for i, (colour, cmap, name) in enumerate(
            ((diam, "viridis", "final diameter [mm]"), (prog, "plasma", "progress"))
        ):
            ax = axes[i][j]
            sc = ax.scatter(xy[:, 0], xy[:, 1], c=colour, s=3, cmap=cmap, linewidths=0)
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(label, fontsize=9)
            fig.colorbar(sc, ax=ax, fraction=0.046, pad=0.02).set_label(name, fontsize=7)
    return _save(plt, fig, out_png)


def eval_figures(eval_dir: str | Path) -> list[Path]:
    """The standard figures of one evaluation folder, written into ``<eval_dir>/figures``.

    ``curves.png`` (CD / EMD over the episode, one line per goal), ``shapes.png`` (final shape of every
    run per goal) and ``filmstrip_<goal>.png`` (the first run of each goal).
    """
    eval_dir = Path(eval_dir)
    fig_dir = eval_dir / "figures"
    recs = load_episodes(eval_dir)
    if not recs:
        return []
    goals = sorted({float(r["goal_cm"]) for r in recs})
    out = [_curves_per_goal(eval_dir, goals, fig_dir / "curves.png")]
    grid = {}
    for r in sorted(recs, key=lambda r: (r["goal_cm"], r["run"])):
        npz = clouds_path(eval_dir, r)
        grid[(f"run {r['run']}", f"{r['goal_cm']:g} cm goal")] = npz
    out.append(plot_final_shapes(grid, fig_dir / "shapes.png", title=f"Final shapes: {eval_dir.name}"))
    for g in goals:
        first = min((r for r in recs if float(r["goal_cm"]) == g), key=lambda r: r["run"])
        npz = clouds_path(eval_dir, first)
        if npz is not None:
            out.append(
                plot_filmstrip(
                    npz,
                    fig_dir / f"filmstrip_{npz.stem}.png",
                    title=f"{g:g} cm goal, run {first['run']}: {first['n_actions']} actions, "
                    f"final CD {first['final']['cd_mm']:.1f} mm",
                )
            )
    return out


def _curves_per_goal(eval_dir: Path, goals: list, out_png: Path) -> Path:
    """CD / EMD curves of one evaluation, one line per goal."""
    plt, fig, (ax_cd, ax_emd) = _figure(1, 2, figsize=(11, 4))
    for g in goals:
        recs = load_episodes(eval_dir, g)
        cd = _padded([[r["initial"]["cd_mm"]] + [s["cd_mm"] for s in r["steps"]] for r in recs])
        x = np.arange(cd.shape[1])
        (line,) = ax_cd.plot(x, cd.mean(0), label=f"{g:g} cm goal")
        ax_cd.fill_between(
            x, cd.mean(0) - cd.std(0), cd.mean(0) + cd.std(0), alpha=0.15, color=line.get_color()
        )
        ax_emd.errorbar(
            [np.mean([r["n_actions"] for r in recs])],
            [np.mean([final_metrics(r)["emd_mm"] for r in recs])],
            yerr=[np.std([final_metrics(r)["emd_mm"] for r in recs])],
            fmt="o",
            color=line.get_color(),
            label=f"{g:g} cm goal (final)",
        )
    ax_cd.set(xlabel="actions executed", ylabel="CD to goal [mm]", title="Chamfer distance over the episode")
    ax_emd.set(xlabel="actions executed", ylabel="EMD to goal [mm]", title="Final EMD vs # actions")
    ax_cd.legend(fontsize=7)
    ax_emd.legend(fontsize=7)
    return _save(plt, fig, out_png)
