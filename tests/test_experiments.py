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
