"""Plateau termination (policy.termination) and the wasted-pinch share: gamma from the observed CD
to the goal, and pinches that change the shape by less than the sampling floor."""

import numpy as np
import pytest
import torch

from pinchbot.config import load_config
from pinchbot.control.rollout import score_episode, wasted_share
from pinchbot.data.normalizer import Normalizer
from pinchbot.data.synthetic import synthetic_episode
from pinchbot.frames import HOME_ACTION
from pinchbot.metrics import SAMPLING_FLOOR_MM
from pinchbot.policy.config import PolicyConfig
from pinchbot.policy.modeling import PolicyModel
from pinchbot.policy.policy import PinchBotPolicy, plateau_reached
from pinchbot.policy.train import TrainConfig
from tests.tiny_configs import TINY_POLICY


def test_plateau_is_reached_when_the_best_cd_gained_less_than_the_threshold_over_the_window():
    falling = [20.0, 15.0, 12.0, 10.0, 9.0]
    assert not plateau_reached(falling, window=3, gain_mm=0.5)
    assert not plateau_reached(falling[:3], window=3, gain_mm=100.0)  # too few actions to judge
    flat = falling + [9.2, 8.9, 9.1]  # best 9.0 -> 8.9 over the last 3 actions
    assert plateau_reached(flat, window=3, gain_mm=0.5)
    assert not plateau_reached(flat, window=3, gain_mm=0.05)
    # A bad state after the best does not hide the plateau (the best so far counts, not the last).
    assert plateau_reached(falling + [9.0, 14.0, 9.1], window=3, gain_mm=0.5)


def test_termination_settings_are_checked():
    for bad, match in (
        ({"termination": "never"}, "policy.termination"),
        ({"plateau_window": 0}, "plateau_window"),
        ({"plateau_gain_mm": -1.0}, "plateau_gain_mm"),
    ):
        with pytest.raises(ValueError, match=match):
            PolicyConfig(**bad)


def _policy(termination: str):
    cfg = load_config(
        TrainConfig,
        None,
        TINY_POLICY
        + [
            "policy.inference_scheduler=ddim",
            "policy.num_inference_steps=2",
            f"policy.termination={termination}",
            "policy.plateau_window=2",
            "policy.plateau_gain_mm=0.5",
        ],
    )
    ep = synthetic_episode(10, 96, seed=0, diameter_m=0.1)
    torch.manual_seed(0)
    model = PolicyModel(cfg.spec()).eval()
    return PinchBotPolicy(model, Normalizer.fit([ep]), seed=0), ep


def test_plateau_termination_says_stop_once_the_state_no_longer_approaches_the_goal():
    policy, ep = _policy("plateau")
    goal = ep.clouds[-1]
    # States approach the goal (the episode's own states), then stay where they are.
    states = [ep.clouds[0], ep.clouds[5], ep.clouds[9], ep.clouds[9], ep.clouds[9]]
    gammas = [
        policy.select_action({"point_cloud": s, "agent_pos": HOME_ACTION, "goal": goal})[7] for s in states
    ]
    assert gammas == [-1.0, -1.0, -1.0, -1.0, 1.0]
    policy.reset(seed=0)  # a new episode forgets the old one's distances
    assert (
        policy.select_action({"point_cloud": ep.clouds[9], "agent_pos": HOME_ACTION, "goal": goal})[7] == -1.0
    )


def test_a_policy_still_working_by_its_own_gamma_is_given_the_longer_window():
    policy, ep = _policy("plateau")
    policy.cfg.plateau_window_working = 4  # plateau_window 2
    obs = {"point_cloud": ep.clouds[0], "agent_pos": HOME_ACTION, "goal": ep.clouds[-1]}
    action = policy.predict_chunk(obs)[0]

    def gammas(chunk_gamma: float, cds) -> list[float]:
        policy.reset(seed=0)
        action[7] = chunk_gamma
        return [policy.terminate(action, obs, cd_mm=cd)[7] for cd in cds]

    stalled = [20.0, 15.0, 15.0, 15.0, 15.0, 15.0]  # no progress after the second state
    assert gammas(-1.0, stalled) == [-1.0] * 5 + [1.0]  # working: 4 actions of no progress
    assert gammas(1.0, stalled) == [-1.0] * 3 + [1.0] * 3  # done by its gamma: 2 are enough
    policy.cfg.plateau_window_working = 0  # off: the one window whatever the chunk says
    assert gammas(-1.0, stalled) == [-1.0] * 3 + [1.0] * 3
    with pytest.raises(ValueError, match="plateau_window_working"):
        PolicyConfig(plateau_window_working=-1)


def test_chunk_termination_keeps_the_gamma_the_chunk_predicted():
    policy, ep = _policy("chunk")
    obs = {"point_cloud": ep.clouds[0], "agent_pos": HOME_ACTION, "goal": ep.clouds[-1]}
    chunk = policy.predict_chunk(obs)
    policy.reset(seed=0)
    got = np.array([policy.select_action(obs)[7] for _ in range(policy.n_action_steps)])
    np.testing.assert_allclose(got, chunk[: policy.n_action_steps, 7])


def test_a_pinch_that_leaves_the_shape_as_it_was_counts_as_wasted():
    ep = synthetic_episode(6, 256, seed=1, diameter_m=0.1)
    clouds = np.concatenate([ep.clouds, ep.clouds[-1:]])  # one more action that changes nothing
    actions = np.concatenate([ep.actions, ep.actions[-1:]])
    result = score_episode(clouds, actions, ep.clouds[-1])
    changes = [s.shape_change_mm for s in result.steps]
    assert changes[-1] == 0.0
    floor = SAMPLING_FLOOR_MM["cd"]
    assert wasted_share(result.steps) == pytest.approx(np.mean([c < floor for c in changes]))
    assert result.to_dict()["wasted_share"] == wasted_share(result.steps)
    assert wasted_share([{"shape_change_mm": None}]) is None  # older records did not store it
    # Behind simulated cameras the true surface's change decides (camera clouds are another measure).
    steps = [
        {"shape_change_mm": 1.0, "shape_change_true_mm": 9.0},
        {"shape_change_mm": 9.0, "shape_change_true_mm": 1.0},
    ]
    assert wasted_share(steps) == 0.5 and wasted_share(steps[:1]) == 0.0


def test_the_readme_result_paragraph_is_rewritten_from_a_demo_summary_between_its_markers(tmp_path):
    from pinchbot.pipeline.demo_report import README_END, README_START, readme_paragraph, update_readme

    row = {"goal_cm": 9.0, "policy_episodes": 3}
    targets = {"cd_ratio": 1.05, "actions_ratio": 1.1, "paper_goals_cd_mm": 7.9}
    summary = dict(
        rows=[row],
        episodes=3,
        mean_initial_cd_mm=16.0,
        mean_policy_cd_mm=7.4,
        mean_demo_cd_mm=7.0,
        fraction_of_demonstrator_improvement=0.96,
        stopped_by_gamma=3,
        at_cap=0,
        mean_policy_actions=27.0,
        mean_demo_actions=25.0,
        targets=targets,
        table_markdown="| goal |\n|---|\n| 9 |",
    )
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{README_START}\nold numbers\n{README_END}\nrest\n")
    update_readme(readme, summary)
    text = readme.read_text()
    assert "(oracle observations; 3 episodes" in text
    assert "(camera observations; 3 episodes" in readme_paragraph({**summary, "observation": "cameras"})
    assert "old numbers" not in text and text.startswith("intro\n") and text.endswith(f"{README_END}\nrest\n")
    assert readme_paragraph(summary) in text and "7.4 mm" in text and "3/3 episodes" in text
    update_readme(readme, summary)
    assert readme.read_text() == text  # idempotent
    (tmp_path / "plain.md").write_text("no markers\n")
    with pytest.raises(ValueError, match="no demo-result block"):
        update_readme(tmp_path / "plain.md", summary)
