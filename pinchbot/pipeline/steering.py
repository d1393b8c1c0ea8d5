"""Base policy vs steered policy on held-out goals, also outside the demonstrations' 7-12 cm.

``compare_steering({"base": RUN, "steered": STEER_RUN}, OUT, goals_cm=(6,), runs=9)`` runs every policy
on the same episodes: goal ``r`` of a ``D`` cm bowl is the demonstrator's run with the evaluation's
held-out seed (``pinchbot.eval.goals.goal_seed``; outside 7-12 cm its ring plan is extrapolated, see
``pinchbot.sim.demonstrator.EXTRAPOLATED_RANGE_M``) from a cylinder of ``heights_m[r % 3]``, and the
episode runs through the evaluation's own per-episode code (``PolicySource.episode``: the rollout loop
with collision projection, env and policy seeded with the goal seed). Episodes are written like an
evaluation's (``OUT/NAME/episodes/*.json``, resumable); ``OUT/steering.md`` / ``steering.json``: per goal
and policy, mean +- std of final CD, diameter error, # actions and the self-stop rate, with a paired
Wilcoxon test of steered - base on final CD and whether the gap exceeds the sampling floor.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pinchbot.control.rollout import RolloutConfig
from pinchbot.data.episode import Episode
from pinchbot.eval import eval_dir as ed
from pinchbot.eval.eval_dir import final_metrics
from pinchbot.eval.goals import GoalSpec, goal_seed
from pinchbot.eval.runner import EvalConfig, make_env, run_episode
from pinchbot.eval.sources import PolicySource
from pinchbot.eval.stats import mean_std_n, paired_test
from pinchbot.frames import EVAL_HEIGHTS_M
from pinchbot.metrics import SAMPLING_FLOOR_MM
from pinchbot.policy.loading import load_policy
from pinchbot.sim.demonstrator import EXTRAPOLATED_RANGE_M, demonstrate
from pinchbot.utils.io import atomic_write_bytes, atomic_write_json, atomic_write_text

SAMPLING_FLOOR_CD_MM = SAMPLING_FLOOR_MM["cd"]  # docs/conventions.md [metrics]


def goal_episode_extrapolated(spec: GoalSpec, cache_dir: Path) -> Episode:
    """The demonstrator's run towards ``spec`` (extrapolated outside 7-12 cm), cached as .npz."""
    path = cache_dir / f"{spec.name}_h{round(spec.height_m * 1e4):04d}_s{spec.seed}.npz"
    if path.exists():
        with np.load(path) as z:
            return Episode(z["clouds"], z["actions"], float(z["height_m"]), float(z["diameter_m"]), spec.seed)
    ep = demonstrate(spec.height_m, spec.diameter_cm / 100, seed=spec.seed, extrapolate=True)
    import io

    buf = io.BytesIO()
    np.savez(
        buf, clouds=ep.clouds, actions=ep.actions, height_m=spec.height_m, diameter_m=spec.diameter_cm / 100
    )
    cache_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, buf.getvalue())
    return ep


def compare_steering(
    policies: dict,
    out_dir,
    goals_cm=(6.0,),
    runs: int = 9,
    heights_m=EVAL_HEIGHTS_M,
    rollout: RolloutConfig | None = None,
    progress=print,
) -> dict:
    """Evaluate every ``name -> run dir`` on the same held-out episodes; -> the summary (also on disk).

    The first policy is the base the others are compared with. rollout: the loop's settings (default:
    the evaluation's, 100 actions at most)."""
    check_steering_inputs(policies, goals_cm, runs)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg = EvalConfig(heights_m=tuple(heights_m), rollout=rollout or RolloutConfig())
    specs = [
        GoalSpec(float(d), r, float(heights_m[r % len(heights_m)]), goal_seed(float(d), r))
        for d in goals_cm
        for r in range(runs)
    ]
    env = make_env(cfg.rollout.max_actions, cfg.rollout.gamma_threshold)
    records: dict = {}
    for name, run in policies.items():
        source = PolicySource(str(run))
        folder = out / name
        for spec in specs:
            json_path = ed.episode_paths(folder, spec.name)[0]
            rec = ed.read_record(json_path)
            if rec is None:
                goal_ep = goal_episode_extrapolated(spec, out / "goals")
                folder.mkdir(parents=True, exist_ok=True)
                rec = run_episode(env, source, spec, cfg, folder, None, goal_ep=goal_ep)
                progress(
                    f"{name} {spec.name}: final CD {final_metrics(rec)['cd_mm']:.2f} mm, "
                    f"{rec['n_actions']} actions, {rec['stop_reason']}"
                )
            records[(name, spec.diameter_cm, spec.run)] = rec
    summary = summarise(records, list(policies), goals_cm, runs)
    atomic_write_json(out / "steering.json", summary)
    atomic_write_text(out / "steering.md", summary_markdown(summary))
    return summary


def check_steering_inputs(policies: dict, goals_cm, runs: int) -> None:
    """One-line errors before any episode runs: goals outside 6-13 cm, runs < 1, a policy folder that is
    missing or does not load (a damaged weight file included)."""
    lo, hi = (100 * v for v in EXTRAPOLATED_RANGE_M)
    for d in goals_cm:
        if not lo <= float(d) <= hi:
            raise ValueError(f"--goals: {d:g} cm is outside {lo:g}-{hi:g} cm")
    if not isinstance(runs, int) or runs < 1:
        raise ValueError(f"--runs must be >= 1, got {runs}")
    for run in policies.values():
        PolicySource(str(run)).identity()  # the folder and the files its key is made of
        load_policy(run)  # policy.yaml, normaliser, verified weights


def summarise(records: dict, names: list, goals_cm, runs: int) -> dict:
    rows = []
    for d in goals_cm:
        d = float(d)
        for name in names:
            recs = [records[(name, d, r)] for r in range(runs)]

            def ms(values):
                m, s, n = mean_std_n(values)
                return {"mean": m, "std": s, "n": n}

            rows.append(
                {
                    "goal_cm": d,
                    "policy": name,
                    "goal_diameter_mm": ms(final_metrics(r)["diameter_b_mm"] for r in recs),
                    "final_cd_mm": ms(final_metrics(r)["cd_mm"] for r in recs),
                    "diameter_abs_err_mm": ms(final_metrics(r)["diameter_abs_err_mm"] for r in recs),
                    "n_actions": ms(r["n_actions"] for r in recs),
                    "self_stop_rate": float(np.mean([r["stop_reason"] == "gamma" for r in recs])),
                }
            )
    tests = []
    base = names[0]
    for other in names[1:]:
        for d in goals_cm:
            d = float(d)
            a = {r: final_metrics(records[(other, d, r)])["cd_mm"] for r in range(runs)}
            b = {r: final_metrics(records[(base, d, r)])["cd_mm"] for r in range(runs)}
            t = paired_test(a, b)
            tests.append(
                {
                    "goal_cm": d,
                    "compared": f"{other} - {base}",
                    "mean_diff_cd_mm": t.mean_diff,
                    "p_value": t.p_value,
                    "n_pairs": t.n_pairs,
                    "beats_sampling_floor": t.mean_diff is not None and -t.mean_diff > SAMPLING_FLOOR_CD_MM,
                }
            )
    return {"rows": rows, "tests": tests, "sampling_floor_cd_mm": SAMPLING_FLOOR_CD_MM, "runs": runs}


def _pm(x: dict, digits: int = 2) -> str:
    if x["mean"] is None:
        return "—"
    s = "" if x["std"] is None else f" ± {x['std']:.{digits}f}"
    return f"{x['mean']:.{digits}f}{s}"


def summary_markdown(summary: dict) -> str:
    lines = [
        "| goal [cm] | policy | goal bowl [mm] | final CD [mm] | diameter error [mm] | self-stop "
        "| # actions |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in summary["rows"]:
        lines.append(
            f"| {r['goal_cm']:g} | {r['policy']} | {_pm(r['goal_diameter_mm'], 1)} | {_pm(r['final_cd_mm'])} "
            f"| {_pm(r['diameter_abs_err_mm'], 1)} | {r['self_stop_rate']:.0%} | {_pm(r['n_actions'], 1)} |"
        )
    for t in summary["tests"]:
        p = "—" if t["p_value"] is None else f"{t['p_value']:.3g}"
        lines.append(
            f"\n{t['goal_cm']:g} cm, {t['compared']}: final CD {t['mean_diff_cd_mm']:+.2f} mm over "
            f"{t['n_pairs']} paired episodes (Wilcoxon p {p}); beyond the "
            f"{summary['sampling_floor_cd_mm']} mm sampling floor: "
            f"{'yes' if t['beats_sampling_floor'] else 'no'}"
        )
    return "\n".join(lines) + "\n"
