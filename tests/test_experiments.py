"""The paper's experiments: table layouts, variants as config values, budgets."""

import pytest

from pinchbot.pipeline.budgets import (
    BUDGETS,
    TABLE1_VARIANTS,
    Variant,
    table1_spec,
    table3_spec,
    variant_overrides,
)


def test_table_one_rows_are_encoder_by_binary_progress_subgoal_like_the_paper():
    labels = [labels for labels, _, _ in table1_spec()]
    assert labels == [
        ("PointBERT", "Binary Pred."),
        ("PointBERT", "Cont. Guid."),
        ("PointBERT", "Sub-Goal"),
        ("DP3 PointNet", "Binary Pred."),
        ("DP3 PointNet", "Cont. Guid."),
        ("DP3 PointNet", "Sub-Goal"),
    ]
    variants = [v for _, v, _ in table1_spec()]
    assert [(v.guidance, v.conditioning) for v in variants[:3]] == [
        ("binary", "goal"),
        ("progress", "goal"),
        ("binary", "subgoal"),
    ]
    assert all(v.objective == "diffusion" and v.pretrained for v in variants)
    assert all(proj for _, _, proj in table1_spec())


def test_table_three_rows_are_the_papers_ablations_per_encoder():
    spec = table3_spec()
    assert [labels for labels, _, _ in spec] == [
        (enc, row)
        for enc in ("PointBERT", "DP3 PointNet")
        for row in ("Pretraining", "No pretraining", "No col. proj.", "Regression")
    ]
    by_label = {labels: (v, proj) for labels, v, proj in spec}
    full, _ = by_label[("PointBERT", "Pretraining")]
    assert by_label[("PointBERT", "No pretraining")] == (Variant("pointbert", pretrained=False), True)
    assert by_label[("PointBERT", "No col. proj.")] == (full, False)  # the same policy, projection off
    assert by_label[("PointBERT", "Regression")] == (Variant("pointbert", objective="regression"), True)


@pytest.mark.parametrize("budget", ["small", "paper"])
def test_every_variant_is_a_valid_training_config(budget):
    from pinchbot.config import load_config
    from pinchbot.policy.train import TrainConfig

    b = BUDGETS[budget]
    for _, v, _ in table1_spec() + table3_spec():
        cfg = load_config(TrainConfig, b.train_preset, list(b.train_overrides) + variant_overrides(v, b))
        assert cfg.policy.encoder.name == v.encoder
        assert cfg.policy.objective == v.objective
        assert cfg.sampler.guidance == v.guidance and cfg.sampler.conditioning == v.conditioning


def test_each_variant_has_its_own_run_directory():
    names = {v.name for _, v, _ in table1_spec() + table3_spec()}
    assert len(names) == 2 * (len(TABLE1_VARIANTS) + 2)  # + no pre-training, regression per encoder


def test_experiment_goals_and_heights_anywhere_in_the_task_range_are_accepted_and_others_refused(tmp_path):
    from pinchbot.eval.cli import goal_and_height_lists
    from pinchbot.eval.runner import EvalConfig
    from pinchbot.pipeline.experiments import run_experiment

    goals, heights = goal_and_height_lists("7,9.5,12", "5,6.25,8")
    assert goals == [7.0, 9.5, 12.0] and heights == [0.05, 0.0625, 0.08]
    EvalConfig(goals_cm=goals, heights_m=heights)  # the range's own edges are in the range
    with pytest.raises(ValueError, match="goals_cm"):
        run_experiment("table1", tmp_path / "x", budget="tiny", goals_cm=[13.0])
    with pytest.raises(ValueError, match="heights_m"):
        run_experiment("table1", tmp_path / "x", budget="tiny", heights_m=[0.09])
    with pytest.raises(ValueError, match="look like metres"):
        goal_and_height_lists(None, "0.06")
    assert not (tmp_path / "x" / "data").exists()  # refused before any work


def test_the_demo_evaluates_off_grid_goals_and_stops_on_the_plateau_rule_only_in_inference():
    from pinchbot.config import load_config
    from pinchbot.pipeline.demo import demo_budget
    from pinchbot.policy.train import TrainConfig

    b = demo_budget(quick=False)
    assert {7.0, 8.0, 10.0, 12.0} <= set(b.goals_cm) and len(b.goals_cm) * b.runs >= 18
    assert set(b.goals_cm) - {8.0, 10.0, 12.0} - {7.0}  # goals between the paper's diameters
    cfg = load_config(TrainConfig, b.train_preset, list(b.train_overrides))
    pc = cfg.policy
    assert pc.termination == "plateau" and pc.plateau_window_working > pc.plateau_window
    # The paper's recipe (every table's budget) keeps the chunk's own gamma.
    paper = load_config(TrainConfig, BUDGETS["cpu"].train_preset, list(BUDGETS["cpu"].train_overrides))
    assert paper.policy.termination == "chunk"


def test_the_plan_lists_what_is_not_cached_yet_with_an_estimate_that_shrinks_as_items_finish(tmp_path):
    from pinchbot.pipeline.experiments import Experiment

    exp = Experiment(tmp_path, BUDGETS["tiny"], workers=1)
    spec = table3_spec()
    lines, before = exp.plan(spec, (10.0,))
    assert lines[0] == "collect 4 demonstrations (~6 s)" and before > 0
    assert (
        sum(x.startswith("train ") for x in lines) == 6 and sum(x.startswith("evaluate ") for x in lines) == 9
    )
    variant = spec[0][1]  # PointBERT, pre-trained
    exp.policy(variant)  # collects, pre-trains its encoder and trains it (tiny budget: seconds)
    after_lines, after = exp.plan(spec, (10.0,))
    gone = ("collect", f"train {variant.name}:", f"pre-train {variant.encoder}")
    assert not any(x.startswith(gone) for x in after_lines)
    assert len(after_lines) == len(lines) - 3 and after < before
    # Two policies at a time: the same items, each training at the 2-job rate, the total shorter.
    two_lines, two = exp.plan(spec, (10.0,), jobs=2)
    assert [x.split(" (~")[0] for x in two_lines] == [x.split(" (~")[0] for x in after_lines] and two < after
    # A budget whose speeds were not measured (a GPU's) lists the items without an estimate.
    gpu = Experiment(tmp_path / "gpu", BUDGETS["paper"])
    lines, seconds = gpu.plan(spec, (10.0,))
    assert seconds is None and "train.epochs=" in lines[3] and "~" not in "".join(lines)


def test_policies_trained_in_parallel_jobs_are_the_ones_one_process_trains_with_the_same_threads(tmp_path):
    import os
    import shutil

    import torch

    from pinchbot.pipeline.experiments import Experiment
    from pinchbot.policy.run_dir import load_checkpoint

    # Two PointNet policies without pre-training (no encoder to pre-train or to share between folders).
    v = Variant("pointnet", pretrained=False)
    spec = [(("a",), v, True), (("b",), Variant("pointnet", objective="regression", pretrained=False), True)]
    parallel = Experiment(tmp_path / "parallel", BUDGETS["tiny"], workers=1)
    parallel.train_missing(spec, jobs=2)
    assert parallel._untrained(spec) == []
    threads = max(1, (os.cpu_count() or 1) // 2)
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        one = Experiment(tmp_path / "one", BUDGETS["tiny"], workers=1)
        shutil.copytree(parallel.out / "data", one.out / "data")  # the same demonstrations, not re-collected
        one.policy(v, progress=False)
    finally:
        torch.set_num_threads(before)
    a, b = (load_checkpoint(e._run(v)[0])[1] for e in (parallel, one))  # the EMA weights
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    with pytest.raises(ValueError, match="jobs must be an integer >= 1"):
        parallel.train_missing(spec, jobs=0)


def test_the_chains_plan_counts_shared_policies_and_episodes_once_and_states_the_three_hour_limit(tmp_path):
    from pinchbot.pipeline.budgets import CPU_CELL_RUNS
    from pinchbot.pipeline.chain import chain_plan, chain_plan_text
    from pinchbot.pipeline.experiments import Experiment

    cpu = BUDGETS["cpu"]
    assert cpu.runs == CPU_CELL_RUNS == 18 and CPU_CELL_RUNS % len(cpu.heights_m) == 0
    exp = Experiment(tmp_path / "exp", cpu, workers=2)
    lines, seconds = chain_plan(exp, jobs=2)
    # Ten policies (Table III's full method is Table I's binary row), trained once each.
    assert sum(x.startswith("train ") for x in lines) == 10
    full = next(x for x in lines if x.startswith("evaluate pointbert-binary-goal-diffusion-pretrained:"))
    assert full.startswith(f"evaluate pointbert-binary-goal-diffusion-pretrained: {3 * 18} episodes")
    assert any(
        x.startswith("evaluate pointbert-binary-goal-regression-pretrained: 18 episodes") for x in lines
    )
    assert lines[-2].startswith(f"evaluate demonstrator: {3 * 18} episodes")
    text = chain_plan_text(exp, jobs=2)
    assert seconds < 3 * 3600 and "at most on 2 idle cores" in text
    assert "within the cpu budget's 3.0 h limit" in text.splitlines()[0]
    assert "OVER the cpu budget's 60 s limit" in chain_plan_text(exp, jobs=2, limit_s=60)
