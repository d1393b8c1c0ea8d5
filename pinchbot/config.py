"""One configuration system: typed dataclasses, YAML presets, ``key=value`` overrides.

A config class is a (possibly nested) dataclass whose ``__post_init__`` rejects bad values with a
sentence naming the field. ``load_config(Cls, "cpu-small", ["policy.horizon=8"])`` reads the preset
``pinchbot/configs/cpu-small.yaml`` (or a YAML path), applies the overrides and builds ``Cls``.
Unknown keys are an error, never silently ignored.

No override is silently overruled either: a config class may declare, as the class attribute
``OVERRULED_BY = {"steps": "epochs"}``, that a field is ignored while another one is set (not None).
An override of the overruled field (``train.steps=2``) while the overruling one stays set
(``train.epochs: 1500`` from the preset) is then an error naming both fields; overriding both to a
consistent pair (``train.epochs=null train.steps=2``) is fine.
"""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path
from typing import Any, TypeVar

import yaml

from pinchbot.atomic import atomic_write_text

PRESET_DIR = Path(__file__).parent / "configs"
T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value or key is wrong; the message names it."""


def preset_names() -> list[str]:
    return sorted(p.stem for p in PRESET_DIR.glob("*.yaml"))


def read_yaml_source(source: str | Path | None) -> dict:
    """A preset name, a YAML path, or None (defaults) -> a plain dict."""
    if source is None:
        return {}
    path = Path(source)
    if not path.suffix and (PRESET_DIR / f"{source}.yaml").exists():
        path = PRESET_DIR / f"{source}.yaml"
    if not path.exists():
        raise ConfigError(
            f"config {source!r} is neither a preset ({', '.join(preset_names())}) nor a YAML file"
        )
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except (yaml.YAMLError, UnicodeDecodeError) as e:  # a syntax error, a !!python tag, binary bytes
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ConfigError(f"config file {path}: not valid YAML ({first})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path} must hold a mapping at the top level")
    return data


def apply_overrides(data: dict, overrides: list[str] | None) -> dict:
    """Apply ``a.b=value`` strings (value parsed as YAML) to a nested dict, in place."""
    for item in overrides or []:
        if "=" not in item:
            raise ConfigError(f"override {item!r} must look like key=value (e.g. train.batch_size=32)")
        key, raw = item.split("=", 1)
        node = data
        parts = key.strip().split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override {item!r}: {part!r} is not a section")
        node[parts[-1]] = yaml.safe_load(raw)
    return data


def override_keys(overrides: list[str] | None) -> set[str]:
    """The dotted keys that ``key=value`` overrides set (``["train.steps=2"]`` -> ``{"train.steps"}``)."""
    return {item.split("=", 1)[0].strip() for item in overrides or [] if "=" in item}


def check_overruled(cls: type, data: dict, path: str, explicit: set[str]) -> None:
    """Refuse an explicit override of a field that ``cls.OVERRULED_BY`` says another set field
    overrules (the message names both fields and how to make the override count)."""
    for field_name, by in getattr(cls, "OVERRULED_BY", {}).items():
        key, by_key = f"{path}{field_name}", f"{path}{by}"
        if key not in explicit or data.get(by) is None:
            continue
        if by_key in explicit:
            raise ConfigError(
                f"{key} and {by_key} are both overridden, but {by_key} overrules {key} when set; "
                f"set {by_key}=null to use {key}, or leave {key} out"
            )
        raise ConfigError(
            f"override {key}={data.get(field_name)!r} would be ignored: {by_key}={data[by]!r} (from the "
            f"config) overrules it; add {by_key}=null to use {key}, or override {by_key} instead"
        )


def from_dict(cls: type[T], data: dict | None, path: str = "", explicit: set[str] | None = None) -> T:
    """Build dataclass ``cls`` from a nested dict, rejecting unknown keys by name.

    explicit: dotted keys set by overrides (see :func:`override_keys`), checked against each class's
    ``OVERRULED_BY`` (see the module docstring).
    """
    data = dict(data or {})
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        where = f" in section {path!r}" if path else ""
        raise ConfigError(f"unknown config key(s) {unknown}{where}; known: {sorted(fields)}")
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        hint = hints[name]
        if dataclasses.is_dataclass(hint):
            if not isinstance(value, dict):
                raise ConfigError(f"config section {path + name!r} must be a mapping, got {value!r}")
            kwargs[name] = from_dict(hint, value, f"{path}{name}.", explicit)
        else:
            kwargs[name] = _coerce(value, hint, path + name)
    if explicit:
        check_overruled(cls, data, path, explicit)
    return cls(**kwargs)


def _coerce(value: Any, hint: Any, name: str) -> Any:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if value is None:
        return None
    if origin in (tuple, list) and isinstance(value, (list, tuple)):
        return tuple(value) if origin is tuple else list(value)
    if hint is float and isinstance(value, str):
        # YAML 1.1 reads "1e-4" (no dot) as a string; accept it as the number it is.
        try:
            return float(value)
        except ValueError:
            raise ConfigError(f"config field {name!r} must be a number, got {value!r}") from None
    if hint is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if hint is int and isinstance(value, float) and value.is_integer():
        return int(value)
    if hint in (int, float, str, bool) and not isinstance(value, hint):
        raise ConfigError(f"config field {name!r} must be {hint.__name__}, got {value!r}")
    if origin is typing.Union and type(None) in args:
        inner = [a for a in args if a is not type(None)][0]
        return _coerce(value, inner, name)
    return value


def to_dict(cfg: Any) -> dict:
    return dataclasses.asdict(cfg)


def load_config(cls: type[T], source: str | Path | None = None, overrides: list[str] | None = None) -> T:
    """Preset or YAML path + overrides -> validated ``cls`` instance (an override that another set
    field would overrule is an error, see the module docstring)."""
    return from_dict(
        cls, apply_overrides(read_yaml_source(source), overrides), explicit=override_keys(overrides)
    )


def save_config(cfg: Any, path: str | Path) -> None:
    """Write ``cfg`` as YAML to ``path``, atomically."""
    atomic_write_text(path, yaml.safe_dump(to_dict(cfg), sort_keys=False))


def check(condition: bool, message: str) -> None:
    """Raise ``ConfigError(message)`` unless ``condition``; for ``__post_init__`` checks."""
    if not condition:
        raise ConfigError(message)


# --- Field rules: a field's check as data ---------------------------------------------------------
#
# A rule is ``(requirement, ok)``: ``ok(value)`` says whether a value is allowed and ``requirement``
# completes the sentence "SECTION.FIELD must be ___, got VALUE". A config class lists its rules in a
# table ``{field: rule}`` and runs them with ``check_fields`` in its ``__post_init__``; checks that
# relate two fields stay code beside it.

Rule = tuple[str, typing.Callable[[Any], bool]]


def is_positive_int(value) -> bool:
    """An int > 0 (not a bool, which Python counts as an int)."""
    return isinstance(value, int) and not isinstance(value, bool) and value > 0


TRUE_OR_FALSE: Rule = ("true or false", lambda v: isinstance(v, bool))
POSITIVE_INT: Rule = ("a positive integer", is_positive_int)


def one_of(choices) -> Rule:
    """The rule "one of ``choices``" (a tuple of allowed values, as the message shows them)."""
    choices = tuple(choices)
    return (f"one of {choices}", lambda v: v in choices)


def check_fields(cfg: Any, section: str, rules: dict[str, Rule]) -> None:
    """Run ``rules`` on ``cfg``'s fields in the table's order; the first broken one raises
    ``ConfigError("SECTION.FIELD must be REQUIREMENT, got VALUE")``."""
    for name, (requirement, ok) in rules.items():
        value = getattr(cfg, name)
        check(ok(value), f"{section}.{name} must be {requirement}, got {value!r}")
