"""Per-episode path metrics (the paper's tables) and the outcome codes.

Definitions (time, path length, turns, average curvature, outcome) are in
``envs/robot.py``'s module docstring; ``envs.robot`` re-exports these names.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp

if TYPE_CHECKING:
    from envs.robot_config import RobotConfig

# Outcome codes of PathMetrics.outcome.
OUTCOME_RUNNING = 0
OUTCOME_SUCCESS = 1
OUTCOME_COLLISION = 2
OUTCOME_TIMEOUT = 3
OUTCOME_NAMES = ("running", "success", "collision", "timeout")


class PathMetrics(NamedTuple):
    """Per-episode path metrics; definitions in the module docstring.

    num_steps: ``[]`` i32; path_length: ``[]`` f32 metres; num_turns: ``[]`` i32;
    curvature_sum: ``[]`` f32 sum of ``|ω|/v``; outcome: ``[]`` i32 (``OUTCOME_*``).
    """

    num_steps: jax.Array
    path_length: jax.Array
    num_turns: jax.Array
    curvature_sum: jax.Array
    outcome: jax.Array

    @classmethod
    def zeros(cls) -> PathMetrics:
        i0, f0 = jnp.zeros((), jnp.int32), jnp.zeros((), jnp.float32)
        return cls(i0, f0, i0, f0, jnp.full((), OUTCOME_RUNNING, jnp.int32))


def update_path_metrics(
    metrics: PathMetrics,
    *,
    v: jax.Array,
    omega: jax.Array,
    omega_tm1: jax.Array,
    travelled: jax.Array,
    outcome: jax.Array,
) -> PathMetrics:
    """Add one step: ``v, omega, omega_tm1, travelled`` ``[]`` f32; ``outcome`` ``[]`` i32.

    A turn is counted when a run of ω ≠ 0 starts (ω_tm1 = 0 at an episode's start).
    """
    turning = omega != 0
    starts_turn = turning & (omega_tm1 == 0)
    curvature = jnp.where(v > 0, jnp.abs(omega) / jnp.where(v > 0, v, 1.0), 0.0)
    return PathMetrics(
        num_steps=metrics.num_steps + 1,
        path_length=metrics.path_length + travelled,
        num_turns=metrics.num_turns + starts_turn.astype(jnp.int32),
        curvature_sum=metrics.curvature_sum + curvature,
        outcome=outcome.astype(jnp.int32),
    )


def elapsed_time(config: RobotConfig, metrics: PathMetrics) -> jax.Array:
    """Episode time in seconds: steps × action duration. ``[...]`` f32."""
    return metrics.num_steps.astype(jnp.float32) * config.action_duration


def average_curvature(metrics: PathMetrics) -> jax.Array:
    """Mean ``|ω| / v`` over the steps (rad/m), 0 for an empty episode. ``[...]`` f32."""
    steps = metrics.num_steps.astype(jnp.float32)
    return jnp.where(steps > 0, metrics.curvature_sum / jnp.maximum(steps, 1.0), 0.0)
