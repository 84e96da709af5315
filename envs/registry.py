"""The env registry: ``register(name, factory, default_config_fn)``, ``make(name, **overrides)``.

A factory builds an env from a frozen-dataclass config; ``default_config_fn()``
returns that config's defaults. Either may be a callable or a lazy ``"module:attr"``
string, so that registering a heavy scene (the MJX arenas) costs nothing until it is
made. Overrides replace config fields by name: a top-level field, or a field of a
nested config (e.g. ``max_range`` of ``robot``) when exactly one nested config has
it; a nested config may also be given whole or, for a string value, by the name of a
preset: ``from_preset(name)`` when the config class has one (``reward="paper"``,
``"progress"``, ``"shaped"``: ``RewardConfig.from_preset``), else a classmethod of
that name returning the config.

A config whose defaults depend on one another defines ``follow_overrides(before,
given)``: called with the config before the overrides and the override keys, it
returns the config with the dependent fields the caller did not give brought into
line (``GridConfig``: the robot's ``distance_scale`` follows ``size``).

The reward's shaping discount must be the learner's: pass
``envs.make(name, shaping_gamma=agent_config.gamma)`` (a field of ``reward``, so it
applies on top of a ``reward=`` preset given in the same call).
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable
from typing import Any, NamedTuple


class _Entry(NamedTuple):
    factory: Callable[[Any], Any] | str
    default_config_fn: Callable[[], Any] | str
    description: str


_REGISTRY: dict[str, _Entry] = {}


def _resolve(target: Callable | str) -> Callable:
    if callable(target):
        return target
    module_name, sep, attr = target.partition(":")
    if not sep:
        raise ValueError(f"lazy reference must look like 'module:attr', got {target!r}")
    return getattr(importlib.import_module(module_name), attr)


def register(
    name: str,
    factory: Callable[[Any], Any] | str,
    default_config_fn: Callable[[], Any] | str,
    *,
    description: str = "",
    overwrite: bool = False,
) -> None:
    """Add an env. ``factory(config) -> Env``; ``default_config_fn() -> config``.

    Raises ValueError if ``name`` is taken (unless ``overwrite``) or empty.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"env name must be a non-empty string, got {name!r}")
    if name in _REGISTRY and not overwrite:
        raise ValueError(f"env '{name}' is already registered (pass overwrite=True to replace)")
    _REGISTRY[name] = _Entry(factory, default_config_fn, description)


def list_envs() -> tuple[str, ...]:
    """Registered names, sorted."""
    return tuple(sorted(_REGISTRY))


def _entry(name: str) -> _Entry:
    if name not in _REGISTRY:
        raise ValueError(f"unknown env '{name}'; valid: {', '.join(list_envs())}")
    return _REGISTRY[name]


def describe(name: str) -> str:
    """The one-line description given at registration."""
    return _entry(name).description


def default_config(name: str):
    """The default config of env ``name`` (a frozen dataclass)."""
    return _resolve(_entry(name).default_config_fn)()


def _valid_keys(config) -> list[str]:
    keys = []
    for field in dataclasses.fields(config):
        keys.append(field.name)
        value = getattr(config, field.name)
        if dataclasses.is_dataclass(value):
            keys.extend(f"{f.name} (of {field.name})" for f in dataclasses.fields(value))
    return keys


def _preset(cls, key: str, name: str, current=None):
    """The ``cls`` config of preset ``name`` (module docstring); ValueError if none.

    ``current``: the env's default value of the field, passed to ``from_preset`` as
    ``default`` (so that a preset can mean "the env's own default")."""
    from_preset = getattr(cls, "from_preset", None)
    if callable(from_preset):
        try:
            return from_preset(name, default=current)
        except ValueError as err:
            raise ValueError(
                f"'{name}' is not a preset of {cls.__name__} for '{key}': {err}"
            ) from None
    preset = getattr(cls, name, None)
    if not (callable(preset) and isinstance(preset(), cls)):
        raise ValueError(f"'{name}' is not a preset of {cls.__name__} for '{key}'")
    return preset()


def apply_overrides(config, overrides: dict[str, Any]):
    """``config`` with ``overrides`` applied (rules in the module docstring).

    Raises ValueError for an unknown or ambiguous key (listing the valid ones), an
    unknown preset name, or a value the config's own validation rejects.
    """
    top = {f.name for f in dataclasses.fields(config)}
    direct: dict[str, Any] = {}
    nested: dict[str, dict[str, Any]] = {}
    for key, value in overrides.items():
        if key in top:
            current = getattr(config, key)
            if dataclasses.is_dataclass(current) and isinstance(value, str):
                value = _preset(type(current), key, value, current)
            direct[key] = value
            continue
        owners = [
            name
            for name in top
            if dataclasses.is_dataclass(getattr(config, name))
            and key in {f.name for f in dataclasses.fields(getattr(config, name))}
        ]
        if len(owners) != 1:
            problem = "ambiguous" if owners else "unknown"
            raise ValueError(
                f"{problem} config key '{key}' for {type(config).__name__}; valid: "
                f"{', '.join(_valid_keys(config))}"
            )
        nested.setdefault(owners[0], {})[key] = value
    for owner, fields in nested.items():
        base = direct.get(owner, getattr(config, owner))
        direct[owner] = dataclasses.replace(base, **fields)
    result = dataclasses.replace(config, **direct)
    follow = getattr(result, "follow_overrides", None)
    if callable(follow):
        result = follow(config, frozenset(overrides))
    return result


def make(name: str, config=None, **overrides):
    """Build env ``name`` from ``config`` (default: ``default_config(name)``) plus overrides."""
    entry = _entry(name)
    if config is None:
        config = _resolve(entry.default_config_fn)()
    if overrides:
        config = apply_overrides(config, overrides)
    return _resolve(entry.factory)(config)
