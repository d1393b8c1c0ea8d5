"""Policy / training configuration: presets, variants as values, bad values rejected naming the field."""

import pytest

from pinchbot.cli import main
from pinchbot.config import ConfigError, load_config
from pinchbot.policy.train import TrainConfig


def test_paper_preset_has_the_reference_sizes():
    cfg = load_config(TrainConfig, "paper")
    assert cfg.policy.encoder.name == "pointbert" and cfg.policy.encoder.trans_dim == 384
    assert cfg.policy.encoder.depth == 12 and cfg.policy.encoder.num_group == 64
    assert cfg.policy.down_dims == (256, 512, 1024) and cfg.policy.embed_dim == 512
    assert cfg.sampler.n_points == 2048 and cfg.sampler.horizon == 16 and cfg.policy.n_action_steps == 4
    assert cfg.policy.num_train_timesteps == 100 and cfg.policy.beta_schedule == "squaredcos_cap_v2"
    assert (cfg.train.lr, cfg.train.weight_decay, cfg.train.warmup_steps) == (1e-4, 1e-6, 500)
    assert (cfg.train.batch_size, cfg.train.epochs, cfg.train.ema_power) == (8, 1500, 0.75)
    # the reference's epoch: one sample per (demonstration, rotation copy): 20 x 180 = 3600
    assert cfg.train.total_steps(3600) == 1500 * 3600 // 8
    assert cfg.policy.action_frame == "world"  # the paper's action representation


def test_cpu_small_preset_uses_the_small_networks_and_fast_inference():
    cfg = load_config(TrainConfig, "cpu-small")
    assert cfg.policy.encoder.name == "pointnet" and cfg.policy.encoder.preset == "small"
    assert cfg.policy.down_dims == (32, 64, 128) and cfg.sampler.n_points <= 1024
    assert cfg.policy.inference_scheduler == "ddim" and cfg.policy.num_inference_steps == 10
    assert cfg.policy.action_frame == "polar"


def test_variants_are_config_values():
    cfg = load_config(
        TrainConfig,
        "cpu-small",
        [
            "sampler.guidance=progress",
            "sampler.conditioning=subgoal",
            "policy.objective=regression",
            "policy.encoder.name=pointbert",
            "policy.freeze_encoder=true",
            "policy.pretrained=/some/dir",
        ],
    )
    assert (cfg.sampler.guidance, cfg.sampler.conditioning, cfg.policy.objective) == (
        "progress",
        "subgoal",
        "regression",
    )
    assert (
        cfg.policy.encoder.name == "pointbert"
        and cfg.policy.freeze_encoder
        and cfg.policy.pretrained == "/some/dir"
    )


BAD = [
    ("policy.objective=classification", "policy.objective"),
    ("sampler.guidance=maybe", "sampler.guidance"),
    ("sampler.conditioning=image", "sampler.conditioning"),
    ("policy.encoder.name=pointnet2", "encoder.name"),
    ("policy.inference_scheduler=euler", "policy.inference_scheduler"),
    ("policy.num_inference_steps=500", "policy.num_inference_steps"),
    ("policy.n_action_steps=17", "policy.n_action_steps"),
    ("policy.action_frame=cylindrical", "policy.action_frame"),
    ("sampler.horizon=10", "sampler.horizon"),
    ("policy.down_dims=[30,60]", "policy.down_dims"),
    ("policy.subgoal_discount=1.5", "policy.subgoal_discount"),
    ("policy.freeze_encoder=3", "policy.freeze_encoder"),
    ("train.lr=-0.1", "train.lr"),
    ("train.batch_size=0", "train.batch_size"),
    ("train.checkpoint_every=0", "train.checkpoint_every"),
    ("train.device=tpu", "train.device"),
    ("train.ema_max_decay=1.0", "train.ema_max_decay"),
    ("policy.unet=big", "unet"),
]


@pytest.mark.parametrize("override,field", BAD, ids=[b[0] for b in BAD])
def test_bad_config_values_are_rejected_with_a_sentence_naming_the_field(override, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        load_config(TrainConfig, "cpu-small", [override])


def test_cli_rejects_a_bad_value_at_start_before_reading_data(tmp_path, capsys):
    rc = main(
        [
            "train",
            "--config",
            "cpu-small",
            "--data",
            str(tmp_path / "missing.zarr"),
            "--out",
            str(tmp_path / "run"),
            "--no-progress",
            "policy.objective=classification",
        ]
    )
    assert rc == 2
    assert "policy.objective" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
