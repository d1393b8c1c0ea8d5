"""The demo's result table and report: the policy against the demonstrator on the same goals.

Every number is read from the episode records (JSON) of the two evaluation folders. The headline
check: on average over the goals the policy's final Chamfer distance to the goal closes at least half
of the gap the demonstrator closes between the initial cylinder and the goal, and the policy stops
by itself (gamma) in most episodes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pinchbot.eval.eval_dir import clouds_path, load_episodes
from pinchbot.eval.plots import plot_filmstrip, plot_metric_curves
from pinchbot.metrics import SAMPLING_FLOOR_NOTE
from pinchbot.sim.render import render_comparison
from pinchbot.utils.io import atomic_write_json, atomic_write_text


def _mean(recs: list[dict], key) -> float:
    return float(np.mean([key(r) for r in recs])) if recs else float("nan")


def summarise(policy_eval: Path, demo_eval: Path, goals_cm) -> dict:
    """Per-goal and mean metrics of the policy, the demonstrator and the initial cylinder (mm)."""
    rows = []
    for g in goals_cm:
        pol, dem = load_episodes(policy_eval, g), load_episodes(demo_eval, g)
        if not pol or not dem:
            raise ValueError(f"no finished episodes for the {g:g} cm goal in {policy_eval} / {demo_eval}")
        rows.append(
            {
                "goal_cm": g,
                "initial_cd_mm": _mean(pol, lambda r: r["initial"]["cd_mm"]),
                "policy_cd_mm": _mean(pol, lambda r: r["final"]["cd_mm"]),
                "policy_emd_mm": _mean(pol, lambda r: r["final"]["emd_mm"]),
                "policy_diam_err_mm": _mean(pol, lambda r: r["final"]["diameter_abs_err_mm"]),
                "policy_actions": _mean(pol, lambda r: r["n_actions"]),
                "policy_stopped": sum(r["stop_reason"] == "gamma" for r in pol),
                "policy_episodes": len(pol),
                "demo_cd_mm": _mean(dem, lambda r: r["final"]["cd_mm"]),
                "demo_emd_mm": _mean(dem, lambda r: r["final"]["emd_mm"]),
                "demo_diam_err_mm": _mean(dem, lambda r: r["final"]["diameter_abs_err_mm"]),
                "demo_actions": _mean(dem, lambda r: r["n_actions"]),
                "policy_files": [r["_file"] for r in pol],
                "policy_clouds": [str(clouds_path(policy_eval, r)) for r in pol if r.get("clouds_file")],
                "demo_files": [r["_file"] for r in dem],
            }
        )
    init = np.mean([r["initial_cd_mm"] for r in rows])
    pol_cd = np.mean([r["policy_cd_mm"] for r in rows])
    dem_cd = np.mean([r["demo_cd_mm"] for r in rows])
    gap = init - dem_cd
    closed = float((init - pol_cd) / gap) if gap > 0 else float("nan")
    stopped = sum(r["policy_stopped"] for r in rows)
    episodes = sum(r["policy_episodes"] for r in rows)
    return {
        "rows": rows,
        "mean_initial_cd_mm": float(init),
        "mean_policy_cd_mm": float(pol_cd),
        "mean_demo_cd_mm": float(dem_cd),
        "fraction_of_demonstrator_improvement": closed,
        "stopped_by_gamma": stopped,
        "episodes": episodes,
        "passes": bool(closed >= 0.5 and stopped > episodes / 2),
    }


# (column header, row key, format); "stopped" is printed as stopped/episodes.
COLUMNS = (
    ("goal [cm]", "goal_cm", "{:g}"),
    ("cylinder CD", "initial_cd_mm", "{:.1f}"),
    ("policy CD", "policy_cd_mm", "{:.1f}"),
    ("policy EMD", "policy_emd_mm", "{:.1f}"),
    ("policy diam. err", "policy_diam_err_mm", "{:.1f}"),
    ("policy # actions", "policy_actions", "{:.1f}"),
    ("stopped (gamma)", "policy_stopped", "{}"),
    ("demonstrator CD", "demo_cd_mm", "{:.1f}"),
    ("demonstrator EMD", "demo_emd_mm", "{:.1f}"),
    ("demonstrator diam. err", "demo_diam_err_mm", "{:.1f}"),
    ("demonstrator # actions", "demo_actions", "{:.1f}"),
)


def table_markdown(s: dict) -> str:
    lines = ["| " + " | ".join(c[0] for c in COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for r in s["rows"]:
        cells = [fmt.format(r[key]) for _, key, fmt in COLUMNS]
        cells[6] = f"{r['policy_stopped']}/{r['policy_episodes']}"
        lines.append("| " + " | ".join(cells) + " |")
    note = "All distances in mm (CD and EMD to the goal cloud; diam. err = |final - goal| bowl diameter)."
    return "\n".join(lines + ["", f"{note} {SAMPLING_FLOOR_NOTE}"])


def verdict(s: dict) -> str:
    return (
        f"mean CD to goal: cylinder {s['mean_initial_cd_mm']:.1f} mm -> "
        f"policy {s['mean_policy_cd_mm']:.1f} mm "
        f"(demonstrator {s['mean_demo_cd_mm']:.1f} mm): the policy closes "
        f"{100 * s['fraction_of_demonstrator_improvement']:.0f}% of the demonstrator's improvement; "
        f"it stopped by itself in {s['stopped_by_gamma']}/{s['episodes']} episodes"
    )


def write_report(out: Path, policy_eval: Path, demo_eval: Path, goals_cm) -> dict:
    """Write ``out/report.md`` (+ figures, ``summary.json``); returns the summary with paths."""
    out = Path(out)
    fig_dir = out / "figures"
    s = summarise(Path(policy_eval), Path(demo_eval), goals_cm)
    curves = {"policy": Path(policy_eval), "demonstrator": Path(demo_eval)}
    figures, sections = [], []
    for r in s["rows"]:
        if not r["policy_clouds"]:
            continue
        npz = Path(r["policy_clouds"][0])
        with np.load(npz) as z:
            clouds, goal = z["clouds"], z["goal"]
        g = f"{r['goal_cm']:g}cm"
        curve_png = plot_metric_curves(curves, fig_dir / f"cd_over_episode_{g}.png", goal_cm=r["goal_cm"])
        cmp_png = render_comparison(
            goal,
            clouds[-1],
            fig_dir / f"goal_vs_final_{g}.png",
            title=f"{r['goal_cm']:g} cm goal: final after {len(clouds) - 1} actions",
        )
        film_png = plot_filmstrip(npz, fig_dir / f"filmstrip_{g}.png", title=f"policy towards the {g} goal")
        figures += [curve_png, cmp_png, film_png]
        sections.append(
            f"### {r['goal_cm']:g} cm goal\n\n![goal vs final]({cmp_png.relative_to(out)})\n\n"
            f"![CD and EMD over the episode]({curve_png.relative_to(out)})\n\n"
            f"![filmstrip]({film_png.relative_to(out)})\n"
        )
    md = table_markdown(s)
    text = "\n".join(
        [
            "# PinchBot demo report",
            "",
            "A cpu-small goal-conditioned diffusion policy (pre-trained DP3 PointNet encoder, binary "
            "termination, 2-degree rotation augmentation) trained on simulated demonstrations, evaluated "
            "closed-loop with collision projection on goals it has not seen (demonstrator runs with "
            "held-out seeds), against the scripted demonstrator's own runs towards the same goals.",
            "",
            md,
            "",
            verdict(s),
            "",
            *sections,
        ]
    )
    report = out / "report.md"
    atomic_write_text(report, text + "\n")
    s.update(table_markdown=md, verdict=verdict(s), report=str(report), figures=[str(p) for p in figures])
    atomic_write_json(out / "summary.json", s)
    return s
