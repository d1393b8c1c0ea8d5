"""The paper's claims table, rebuilt from episode files: each comparison of Tables I-III beside the
paper's numbers, with its paired p, its detectable difference and its verdict."""

from __future__ import annotations

import json

import pytest

from pinchbot.cli import main
from pinchbot.eval.claims import PAPER_TABLE1, PAPER_TABLE2, PAPER_TABLE3, paper_claims
from pinchbot.pipeline.budgets import Variant, table1_spec, table3_spec
from pinchbot.pipeline.experiments import variant_eval_dir, variant_run_dir
from pinchbot.utils.io import atomic_write_json, atomic_write_text

HEIGHTS_M = (0.055, 0.065, 0.075)
RUNS = 9


def _episodes(folder, cd, goals=(8.0, 10.0, 12.0), actions=lambda g, r: 30):
    """Finished episode records of an evaluation folder: final CD ``cd(goal_cm, run)`` [mm]."""
    for g in goals:
        for r in range(RUNS):
            rec = {
                "complete": True,
                "goal_cm": g,
                "run": r,
                "height_m": HEIGHTS_M[r % 3],
                "goal_seed": 10_000 + 100 * round(g * 10) + r,
                "n_actions": actions(g, r),
                "stop_reason": "gamma",
                "steps": [],
                "final": {"cd_mm": cd(g, r), "emd_mm": cd(g, r), "diameter_sq_err_cm2": 0.1},
            }
            atomic_write_json(folder / "episodes" / f"goal{round(g * 10):03d}mm_run{r}.json", rec)


def _run(folder, loss):
    rows = "".join(f"{s},{loss(s):.6g},0.0001,1\n" for s in range(10, 6001, 10))
    atomic_write_text(folder / "log.csv", "step,loss,lr,elapsed_s\n" + rows)
    atomic_write_json(folder / "run.json", {"step": 6000, "total_steps": 6000, "finished": True})


def _base(g, r):
    return 7.0 + 0.3 * r + 0.2 * (g - 10)


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    """An experiment folder whose episode files hold known effects (no policy trained or run)."""
    out = tmp_path_factory.mktemp("exp")
    pb, pn = Variant("pointbert"), Variant("pointnet")
    jitter = {r: 0.05 * (-1) ** r for r in range(RUNS)}  # tiny paired noise, mean ~0
    effects = {
        # PointBERT: regression 8+ mm worse; no pre-training 1+ mm *better*; no projection: loud noise.
        (pb, True): lambda g, r: _base(g, r),
        (Variant("pointbert", objective="regression"), True): lambda g, r: _base(g, r) + 8 + 0.1 * r,
        (Variant("pointbert", pretrained=False), True): lambda g, r: _base(g, r) - 1.0 - 0.05 * r,
        (pb, False): lambda g, r: _base(g, r) + (3.0 - 0.2 * r) * (-1) ** r,
        # PointNet: pre-training changes nothing (to within 0.05 mm).
        (pn, True): lambda g, r: _base(g, r) + jitter[r],
        (Variant("pointnet", pretrained=False), True): lambda g, r: _base(g, r),
    }
    for (v, proj), cd in effects.items():
        goals = (8.0, 10.0, 12.0) if v in (pb, pn) and proj else (10.0,)
        # PointNet takes 20 more actions (Table II's extra pinches).
        actions = (lambda g, r: 40 + r) if v.encoder == "pointnet" else (lambda g, r: 20)
        _episodes(variant_eval_dir(out, v, proj), cd, goals, actions)
    for _, v, _ in table1_spec()[1:3] + table1_spec()[4:5]:  # progress / sub-goal rows; PN sub-goal missing
        _episodes(variant_eval_dir(out, v), _base)
    _run(variant_run_dir(out, pb), lambda s: 0.1)  # flat: reached its plateau
    _run(variant_run_dir(out, pn), lambda s: 0.3 * 0.95 ** (s / 1000))  # still falling 5 % per 1000
    return out


def _claim(claims, table, a, b, metric="cd", goal_cm=10.0):
    (hit,) = [
        c
        for c in claims
        if (c["table"], tuple(c["a"]), tuple(c["b"]), c["metric"]) == (table, a, b, metric)
        and c["goal_cm"] == goal_cm
    ]
    return hit


def test_the_papers_numbers_cover_every_row_of_the_tables_this_package_builds():
    assert set(PAPER_TABLE1) == set(PAPER_TABLE2) == {labels for labels, _, _ in table1_spec()}
    assert set(PAPER_TABLE3) == {labels for labels, _, _ in table3_spec()}
    claims = paper_claims()
    # Table I: 3 encoder + 6 guidance comparisons x 3 goals; II: PointBERT vs PointNet per variant;
    # III: 3 ablations per encoder + 4 encoder comparisons.
    assert [sum(c.table == t for c in claims) for t in ("I", "II", "III")] == [27, 3, 10]
    reg = next(c for c in claims if c.table == "III" and c.b == ("PointBERT", "Regression"))
    assert (reg.paper_a, reg.paper_b, reg.paper_diff, reg.finding) == (
        7.1,
        18.9,
        -11.8,
        "diffusion vs regression",
    )
    with pytest.raises(ValueError, match="claims metrics"):
        paper_claims(("n_actions",))


def test_the_claims_table_is_rebuilt_from_the_episode_files_with_each_verdict(experiment, capsys):
    assert main(["experiment", "claims", "--out", str(experiment)]) == 0
    assert "The paper's claims" in capsys.readouterr().out
    md = (experiment / "tables" / "claims.md").read_text()
    data = json.loads((experiment / "tables" / "claims.json").read_text())
    claims = data["claims"]
    assert len(claims) == 40 and sum(data["counts"].values()) == 40

    reg = _claim(claims, "III", ("PointBERT", "Pretraining"), ("PointBERT", "Regression"))
    assert reg["verdict"] == "reproduced" and reg["here"]["n_pairs"] == RUNS
    assert reg["here"]["mean_diff"] == pytest.approx(-8 - 0.1 * 4)
    assert reg["here"]["p_value"] == pytest.approx(2 / 2**9)
    assert reg["training"]["a"]["plateau_step"] == 2000 and reg["training"]["b"] is None
    pre = _claim(claims, "III", ("PointBERT", "Pretraining"), ("PointBERT", "No pretraining"))
    assert pre["verdict"] == "contradicted" and pre["here"]["mean_diff"] > 0 > pre["paper"]["diff"]
    # Loud paired noise (sd ~3 mm): the paper's 0.6 mm is below what 9 pairs resolve.
    proj = _claim(claims, "III", ("PointBERT", "Pretraining"), ("PointBERT", "No col. proj."))
    assert proj["verdict"] == "undetermined" and proj["here"]["detectable_diff"] > 0.6
    # No effect where the test would have seen the paper's 1.1 mm: contradicted, not undetermined.
    pn = _claim(claims, "III", ("DP3 PointNet", "Pretraining"), ("DP3 PointNet", "No pretraining"))
    assert pn["here"]["p_value"] > 0.05 and pn["here"]["detectable_diff"] < 0.2
    assert pn["verdict"] == "contradicted" and pn["training"]["a"]["plateau_step"] is None
    extra = _claim(
        claims, "II", ("PointBERT", "Binary Pred."), ("DP3 PointNet", "Binary Pred."), "n_actions", None
    )
    assert extra["verdict"] == "reproduced" and extra["here"]["n_pairs"] == 3 * RUNS
    assert extra["here"]["mean_diff"] == pytest.approx(-24.0) and extra["paper"]["diff"] == pytest.approx(
        -22.9
    )
    missing = _claim(claims, "I", ("PointBERT", "Sub-Goal"), ("DP3 PointNet", "Sub-Goal"), goal_cm=12.0)
    assert missing["here"]["n_pairs"] == 0 and missing["verdict"] == "undetermined"

    assert (
        "| III | diffusion vs regression | Pretraining vs Regression (PointBERT) | 10 cm | CD [mm] "
        "| 7.1, 18.9 (-11.8) | Δ -8.4, p 0.0039 (9) |" in md
    )
    assert "| II | PointNet's extra pinches |" in md and "not evaluated" in md
    assert "| yes / — | **reproduced** |" in md and "| no / — | **contradicted** |" in md


def test_the_claims_of_a_folder_without_evaluations_are_refused_in_one_line(tmp_path, capsys):
    assert main(["experiment", "claims", "--out", str(tmp_path / "empty")]) == 2
    assert "holds no evaluations" in capsys.readouterr().err
    assert not (tmp_path / "empty").exists()


def test_the_readme_block_summarises_each_finding_and_is_refused_where_it_cannot_be_written(
    experiment, tmp_path, capsys
):
    from pinchbot.pipeline.experiments import CLAIMS_README_END, CLAIMS_README_START

    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{CLAIMS_README_START}\nold claims\n{CLAIMS_README_END}\nrest\n")
    atomic_write_json(
        experiment / "experiments.json",
        {"all": {"outputs": [], "runs": [{"at": "x", "budget": "cpu", "wall_time_s": 9000.0}]}},
    )
    args = ["experiment", "claims", "--out", str(experiment), "--update-readme", str(readme)]
    assert main(args) == 0
    text = readme.read_text()
    assert text.startswith("intro\n") and text.endswith(f"{CLAIMS_README_END}\nrest\n")
    assert "old claims" not in text and "budget cpu; the first `experiment all` run in it took 2.50 h" in text
    summary = text.split(CLAIMS_README_START)[1]
    data = json.loads((experiment / "tables" / "claims.json").read_text())
    # One row per finding, its verdict counts summing to its comparisons, and the same in the full table.
    findings = {c["finding"] for c in data["claims"]}
    rows = [line for line in summary.splitlines() if line.startswith("| ") and "Finding" not in line]
    assert len(rows) == len(findings) == 8
    for line in rows:
        cells = [c.strip() for c in line.strip("|").split("|")]
        n = int(cells[2].split()[0])
        same = [c for c in data["claims"] if c["finding"] == cells[0]]
        assert n == len(same) == sum(int(x) for x in cells[6:9])
        assert [int(x) for x in cells[6:9]] == [sum(c["verdict"] == v for c in same) for v in data["counts"]]
    reg = next(line for line in rows if line.startswith("| diffusion vs regression |"))
    # PointBERT's regression is 8.4 mm worse here (the fixture), PointNet's has no evaluations.
    assert "| 2 (Table III) | -13.5 to -11.8 | -8.4 | 0.3 | 1 | 0 | 1 |" in reg
    # Table III's findings first (sorted stably), Table II's extra pinches last.
    assert [line.split("|")[1].strip() for line in rows][:3] == [
        "pre-training",
        "collision projection",
        "diffusion vs regression",
    ]
    assert rows[-1].startswith("| PointNet's extra pinches |")
    assert (experiment / "tables" / "claims.md").read_text().count("| diffusion vs regression |") == 3
    main(args)
    assert readme.read_text() == text  # idempotent

    capsys.readouterr()
    (tmp_path / "plain.md").write_text("no markers\n")
    assert (
        main(
            ["experiment", "claims", "--out", str(experiment), "--update-readme", str(tmp_path / "plain.md")]
        )
        == 2
    )
    assert "no claims block" in capsys.readouterr().err
    assert (tmp_path / "plain.md").read_text() == "no markers\n"
    assert main(["experiment", "table1", "--out", str(tmp_path / "x"), "--update-readme", str(readme)]) == 2
    assert "--update-readme goes with `experiment claims`" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
