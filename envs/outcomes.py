"""How an episode ends: the one outcome enum of the project.

Every env reports per step the 0/1 metrics ``success``, ``collision`` and ``timeout``;
an episode's outcome is the first of them that is set, in that order (a target reached
before the first colliding sub-step is a success). The codes are what the agents'
episode records, ``episodes.csv`` (by name), ``eval_paths.npz`` and the robot's
``PathMetrics.outcome`` store, and what every reader decodes; no module writes the
numbers as literals.

This module imports nothing (no JAX), so any reader can use it.
"""

from __future__ import annotations

import enum


class Outcome(enum.IntEnum):
    SUCCESS = 0  # the task was completed (the last target reached)
    COLLISION = 1  # the robot hit an obstacle (the episode ends, no bootstrap)
    TIMEOUT = 2  # the step limit ended the episode (truncation: the learner bootstraps)
    UNFINISHED = 3  # not ended (yet): an evaluation cut at its step limit, or running


# Index = code: ("success", "collision", "timeout", "unfinished").
NAMES: tuple[str, ...] = tuple(outcome.name.lower() for outcome in Outcome)


def name(code: int) -> str:
    """The name of an outcome code; ValueError for a code that is none."""
    try:
        return NAMES[Outcome(int(code))]
    except ValueError:
        raise ValueError(
            f"unknown outcome code {code!r}; codes are {dict(enumerate(NAMES))}"
        ) from None
