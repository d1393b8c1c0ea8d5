"""The plateau rule (the last 1000 steps' mean loss within 2 % of the 1000 before) on synthetic loss logs,
and the training status the tables read from a run folder's run.json and log.csv."""

from __future__ import annotations

import pytest

from pinchbot.utils.io import atomic_write_json, atomic_write_text
from pinchbot.utils.training import LOG_CSV, RUN_INFO, plateau_step, training_status


def _blocks(*levels, every=10, block=1000):
    """Log rows every ``every`` steps; the loss is ``levels[k]`` over the k-th block of ``block`` steps."""
    return [(s, float(levels[(s - 1) // block])) for s in range(every, block * len(levels) + 1, every)]


def test_the_plateau_is_reached_at_the_first_step_whose_last_window_is_within_two_percent_of_the_one_before():
    rows = _blocks(2.0, 1.5, 1.0, 0.99, 0.99, 0.99, every=100)
    # 2000: 1.5 vs 2.0 (-25 %); 3000: 1.0 vs 1.5; 3100-3900 mix 1.0 and 0.99 against 1.5 and 1.0;
    # 4000: 0.99 vs 1.0 (-1 %): the first.
    assert plateau_step(rows) == 4000
    # 0.5 %: at 4600 the window before holds 400 steps at 1.0 and 600 at 0.99 (0.994; 0.4 % above).
    assert plateau_step(rows, rel_tol=0.005) == 4600
    assert plateau_step(rows, window=2000) == 6000  # (4000, 6000] at 0.99 vs (2000, 4000] at 0.995


def test_a_loss_still_falling_five_percent_per_thousand_steps_has_not_reached_the_plateau():
    rows = [(s, 0.3 * 0.95 ** (s / 1000)) for s in range(10, 6001, 10)]
    assert plateau_step(rows) is None
    assert plateau_step(rows, rel_tol=0.06) == 2000  # a 5 % fall is within 6 %
    assert plateau_step(rows[:150]) is None  # 1500 steps: no two windows yet
    assert plateau_step([]) is None


def test_the_boundary_counts_as_reached_and_a_rise_beyond_the_tolerance_does_not():
    assert plateau_step(_blocks(50, 49)) == 2000  # |49 - 50| = 1 = 2 % of 50 exactly
    assert plateau_step(_blocks(50, 48.99)) is None
    assert plateau_step(_blocks(50, 51)) == 2000
    assert plateau_step(_blocks(50, 51.5)) is None  # 3 % higher is not a plateau either


def test_each_row_weighs_by_the_steps_it_covers():
    # A checkpoint row at 1003 splits the row of steps 1001-1010: 3 steps at 42 and 7 at 52, mean 49,
    # so the window still averages 49 exactly (one weight per row would average 48.95: no plateau).
    rows = _blocks(50, 49)
    split = [r for r in rows if r[0] != 1010] + [(1003, 42.0), (1010, 52.0)]
    assert plateau_step(sorted(split)) == 2000


def test_bad_plateau_arguments_are_refused_with_a_sentence():
    with pytest.raises(ValueError, match="window must be a positive"):
        plateau_step(_blocks(1, 1), window=0)
    with pytest.raises(ValueError, match="rel_tol must be a finite"):
        plateau_step(_blocks(1, 1), rel_tol=-0.01)
    with pytest.raises(ValueError, match="strictly increasing"):
        plateau_step([(20, 1.0), (10, 1.0)])


def _run(folder, rows, step, finished=True, **extra):
    folder.mkdir(parents=True)
    body = "".join(f"{s},{v:.6g},0.0001,{s / 10:.2f}\n" for s, v in rows)
    atomic_write_text(folder / LOG_CSV, "step,loss,lr,elapsed_s\n" + body)
    info = {"format": "pinchbot-run", "step": step, "total_steps": 6000, "finished": finished, **extra}
    atomic_write_json(folder / RUN_INFO, info)
    return folder


def test_a_runs_training_status_says_where_it_stopped_and_whether_it_reached_the_plateau(tmp_path):
    flat = training_status(_run(tmp_path / "flat", _blocks(0.2, 0.12, 0.118, 0.118, 0.118, 0.118), 6000))
    assert (flat.step, flat.total_steps, flat.plateau, flat.reached) == (6000, 6000, 3000, True)
    assert flat.text() == "6000 (plateau at 3000)"
    falling = [(s, 0.3 * 0.95 ** (s / 1000)) for s in range(10, 6001, 10)]
    still = training_status(_run(tmp_path / "falling", falling, 6000))
    assert not still.reached and still.change == pytest.approx(-0.05, abs=0.002)
    assert still.text() == "6000 (no plateau: -5.0 % / 1000)"
    # Rows past the step of run.json (logged after the last checkpoint of a killed run) are not counted.
    early = training_status(_run(tmp_path / "early", _blocks(0.2, 0.12, 0.118, 0.118), 2500, False))
    assert early.plateau is None and early.text() == "2500 (no plateau: -25.6 % / 1000) unfinished"
    # The rule the trainer stopped by, when run.json names it, is the one the table applies.
    own = training_status(_run(tmp_path / "own", falling, 6000, plateau={"window": 1000, "rel_tol": 0.06}))
    assert own.plateau == 2000 and own.rel_tol == 0.06
    assert training_status(tmp_path / "none") is None
