"""No override is silently ignored: an override that another set field overrules is refused by name."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import pytest

from pinchbot.cli import main
from pinchbot.config import ConfigError, load_config, override_keys
from pinchbot.policy.train import TrainConfig


@dataclass
class _Loop:
    OVERRULED_BY: ClassVar[dict] = {"steps": "epochs"}
    steps: int = 10
    epochs: float | None = None


@dataclass
class _Cfg:
    loop: _Loop = field(default_factory=_Loop)
    name: str = "x"


def _yaml(tmp_path, text: str):
    path = tmp_path / "cfg.yaml"
    path.write_text(text)
    return path


def test_override_keys_are_the_dotted_keys_of_key_value_items():
    assert override_keys(["train.steps=2", " a.b =x=y", "bad"]) == {"train.steps", "a.b"}


def test_an_overridden_field_that_a_set_field_overrules_is_refused_naming_both(tmp_path):
    path = _yaml(tmp_path, "loop:\n  epochs: 3\n")
    with pytest.raises(
        ConfigError, match=r"loop\.steps=2 would be ignored: loop\.epochs=3 .*loop\.epochs=null"
    ):
        load_config(_Cfg, path, ["loop.steps=2"])
    with pytest.raises(ConfigError, match=r"loop\.steps and loop\.epochs are both overridden"):
        load_config(_Cfg, path, ["loop.steps=2", "loop.epochs=4"])


def test_an_override_counts_once_the_overruling_field_is_unset_or_was_never_set(tmp_path):
    cfg = load_config(_Cfg, _yaml(tmp_path, "loop:\n  epochs: 3\n"), ["loop.steps=2", "loop.epochs=null"])
    assert (cfg.loop.steps, cfg.loop.epochs) == (2, None)
    assert load_config(_Cfg, _yaml(tmp_path, "name: y\n"), ["loop.steps=2"]).loop.steps == 2
    # The overruling field's own override, and a YAML holding both (a saved run's config), are fine.
    assert load_config(_Cfg, _yaml(tmp_path, "loop:\n  steps: 5\n  epochs: 3\n")).loop.epochs == 3
    assert load_config(_Cfg, _yaml(tmp_path, "loop:\n  epochs: 3\n"), ["loop.epochs=6"]).loop.epochs == 6


def test_train_steps_on_the_paper_preset_is_refused_with_both_field_names():
    with pytest.raises(ConfigError) as err:
        load_config(TrainConfig, "paper", ["train.steps=2"])
    assert "train.steps=2" in str(err.value) and "train.epochs=1500" in str(err.value)


def test_train_steps_with_epochs_unset_trains_exactly_that_many_steps_on_the_paper_preset():
    cfg = load_config(TrainConfig, "paper", ["train.epochs=null", "train.steps=2"])
    assert cfg.train.total_steps(samples_per_epoch=3600, n_processes=1) == 2
    assert load_config(TrainConfig, "paper").train.total_steps(3600) == 675_000  # epochs 1500 x 3600 / 8


def test_the_train_command_refuses_it_before_reading_data_or_writing_the_run(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(
        [
            "train",
            "--config",
            "paper",
            "--data",
            str(tmp_path / "none.zarr"),
            "--out",
            str(out),
            "train.steps=2",
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("pinchbot train: error: override train.steps=2 would be ignored")
    assert "train.epochs" in err and not out.exists()
