"""The paper's figures from an experiment folder: final shapes (Fig. 4, 5), T-SNE (Fig. 6), CD curves."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from sklearn.manifold import TSNE

from pinchbot.data.augmentation import rotate_episode, rotation_angles_deg
from pinchbot.data.store import read_episodes
from pinchbot.eval.eval_dir import clouds_path, load_episodes
from pinchbot.eval.plots import plot_final_shapes, plot_metric_curves, plot_training_losses, plot_tsne
from pinchbot.metrics import bowl_diameter_mm
from pinchbot.pipeline.budgets import (
    ENCODER_LABELS,
    ENCODERS,
    TABLE1_VARIANTS,
    Variant,
    table1_spec,
    table3_spec,
)
from pinchbot.policy.loading import load_policy


def _first_run_npz(eval_dir: Path, goal_cm: float) -> Path | None:
    recs = sorted(load_episodes(eval_dir, goal_cm), key=lambda r: r["run"])
    return clouds_path(eval_dir, recs[0]) if recs else None


def shapes_figures(exp) -> list[Path]:
    """Final shapes per goal and variant (Table I's policies), for the ablation (Table III's), and
    CD / EMD over the episode per variant on the 10 cm goal, and every policy's training loss."""
    fig_dir = exp.out / "figures"
    rows1 = exp.table1_rows()
    grid = {
        (" / ".join(r.labels), f"{g:g} cm goal"): _first_run_npz(r.eval_dir, g)
        for r in rows1
        for g in exp.budget.goals_cm
    }
    paths = [
        plot_final_shapes(
            grid,
            fig_dir / "fig4_final_shapes.png",
            title="Final shapes per goal and variant (first run; goal in grey)",
        )
    ]
    rows3 = exp.table3_rows()
    grid3 = {(r.labels[0], r.labels[1]): _first_run_npz(r.eval_dir, 10.0) for r in rows3}
    paths.append(
        plot_final_shapes(
            grid3,
            fig_dir / "fig5_ablation_shapes.png",
            title="Ablation, 10 cm goal (first run; goal in grey)",
        )
    )
    curve_goal = 10.0 if 10.0 in exp.budget.goals_cm else exp.budget.goals_cm[0]
    variants = {" / ".join(r.labels): r.eval_dir for r in rows1 + rows3}
    paths.append(plot_metric_curves(variants, fig_dir / "cd_emd_over_episode.png", goal_cm=curve_goal))
    runs = {v.name: exp.policy(v) for _, v, _ in table1_spec() + table3_spec()}
    paths.append(plot_training_losses(runs, fig_dir / "training_loss.png"))
    return paths


def augmented_demo_clouds(demos_path: Path, rotation_step_deg: float, max_points: int, seed: int = 0):
    """States of the rotation-augmented demonstrations, subsampled to ``max_points`` clouds.

    Returns clouds (M, N, 3) [m], the final diameter [mm] of each cloud's trajectory and its progress
    t / T in [0, 1].
    """

    eps = read_episodes(demos_path)
    angles = rotation_angles_deg(rotation_step_deg)
    index = [
        (e, a, t) for e in range(len(eps)) for a in range(len(angles)) for t in range(len(eps[e].clouds))
    ]
    rng = np.random.default_rng(seed)
    if len(index) > max_points:
        index = [index[i] for i in np.sort(rng.choice(len(index), max_points, replace=False))]
    final_mm = [bowl_diameter_mm(e.clouds[-1]) for e in eps]
    cache: dict = {}
    clouds, diam, prog = [], [], []
    for e, a, t in index:
        if (e, a) not in cache:
            cache = {(e, a): rotate_episode(eps[e], float(angles[a]))}
        clouds.append(cache[(e, a)].clouds[t])
        diam.append(final_mm[e])
        prog.append(t / max(1, len(eps[e].clouds) - 1))
    return np.stack(clouds), np.array(diam), np.array(prog)


def tsne_figure(exp) -> Path:
    """T-SNE of each Table I policy's embeddings of the augmented demonstrations (Fig. 6)."""

    b = exp.budget
    clouds, diam, prog = augmented_demo_clouds(exp.demos(), b.tsne_rotation_step_deg, b.tsne_max_points)
    panels = {}
    for enc in ENCODERS:
        for label, switches in TABLE1_VARIANTS:
            run = exp.policy(Variant(enc, **switches))
            emb = load_policy(run, device="cpu", seed=0).embed(clouds)
            xy = TSNE(
                n_components=2, perplexity=min(30.0, max(2.0, (len(emb) - 1) / 3)), init="pca", random_state=0
            ).fit_transform(emb)
            panels[f"{ENCODER_LABELS[enc]} / {label}"] = (xy, diam, prog)
    return plot_tsne(panels, exp.out / "figures" / "fig6_tsne.png")
