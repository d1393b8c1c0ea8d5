"""Closed-loop evaluation: held-out goals, determinism, resume after a kill, tables from episode files."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from tiny_configs import CLOSED_LOOP_POLICY

from pinchbot.control.rollout import RolloutConfig
from pinchbot.eval.eval_dir import load_episodes
from pinchbot.eval.goals import EVAL_SEED_BASE, goal_specs
from pinchbot.eval.runner import EvalConfig, evaluate
from pinchbot.eval.tables import TableRow, results_table

CFG = EvalConfig(goals_cm=(8.0, 10.0), runs=1, heights_m=(0.06,), rollout=RolloutConfig(max_actions=40))
VOLATILE = ("wall_time_s", "planning_time_s", "execution_time_s", "_file")


def _strip(obj):
    """A record without its timings, for comparing numbers."""
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if k not in VOLATILE}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj


@pytest.fixture(scope="module")
def goal_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("goals")


@pytest.fixture(scope="module")
def first_eval(tmp_path_factory, goal_cache):
    out = tmp_path_factory.mktemp("eval_a")
    return out, evaluate("demonstrator", out, CFG, cache_dir=goal_cache, progress=False)


def test_eval_goals_use_held_out_seeds_distinct_per_goal_and_run():
    specs = goal_specs((7, 8, 10, 12), runs=3, heights_m=(0.055, 0.065, 0.075))
    seeds = [s.seed for s in specs]
    assert len(set(seeds)) == len(seeds)
    assert min(seeds) >= EVAL_SEED_BASE
    assert [s.height_m for s in specs[:3]] == [0.055, 0.065, 0.075]


def test_an_evaluation_writes_one_complete_file_per_episode(first_eval):
    out, recs = first_eval
    assert [(r["goal_cm"], r["run"]) for r in recs] == [(8.0, 0), (10.0, 0)]
    for r in recs:
        path = out / "episodes" / f"goal{round(r['goal_cm'] * 10):03d}mm_run0.json"
        on_disk = json.loads(path.read_text())
        assert on_disk["complete"] and on_disk["n_actions"] == len(on_disk["steps"]) > 0
        assert set(on_disk["final"]) >= {"cd_mm", "emd_mm", "diameter_sq_err_cm2", "diameter_abs_err_mm"}
        # the demonstrator's own run towards the goal gets closer to it than the cylinder was
        assert on_disk["final"]["cd_mm"] < on_disk["initial"]["cd_mm"]
        with np.load(out / "episodes" / on_disk["clouds_file"]) as z:
            assert z["clouds"].shape == (on_disk["n_actions"] + 1, 2048, 3)
    assert (out / "summary.md").exists() and (out / "summary.csv").exists()


def test_evaluations_with_the_same_seeds_give_the_same_numbers(first_eval, goal_cache, tmp_path):
    _, recs = first_eval
    again = evaluate("demonstrator", tmp_path / "eval_b", CFG, cache_dir=goal_cache, progress=False)
    assert _strip(again) == _strip(recs)


def test_a_folder_holding_another_evaluation_is_refused(first_eval, goal_cache):
    out, _ = first_eval
    other = EvalConfig(goals_cm=(8.0, 10.0), runs=1, heights_m=(0.06,), rollout=RolloutConfig(max_actions=30))
    with pytest.raises(ValueError, match="other settings"):
        evaluate("demonstrator", out, other, cache_dir=goal_cache, progress=False)


def test_a_killed_evaluation_resumes_without_redoing_finished_episodes(first_eval, goal_cache, tmp_path):
    out = tmp_path / "killed"
    cmd = [
        sys.executable,
        "-m",
        "pinchbot.cli",
        "eval",
        "--policy",
        "demonstrator",
        "--goals",
        "8,10",
        "--runs",
        "1",
        "--heights",
        "6",
        "--max-actions",
        "40",
        "--out",
        str(out),
        "--goal-cache",
        str(goal_cache),
        "--no-figures",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 120
        while time.time() < deadline and not list((out / "episodes").glob("*.json")):
            time.sleep(0.05)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finished = list((out / "episodes").glob("*.json"))
    assert len(finished) == 1, "the kill should land after the first episode and before the second"
    stamp = finished[0].stat().st_mtime_ns
    subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    assert finished[0].stat().st_mtime_ns == stamp  # not redone
    assert len(list((out / "episodes").glob("*.json"))) == 2
    resumed = sorted(load_episodes(out), key=lambda r: r["goal_cm"])
    assert _strip(resumed) == _strip(sorted(load_episodes(first_eval[0]), key=lambda r: r["goal_cm"]))


def test_table_one_has_the_papers_rows_and_columns_and_reads_every_number_from_episode_files(
    first_eval, tmp_path
):
    src, _ = first_eval
    a, b = tmp_path / "a", tmp_path / "b"
    shutil.copytree(src, a)
    shutil.copytree(src, b)
    rows = [TableRow(("PointBERT", "Binary Pred."), a), TableRow(("PointBERT", "Cont. Guid."), b)]
    table = results_table(rows, goals_cm=(8, 10))
    md = table.markdown()
    header = md.splitlines()[2]
    for goal in ("8 cm", "10 cm"):
        for col in ("CD [mm]", "EMD [mm]", "MSE [cm²]"):
            assert f"{goal} {col}" in header
    assert "Sampling floor" in md
    # Change one episode file on disk: exactly the cell it belongs to changes.
    path = b / "episodes" / "goal100mm_run0.json"
    rec = json.loads(path.read_text())
    rec["final"]["cd_mm"] = 123.4
    path.write_text(json.dumps(rec))
    table = results_table(rows, goals_cm=(8, 10))
    assert table.cells[(1, "10 cm", "cd")].mean == pytest.approx(123.4)
    assert table.cells[(0, "10 cm", "cd")].mean == pytest.approx(
        json.loads((a / "episodes" / "goal100mm_run0.json").read_text())["final"]["cd_mm"]
    )
    assert "123.4 ± — (1)" in table.markdown()  # one episode: its sample std is undefined
    csv_text = table.csv()
    assert csv_text.splitlines()[0].startswith("encoder,variant,8cm_cd_mean,8cm_cd_std,8cm_cd_n")
    assert str(b) in csv_text


def test_eval_figures_are_written(first_eval):
    from pinchbot.eval.plots import eval_figures

    paths = eval_figures(first_eval[0])
    names = {p.name for p in paths}
    assert {"curves.png", "shapes.png"} <= names and any(n.startswith("filmstrip_") for n in names)
    assert all(p.stat().st_size > 1000 for p in paths)


@pytest.fixture(scope="module")
def tiny_policy(tmp_path_factory, first_eval, goal_cache):
    """A few training steps of a small PointNet policy: enough to predict, quick to train.

    It trains on the goal demonstrations already cached by ``first_eval`` (what it learns is beside
    the point here; only that a real policy runs through the workers).
    """
    from pinchbot.config import load_config
    from pinchbot.eval.goals import goal_episode
    from pinchbot.policy.train import TrainConfig, train_policy

    eps = [goal_episode(s, goal_cache) for s in goal_specs(CFG.goals_cm, CFG.runs, CFG.heights_m)]
    cfg = load_config(TrainConfig, None, CLOSED_LOOP_POLICY)
    return train_policy(cfg, eps, tmp_path_factory.mktemp("policy") / "run", progress=False)


def test_a_trained_policy_gives_the_same_numbers_with_one_and_two_workers(tiny_policy, goal_cache, tmp_path):
    def cfg(workers):
        return EvalConfig(
            goals_cm=(8.0, 10.0),
            runs=1,
            heights_m=(0.06,),
            workers=workers,
            rollout=RolloutConfig(max_actions=3),
        )

    one = evaluate(tiny_policy, tmp_path / "w1", cfg(1), cache_dir=goal_cache, progress=False)
    two = evaluate(tiny_policy, tmp_path / "w2", cfg(2), cache_dir=goal_cache, progress=False)
    assert all(r["n_actions"] >= 1 for r in one)
    assert _strip(one) == _strip(two)


def test_a_policy_retrained_at_the_same_path_is_evaluated_afresh_and_the_old_results_kept(
    tiny_policy, goal_cache, tmp_path
):
    run = tmp_path / "run"
    shutil.copytree(tiny_policy, run)
    cfg = EvalConfig(goals_cm=(10.0,), runs=1, heights_m=(0.06,), rollout=RolloutConfig(max_actions=2))
    first = evaluate(run, tmp_path / "ev", cfg, cache_dir=goal_cache, progress=False)
    # "Retrain": other weights at the same path (a perturbed copy of the EMA weights).
    from pinchbot.policy import run_dir as rd
    from pinchbot.utils.checkpoint import load_weights, save_weights

    weights, meta = load_weights(run / rd.EMA)
    save_weights(
        run / rd.EMA, {k: v + 0.05 if v.is_floating_point() else v for k, v in weights.items()}, meta
    )
    again = evaluate(run, tmp_path / "ev", cfg, cache_dir=goal_cache, progress=False)
    assert _strip(again[0]["steps"][0]["raw_action"]) != _strip(first[0]["steps"][0]["raw_action"])
    kept = list((tmp_path / "ev" / "superseded").glob("*/episodes/goal100mm_run0.json"))
    assert len(kept) == 1 and json.loads(kept[0].read_text())["final"] == first[0]["final"]


# Scroll to each plot not drawn yet (the report draws a plot when it nears the window) until all were.
READY_JS = """(() => { const next = [...document.querySelectorAll("div.plot")].find(d => !d.dataset.drawn);
  if (next) { next.scrollIntoView(); return false; } return true; })()"""
RESULT_JS = """({
  episodes: [...document.querySelectorAll("section.episode")].map(s => s.id),
  drawn: [...document.querySelectorAll("section.episode div.plot.webgl")].map(d => d.dataset.drawn === "1"),
  frames: [...document.querySelectorAll("section.episode div.plot.webgl")]
    .filter(d => d._transitionData).map(d => d._transitionData._frames.length),
  canvases: [...document.querySelectorAll("div.plot.webgl")].filter(d => d._fullLayout)
    .map(d => d.querySelectorAll("canvas").length),
  curves: document.getElementById("curves").dataset.drawn === "1",
  webgl_missing: document.body.innerText.includes("WebGL is not supported"),
  table_rows: document.querySelectorAll("table tbody tr").length,
})"""


def test_the_html_report_opens_in_a_headless_browser_without_errors_with_a_3d_view_per_episode(first_eval):
    from browser import CHROMIUM, SKIP_REASON, open_page

    from pinchbot.eval.html_report import write_eval_html

    out, recs = first_eval
    page = write_eval_html(out)
    text = page.read_text()
    assert page == out / "report.html" and text.count('<section class="episode"') == len(recs) == 2
    assert "* plotly.js v" in text  # inlined: the browser below has no network to fetch it from
    if CHROMIUM is None:
        pytest.skip(SKIP_REASON)
    shown, errors = open_page(page, READY_JS, RESULT_JS)
    assert errors == []
    assert shown["episodes"] == ["episode-0", "episode-1"] and shown["drawn"] == [True, True]
    assert shown["curves"] and not shown["webgl_missing"] and shown["table_rows"] == 2
    assert shown["canvases"] and all(n > 0 for n in shown["canvases"])
    assert all(n == min(40, r["n_actions"] + 1) for n, r in zip(shown["frames"], recs))
