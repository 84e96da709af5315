"""Validation helpers shared by the env configs (``RobotConfig``, ``RewardConfig``, ...).

Each raises ``ValueError`` with a one-line message; they know nothing about robots or
rewards, so every config module can import them without an import circle.
"""

from __future__ import annotations

import dataclasses
import math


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
    configs use: ``float``, ``int``, ``bool`` and ``tuple[float, ...]``.
    """
    for field in dataclasses.fields(config):
        value = getattr(config, field.name)
        kind = str(field.type)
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
