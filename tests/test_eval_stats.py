"""Table statistics: mean ± sample std (n) per cell and the paired Wilcoxon tests between rows."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import wilcoxon

from pinchbot.eval.stats import (
    PairedTest,
    detectable_difference,
    mean_std_n,
    paired_test,
    signed_rank_size,
    verdict,
)
from pinchbot.eval.tables import TableRow, ablation_table, comparison_pairs, results_table

HEIGHTS_M = (0.055, 0.065, 0.075)


def _write_eval(folder: Path, cd_by_key: dict) -> Path:
    """An evaluation folder of finished episode JSONs; ``cd_by_key[(goal_cm, run)]`` the final CD [mm]."""
    (folder / "episodes").mkdir(parents=True)
    for (goal_cm, run), cd in cd_by_key.items():
        rec = {
            "complete": True,
            "goal_cm": float(goal_cm),
            "run": run,
            "height_m": HEIGHTS_M[run % 3],
            "goal_seed": 17000 + int(goal_cm * 10) * 100 + run,
            "n_actions": 10 + run,
            "stop_reason": "gamma",
            "final": {
                "cd_mm": cd,
                "emd_mm": 2 * cd,
                "diameter_sq_err_cm2": 0.1 * cd,
                "diameter_abs_err_mm": cd / 2,
            },
        }
        name = f"goal{int(goal_cm * 10)}mm_run{run}.json"
        (folder / "episodes" / name).write_text(json.dumps(rec))
    return folder


def test_mean_std_n_uses_the_sample_std_and_drops_missing_values():
    mean, std, n = mean_std_n([1.0, 2.0, 3.0, 4.0, None, float("nan")])
    assert (mean, n) == (2.5, 4)
    assert std == pytest.approx(np.sqrt(5.0 / 3.0))  # ddof 1; ddof 0 would be sqrt(1.25)
    assert mean_std_n([7.0]) == (7.0, None, 1)  # one episode: no spread, not a spread of 0
    assert mean_std_n([]) == (None, None, 0)


def test_paired_test_finds_a_small_consistent_shift_that_the_goal_spread_hides():
    rng = np.random.default_rng(3)
    keys = [(g, r) for g in (8.0, 10.0, 12.0) for r in range(3)]
    base = {k: 10.0 + 6.0 * i for i, k in enumerate(keys)}  # between-episode spread of ~16 mm
    a = {k: v + 1.0 + rng.uniform(-0.2, 0.2) for k, v in base.items()}
    result = paired_test(a, base)
    assert result.n_pairs == 9 and result.mean_diff == pytest.approx(np.mean([a[k] - base[k] for k in keys]))
    assert result.p_value == pytest.approx(2 / 2**9)  # exact: all 9 differences positive
    # Unpaired, the two cells overlap completely (means 1 mm apart, stds ~16 mm).
    assert abs(np.mean(list(a.values())) - np.mean(list(base.values()))) < 0.1 * np.std(list(base.values()))


def test_paired_test_pairs_by_key_not_by_position_and_ignores_unpaired_episodes():
    keys = [(10.0, r) for r in range(9)]
    a = {k: float(i) for i, k in enumerate(keys)}
    b = {k: float(i) + (0.5 if i % 3 else -0.25) for i, k in enumerate(keys)}
    reversed_b = dict(reversed(list(b.items())))
    reversed_b[(12.0, 0)] = 99.0  # only in b: not paired
    ref = wilcoxon([a[k] - b[k] for k in keys]).pvalue
    for other in (b, reversed_b):
        t = paired_test(a, other)
        assert t.n_pairs == 9 and t.p_value == pytest.approx(ref)
    assert paired_test(a, a).p_value == 1.0
    assert paired_test(a, {(10.0, 0): 1.0}).p_value is None  # one pair: no test
    assert paired_test(a, {}).n_pairs == 0


def test_table_one_comparisons_are_encoders_per_variant_and_every_variant_pair_per_encoder(tmp_path):
    labels = [
        (e, v) for e in ("PointBERT", "DP3 PointNet") for v in ("Binary Pred.", "Cont. Guid.", "Sub-Goal")
    ]
    rows = [TableRow(lab, tmp_path / f"r{i}") for i, lab in enumerate(labels)]
    rows.append(TableRow(("Demonstrator", "(reference)"), tmp_path / "demo"))
    pairs = {(rows[a].labels, rows[b].labels) for a, b in comparison_pairs(rows, "all")}
    encoder = {(("PointBERT", v), ("DP3 PointNet", v)) for v in ("Binary Pred.", "Cont. Guid.", "Sub-Goal")}
    variants = {
        ((e, x), (e, y))
        for e in ("PointBERT", "DP3 PointNet")
        for x, y in (
            ("Binary Pred.", "Cont. Guid."),
            ("Binary Pred.", "Sub-Goal"),
            ("Cont. Guid.", "Sub-Goal"),
        )
    }
    assert pairs == encoder | variants  # the demonstrator row is a reference, not a comparison


def test_table_three_compares_each_ablation_with_the_full_method_and_the_encoders(tmp_path):
    abl = ("Pretraining", "No pretraining", "No col. proj.", "Regression")
    rows = [TableRow((e, a), tmp_path / f"{e}{a}") for e in ("PointBERT", "DP3 PointNet") for a in abl]
    pairs = {(rows[a].labels, rows[b].labels) for a, b in comparison_pairs(rows)}
    assert len(pairs) == 3 * 2 + 4
    assert (("PointBERT", "Pretraining"), ("PointBERT", "Regression")) in pairs
    assert (("PointBERT", "No pretraining"), ("PointBERT", "Regression")) not in pairs
    assert (("PointBERT", "No col. proj."), ("DP3 PointNet", "No col. proj.")) in pairs


def test_cells_read_mean_sample_std_n_and_the_footnote_table_holds_the_paired_tests(tmp_path):
    keys = [(g, r) for g in (8.0, 10.0, 12.0) for r in range(9)]
    rng = np.random.default_rng(0)
    base = {k: float(rng.uniform(5, 25)) for k in keys}
    better = {k: v - 2.0 - 0.01 * i for i, (k, v) in enumerate(base.items())}  # ~2 mm lower on each
    same = {k: v + float(rng.normal(0, 1.0)) for k, v in base.items()}
    rows = [
        TableRow(("PointBERT", "Binary Pred."), _write_eval(tmp_path / "a", better)),
        TableRow(("PointBERT", "Cont. Guid."), _write_eval(tmp_path / "b", same)),
        TableRow(("DP3 PointNet", "Binary Pred."), _write_eval(tmp_path / "c", base)),
    ]
    # One episode of row c is missing: its comparisons pair 8 episodes on that goal.
    (tmp_path / "c" / "episodes" / "goal100mm_run4.json").unlink()
    table = results_table(rows, goals_cm=(8, 10, 12))
    cd10 = [better[(10.0, r)] for r in range(9)]
    cell = table.cells[(0, "10 cm", "cd")]
    assert (cell.mean, cell.n) == (pytest.approx(np.mean(cd10)), 9)
    assert cell.std == pytest.approx(np.std(cd10, ddof=1))
    md = table.markdown()
    assert f"{np.mean(cd10):.1f} ± {np.std(cd10, ddof=1):.1f} (9)" in md
    assert "sample std (ddof 1)" in md and "Wilcoxon signed-rank" in md

    tests = table.tests()
    enc = tests[(0, 2, "10 cm", "cd")]  # PointBERT vs PointNet, Binary Pred.: ~-2 mm on 8 pairs
    diffs = [better[(10.0, r)] - base[(10.0, r)] for r in range(9) if r != 4]
    assert (enc.n_pairs, enc.mean_diff) == (8, pytest.approx(np.mean(diffs)))
    assert enc.p_value == pytest.approx(2 / 2**8)
    assert tests[(0, 2, "8 cm", "cd")].n_pairs == 9
    assert "| PointBERT vs DP3 PointNet (Binary Pred.) | **Δ -2.0, p 0.0039 (9)** |" in md
    noise = tests[(0, 1, "8 cm", "cd")]  # Binary vs Cont. Guid.: the 2 mm shift plus N(0, 1) noise
    assert noise.p_value == pytest.approx(
        wilcoxon([better[(8.0, r)] - same[(8.0, r)] for r in range(9)]).pvalue
    )

    md_path, csv_path = table.write(tmp_path / "tables")
    assert md_path.read_text() == md and csv_path.exists()
    rows_csv = list(csv.DictReader(io.StringIO((tmp_path / "tables" / "table1_tests.csv").read_text())))
    assert len(rows_csv) == len(table.compare) * 3 * 4
    first = next(r for r in rows_csv if r["group"] == "10 cm" and r["metric"] == "cd")
    assert first["a"] == "PointBERT / Binary Pred." and first["n_pairs"] == "9"


def test_a_single_episode_cell_shows_no_std_and_a_one_goal_ablation_table_still_tests(tmp_path):
    one = _write_eval(tmp_path / "one", {(10.0, 0): 12.0})
    two = _write_eval(tmp_path / "two", {(10.0, 0): 11.0, (10.0, 1): 13.0})
    table = ablation_table(
        [TableRow(("PointBERT", "Pretraining"), one), TableRow(("PointBERT", "Regression"), two)]
    )
    md = table.markdown()
    assert "12.0 ± — (1)" in md and "12.0 ± 1.4 (2)" in md
    t = table.tests()[(0, 1, "", "cd")]
    assert (t.n_pairs, t.mean_diff, t.p_value) == (1, pytest.approx(1.0), None)


@pytest.mark.parametrize("n", [9, 18])
def test_the_detectable_difference_is_found_at_p_below_005_in_80_percent_of_simulated_paired_samples(n):
    rng = np.random.default_rng(29 + n)
    sd = 1.7  # mm: the spread of the paired differences
    mde = detectable_difference(sd, n)
    at_mde = rng.normal(mde, sd, size=(4000, n))  # 4000 paired samples whose true effect is the MDE
    power = np.mean(wilcoxon(at_mde, axis=1).pvalue < 0.05)
    assert 0.78 <= power <= 0.85  # the t-test's MDE without the exact test's size gives 0.76 at n = 9
    half = np.mean(wilcoxon(rng.normal(mde / 2, sd, size=(4000, n)), axis=1).pvalue < 0.05)
    assert half < 0.4
    assert detectable_difference(2 * sd, n) == pytest.approx(2 * mde)  # in the metric's unit


def test_the_detectable_difference_matches_the_normal_formula_for_many_pairs_and_is_withheld_for_few():
    # Large n: (z_0.975 + z_0.8) * sd / sqrt(n * 3 / pi), the textbook MDE at the test's efficiency.
    assert detectable_difference(1.0, 200) == pytest.approx(2.8016 / np.sqrt(200 * 3 / np.pi), rel=0.01)
    assert signed_rank_size(9) == pytest.approx(10 / 256)  # p = 2 P(T <= 5) = 0.039, exact at n = 9
    assert signed_rank_size(5) == 0.0 and detectable_difference(1.0, 6) is None
    assert detectable_difference(0.0, 9) == 0.0 and detectable_difference(None, 9) is None
    # A paired comparison carries the detectable difference of its own differences' spread.
    keys = [(10.0, r) for r in range(9)]
    a = {k: 7.0 + 0.3 * i for i, k in enumerate(keys)}
    b = {k: 7.2 + 0.1 * i * (-1) ** i for i, k in enumerate(keys)}
    t = paired_test(a, b)
    diff = np.array([a[k] - b[k] for k in keys])
    assert t.sd_diff == pytest.approx(diff.std(ddof=1))
    assert t.mde == pytest.approx(detectable_difference(diff.std(ddof=1), 9))


def test_the_verdict_reads_reproduced_contradicted_or_undetermined():
    def test(diff, p, mde, n=9):
        return PairedTest(n, diff, p, mde=mde)

    assert verdict(test(-1.0, 0.004, 0.8), paper_diff=-0.3) == "reproduced"  # significant, same sign
    assert verdict(test(+1.0, 0.004, 0.8), paper_diff=-0.3) == "contradicted"  # significant, other sign
    # Not significant although the test would have seen the paper's 1.1 mm (detectable 0.5 mm): no effect.
    assert verdict(test(-0.1, 0.6, 0.5), paper_diff=-1.1) == "contradicted"
    assert verdict(test(-0.1, 0.6, 1.1), paper_diff=-1.1) == "contradicted"  # the boundary: detectable
    # Not significant and the paper's 0.3 mm is below what 9 pairs resolve.
    assert verdict(test(-0.1, 0.6, 0.9), paper_diff=-0.3) == "undetermined"
    assert verdict(test(-2.0, 0.0625, None, n=5), paper_diff=-1.0) == "undetermined"  # too few pairs
    assert verdict(PairedTest(0, None, None), paper_diff=-1.0) == "undetermined"  # not evaluated
    assert verdict(test(0.5, 0.01, 0.3), paper_diff=0.0) == "contradicted"  # the paper saw none
    with pytest.raises(ValueError, match="paper difference"):
        verdict(test(0.5, 0.01, 0.3), paper_diff=float("nan"))


def test_every_comparison_row_is_followed_by_its_detectable_difference_and_trained_rows_by_their_stop(
    tmp_path,
):
    keys = [(10.0, r) for r in range(9)]
    rng = np.random.default_rng(5)
    base = {k: float(rng.uniform(6, 9)) for k in keys}
    other = {k: v + float(rng.normal(0.2, 0.5)) for k, v in base.items()}
    run = tmp_path / "run"
    run.mkdir()
    (run / "log.csv").write_text(
        "step,loss,lr,elapsed_s\n"
        + "".join(f"{s},{0.1 if s > 1000 else 0.2},0.0001,1\n" for s in range(10, 3001, 10))
    )
    (run / "run.json").write_text(json.dumps({"step": 3000, "total_steps": 6000, "finished": True}))
    rows = [
        TableRow(("PointBERT", "Pretraining"), _write_eval(tmp_path / "a", base), run),
        TableRow(("PointBERT", "No pretraining"), _write_eval(tmp_path / "b", other)),
    ]
    table = ablation_table(rows)
    diff = np.array([base[k] - other[k] for k in keys])
    mde = detectable_difference(diff.std(ddof=1), 9)
    md = table.markdown()
    lines = md.splitlines()
    row = lines.index(next(x for x in lines if x.startswith("| Pretraining vs No pretraining")))
    assert lines[row + 1].startswith(f"| ↳ detectable Δ | {mde:.1f} |")
    assert "80 % power" in md
    # The trained row says where its training stopped: the loss halves at 1000, then stays; at 2980 the
    # window before holds 20 steps at 0.2 (mean 0.102): 0.1 is within 2 % of it.
    assert "| 3000 (plateau at 2980) |" in md and md.count("| — |") >= 1
    tests = list(csv.DictReader(io.StringIO(table.tests_csv())))
    assert float(tests[0]["mde"]) == pytest.approx(mde, rel=1e-5)
    assert float(tests[0]["sd_diff"]) == pytest.approx(diff.std(ddof=1), rel=1e-5)
    cells = list(csv.DictReader(io.StringIO(table.csv())))
    assert (cells[0]["stopped_step"], cells[0]["plateau_step"], cells[1]["stopped_step"]) == (
        "3000",
        "2980",
        "",
    )
