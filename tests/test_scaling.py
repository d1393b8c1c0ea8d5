"""The data-scaling experiment: one row per number of demonstrations, a table and a plot."""

from __future__ import annotations

import pytest

from pinchbot.pipeline.budgets import BUDGETS
from pinchbot.pipeline.scaling import run_scaling
from pinchbot.policy.run_dir import read_run_info


# 96 s measured at load 9 on 2 cores: two tiny pipelines (collect, pre-train, train, evaluate).
@pytest.mark.slow
def test_scaling_trains_one_policy_per_number_of_demonstrations_and_tabulates_them(tmp_path):
    paths = run_scaling(tmp_path, BUDGETS["tiny"], demos=(3, 2), goals_cm=(10.0,), runs=1)
    md = (tmp_path / "tables" / "scaling.md").read_text()
    rows = [line for line in md.splitlines() if line.startswith("| ") and line[2].isdigit()]
    assert [r.split("|")[1].strip() for r in rows] == ["2", "3"]
    for n in (2, 3):
        run = tmp_path / f"n{n:04d}" / "runs" / "pointnet-binary-goal-diffusion-pretrained"
        assert read_run_info(run)["finished"]
        # The demo's recipe: it stops on the plateau rule (docs/termination.md).
        assert "termination: plateau" in (run / "policy.yaml").read_text()
    # One pre-trained encoder and one goal cache serve every N.
    assert (tmp_path / "pretrain" / "pointnet").is_dir() and not (tmp_path / "n0002" / "pretrain").exists()
    assert (tmp_path / "figures" / "scaling.png").stat().st_size > 1000
    assert len(paths) == 3
