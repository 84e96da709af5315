"""The config checks of the project, in one place: the env configs (``RobotConfig``,
``RewardConfig``, ``SceneConfig``, ...) and the agents' (``DQNConfig``, ``PPOConfig``).

Each raises ``ValueError`` with a one-line message naming the field, the allowed range
and the value, before any comparison could raise a TypeError. They know nothing about
robots, rewards or agents, so every config module (``envs`` and ``nddqn_jax``, which
may import ``envs`` but not the other way) imports them without an import circle.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any


def check(ok: bool, message: str) -> None:
    """ValueError(message) unless ``ok``."""
    if not ok:
        raise ValueError(message)


def is_number(value) -> bool:
    """A finite int or float (not a bool)."""
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def check_field_types(config) -> None:
    """ValueError unless every field of a config dataclass has its annotated kind.

    Runs before the range checks so that a wrong type (None, a string, NaN) gets a
    one-line message instead of a TypeError from a comparison. Handles the kinds our
    configs use: ``float``, ``int``, ``bool`` and ``tuple[float, ...]``, each also as
    ``... | None`` (None then passes).
    """
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        kind = str(field.type)
        if kind.endswith(" | None"):
            if value is None:
                continue
            kind = kind.removesuffix(" | None")
        if kind == "float":
            check(is_number(value), f"{field.name} must be a finite number, got {value!r}")
        elif kind == "int":
            check(
                isinstance(value, int) and not isinstance(value, bool),
                f"{field.name} must be an int, got {value!r}",
            )
        elif kind == "bool":
            check(isinstance(value, bool), f"{field.name} must be a bool, got {value!r}")
        elif kind.startswith("tuple[float"):
            check(
                isinstance(value, tuple | list) and all(is_number(v) for v in value),
                f"{field.name} must be a sequence of finite numbers, got {value!r}",
            )


def int_at_least(config: Any, name: str, minimum: int = 1) -> None:
    value = getattr(config, name)
    check(
        isinstance(value, int) and not isinstance(value, bool) and value >= minimum,
        f"{name} must be an int >= {minimum}, got {value!r}",
    )


def positive(config: Any, name: str, allow_none: bool = False) -> None:
    value = getattr(config, name)
    if allow_none and value is None:
        return
    none = "None or " if allow_none else ""
    check(is_number(value) and value > 0, f"{name} must be {none}finite and > 0, got {value!r}")


def non_negative(config: Any, name: str) -> None:
    value = getattr(config, name)
    check(is_number(value) and value >= 0, f"{name} must be finite and >= 0, got {value!r}")


def unit_interval(config: Any, name: str, low_open: bool = False) -> None:
    """`[0, 1]`, or `(0, 1]` with `low_open`."""
    value = getattr(config, name)
    inside = is_number(value) and (0 < value <= 1 if low_open else 0 <= value <= 1)
    check(inside, f"{name} must be in {'(0, 1]' if low_open else '[0, 1]'}, got {value!r}")


def boolean(config: Any, name: str) -> None:
    value = getattr(config, name)
    check(isinstance(value, bool), f"{name} must be a bool, got {value!r}")


def one_of(config: Any, name: str, choices: Sequence[str]) -> None:
    value = getattr(config, name)
    check(
        value in choices,
        f"{name} must be {' or '.join(repr(c) for c in choices)}, got {value!r}",
    )


def hidden_sizes_tuple(config: Any, name: str = "hidden_sizes") -> None:
    """Store a sequence field as a tuple (configs stay hashable and JSON-friendly)."""
    value = getattr(config, name)
    check(isinstance(value, tuple | list), f"{name} must be a sequence of ints, got {value!r}")
    object.__setattr__(config, name, tuple(value))


def check_action_speeds(config: Any) -> None:
    """``RobotConfig.speeds``: None, or one speed per entry of ``omegas``, each >= 0 and
    one > 0 at least."""
    speeds, num_actions = config.speeds, len(config.omegas)
    if speeds is None:
        return
    check(
        len(speeds) == num_actions,
        f"speeds must give one speed per entry of omegas ({num_actions}), got {len(speeds)}: "
        f"{speeds!r}",
    )
    check(all(v >= 0 for v in speeds), f"speeds must all be >= 0, got {speeds!r}")
    check(any(v > 0 for v in speeds), f"speeds must have at least one > 0, got {speeds!r}")


def episode_time_steps(max_episode_time: float, action_duration: float) -> int:
    """The step count of a time-out of ``max_episode_time`` seconds: the nearest integer
    to ``max_episode_time / action_duration`` (Python's ``round``)."""
    return round(max_episode_time / action_duration)


def check_episode_time(config: Any, default_steps: int) -> None:
    """``RobotConfig.max_episode_time``: None, or seconds > 0 giving at least one step;
    ``max_episode_steps`` must then be left at ``default_steps`` or agree with it."""
    max_episode_time, action_duration = config.max_episode_time, config.action_duration
    max_episode_steps = config.max_episode_steps
    if max_episode_time is None:
        return
    check(max_episode_time > 0, f"max_episode_time must be None or > 0, got {max_episode_time!r}")
    steps = episode_time_steps(max_episode_time, action_duration)
    check(
        steps >= 1,
        f"max_episode_time {max_episode_time} s is under one action of {action_duration} s",
    )
    check(
        max_episode_steps in (default_steps, steps),
        f"max_episode_steps {max_episode_steps} disagrees with max_episode_time "
        f"{max_episode_time} s / action_duration {action_duration} s = {steps} steps; "
        f"leave max_episode_steps at {default_steps} or set it to {steps}",
    )
