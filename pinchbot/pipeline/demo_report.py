"""The demo's result table and report: the policy against the demonstrator on the same goals.

Every number is read from the episode records (JSON) of the two evaluation folders. The headline
check: on average over the goals the policy's final Chamfer distance to the goal closes at least half
of the gap the demonstrator closes between the initial cylinder and the goal, and the policy stops
by itself (gamma) in most episodes. ``targets`` adds the finishing targets (docs/termination.md):
self-stops in >= 95 % of the episodes and none at the cap, <= 1.25x the demonstrator's pinches and
<= 1.1x its mean final CD on the same goals. The README's result paragraph is written from this
summary (:func:`readme_paragraph`, ``pinchbot demo --update-readme``), never typed by hand.

Final distances are of the clay itself (``pinchbot.eval.eval_dir.final_metrics``: with camera
observations an oracle sample of the final clay, not the camera cloud the policy saw), and the
cylinder's distance is the demonstrator's oracle view of the same cylinders, so a camera demo and an
oracle demo report comparable numbers.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pinchbot.control.rollout import wasted_share
from pinchbot.eval.eval_dir import clouds_path, final_metrics, load_episodes
from pinchbot.eval.html_report import REPORT_HTML, episode_views, write_html_report
from pinchbot.eval.plots import plot_filmstrip, plot_metric_curves
from pinchbot.metrics import SAMPLING_FLOOR_NOTE
from pinchbot.sim.render import render_comparison
from pinchbot.utils.io import atomic_write_json, atomic_write_text, check_marked_block, replace_marked_block

PAPER_GOALS_CM = (8.0, 10.0, 12.0)


def _mean(recs: list[dict], key) -> float:
    return float(np.mean([key(r) for r in recs])) if recs else float("nan")


def _nanmean(values) -> float:
    v = [x for x in values if x is not None and np.isfinite(x)]
    return float(np.mean(v)) if v else float("nan")


def _wasted_pct(recs: list[dict]) -> float:
    """Mean over episodes of the share [%] of pinches below the sampling floor (nan if not recorded)."""
    shares = [wasted_share(r["steps"]) for r in recs]
    return _nanmean([100.0 * x for x in shares if x is not None])


def summarise(policy_eval: Path, demo_eval: Path, goals_cm, observation: str = "oracle") -> dict:
    """Per-goal and mean metrics of the policy, the demonstrator and the initial cylinder (mm).
    observation: what the policy saw ("oracle" | "cameras"), said in the table's note."""
    rows = []
    for g in goals_cm:
        pol, dem = load_episodes(policy_eval, g), load_episodes(demo_eval, g)
        if not pol or not dem:
            raise ValueError(f"no finished episodes for the {g:g} cm goal in {policy_eval} / {demo_eval}")
        rows.append(
            {
                "goal_cm": g,
                "initial_cd_mm": _mean(dem, lambda r: r["initial"]["cd_mm"]),
                "policy_cd_mm": _mean(pol, lambda r: final_metrics(r)["cd_mm"]),
                "policy_emd_mm": _mean(pol, lambda r: final_metrics(r)["emd_mm"]),
                "policy_diam_err_mm": _mean(pol, lambda r: final_metrics(r)["diameter_abs_err_mm"]),
                "policy_actions": _mean(pol, lambda r: r["n_actions"]),
                "policy_stopped": sum(r["stop_reason"] == "gamma" for r in pol),
                "policy_at_cap": sum(r["stop_reason"] == "cap" for r in pol),
                "policy_episodes": len(pol),
                "policy_wasted_pct": _wasted_pct(pol),
                "demo_wasted_pct": _wasted_pct(dem),
                "demo_cd_mm": _mean(dem, lambda r: final_metrics(r)["cd_mm"]),
                "demo_emd_mm": _mean(dem, lambda r: final_metrics(r)["emd_mm"]),
                "demo_diam_err_mm": _mean(dem, lambda r: final_metrics(r)["diameter_abs_err_mm"]),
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
    at_cap = sum(r["policy_at_cap"] for r in rows)
    pol_n = float(np.mean([r["policy_actions"] for r in rows]))
    dem_n = float(np.mean([r["demo_actions"] for r in rows]))
    paper = [r for r in rows if r["goal_cm"] in PAPER_GOALS_CM]
    paper_cd = float(np.mean([r["policy_cd_mm"] for r in paper])) if paper else float("nan")
    targets = {
        "self_stop_share": stopped / episodes,
        "self_stop_ok": stopped >= 0.95 * episodes and at_cap == 0,
        "actions_ratio": pol_n / dem_n,
        "actions_ok": pol_n <= 1.25 * dem_n,
        "cd_ratio": float(pol_cd / dem_cd),
        "cd_ok": bool(pol_cd <= 1.1 * dem_cd),
        "paper_goals_cd_mm": paper_cd,
    }
    return {
        "observation": observation,
        "rows": rows,
        "mean_initial_cd_mm": float(init),
        "mean_policy_cd_mm": float(pol_cd),
        "mean_demo_cd_mm": float(dem_cd),
        "fraction_of_demonstrator_improvement": closed,
        "stopped_by_gamma": stopped,
        "at_cap": at_cap,
        "episodes": episodes,
        "mean_policy_actions": pol_n,
        "mean_demo_actions": dem_n,
        "mean_policy_wasted_pct": _nanmean([r["policy_wasted_pct"] for r in rows]),
        "mean_demo_wasted_pct": _nanmean([r["demo_wasted_pct"] for r in rows]),
        "targets": targets,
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
    ("policy wasted [%]", "policy_wasted_pct", "{:.0f}"),
    ("demonstrator CD", "demo_cd_mm", "{:.1f}"),
    ("demonstrator EMD", "demo_emd_mm", "{:.1f}"),
    ("demonstrator diam. err", "demo_diam_err_mm", "{:.1f}"),
    ("demonstrator # actions", "demo_actions", "{:.1f}"),
    ("demonstrator wasted [%]", "demo_wasted_pct", "{:.0f}"),
)


def table_markdown(s: dict) -> str:
    lines = ["| " + " | ".join(c[0] for c in COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for r in s["rows"]:
        cells = [fmt.format(r[key]) if np.isfinite(r[key]) else "—" for _, key, fmt in COLUMNS]
        cells[6] = f"{r['policy_stopped']}/{r['policy_episodes']}"
        lines.append("| " + " | ".join(cells) + " |")
    note = (
        "All distances in mm (CD and EMD to the goal cloud; diam. err = |final - goal| bowl diameter); "
        "wasted = share of pinches that changed the shape by less than the CD sampling floor."
    )
    if s.get("observation") == "cameras":
        note += (
            " The policy saw the simulated cameras' fused clouds; its final distances and wasted "
            "pinches are measured on the clay itself (oracle samples), like the demonstrator's."
        )
    return "\n".join(lines + ["", f"{note} {SAMPLING_FLOOR_NOTE}"])


def verdict(s: dict) -> str:
    t = s["targets"]
    return (
        f"mean CD to goal: cylinder {s['mean_initial_cd_mm']:.1f} mm -> "
        f"policy {s['mean_policy_cd_mm']:.1f} mm "
        f"(demonstrator {s['mean_demo_cd_mm']:.1f} mm, ratio {t['cd_ratio']:.2f}): the policy closes "
        f"{100 * s['fraction_of_demonstrator_improvement']:.0f}% of the demonstrator's improvement; "
        f"it stopped by itself in {s['stopped_by_gamma']}/{s['episodes']} episodes "
        f"({s['at_cap']} at the cap), with {s['mean_policy_actions']:.1f} pinches per episode "
        f"(demonstrator {s['mean_demo_actions']:.1f}, ratio {t['actions_ratio']:.2f}); "
        f"mean CD on the paper's 8/10/12 cm goals {t['paper_goals_cd_mm']:.1f} mm"
    )


README_START = "<!-- demo-result:start (written by `pinchbot demo --update-readme`) -->"
README_END = "<!-- demo-result:end -->"


def readme_paragraph(s: dict) -> str:
    """The README's result paragraph, from a demo summary (``summary.json``)."""
    goals = ", ".join(f"{r['goal_cm']:g}" for r in s["rows"])
    runs = sorted({r["policy_episodes"] for r in s["rows"]})
    per_goal = "/".join(str(n) for n in runs)
    seen = {"cameras": "camera observations", "oracle": "oracle observations"}[s.get("observation", "oracle")]
    return (
        f"Result of `pinchbot demo` ({seen}; {s['episodes']} episodes: goals of {goals} cm, {per_goal} "
        f"per goal): {verdict(s)}. Per goal:\n\n{s['table_markdown']}\n"
    )


def check_readme(readme: Path) -> str:
    """``readme``'s text, or a one-line error when it cannot take the demo's result (missing, not
    writable, no ``README_START`` ... ``README_END`` block): checked before the demo runs."""
    return check_marked_block(readme, README_START, README_END, "demo-result block")


def update_readme(readme: Path, summary: dict) -> Path:
    """Replace the block between ``README_START`` and ``README_END`` in ``readme`` (atomically)."""
    return replace_marked_block(
        readme, README_START, README_END, readme_paragraph(summary), "demo-result block"
    )


def write_report(
    out: Path, policy_eval: Path, demo_eval: Path, goals_cm, observation: str = "oracle"
) -> dict:
    """Write ``out/report.md`` (+ figures, ``summary.json``) and ``out/report.html`` (the same table,
    a 3D view of every policy episode, the curves: ``pinchbot.eval.html_report``); returns the
    summary with paths."""
    out = Path(out)
    fig_dir = out / "figures"
    s = summarise(Path(policy_eval), Path(demo_eval), goals_cm, observation)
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
    head = [
        "A cpu-small goal-conditioned diffusion policy (pre-trained DP3 PointNet encoder, "
        "2-degree rotation augmentation, stopping when the observed CD to the goal has stopped "
        f"improving) trained on simulated demonstrations ({s['observation']} observations), evaluated "
        "closed-loop with collision projection on goals it has not seen (demonstrator runs with "
        "held-out seeds), against the scripted demonstrator's own runs towards the same goals.",
        "",
        md,
        "",
        verdict(s),
        "",
    ]
    browse = f"Every policy episode in 3D, the bowl forming over the pinches: [{REPORT_HTML}]({REPORT_HTML})."
    text = "\n".join(["# PinchBot demo report", "", *head, browse, "", *sections])
    report = out / "report.md"
    atomic_write_text(report, text + "\n")
    html_report = write_html_report(
        out / REPORT_HTML,
        "PinchBot demo report",
        "\n".join(head),
        episode_views(Path(policy_eval), label="policy, "),
        curves,
        goals_cm,
    )
    s.update(table_markdown=md, verdict=verdict(s), report=str(report), figures=[str(p) for p in figures])
    s["report_html"] = str(html_report)
    atomic_write_json(out / "summary.json", s)
    return s
