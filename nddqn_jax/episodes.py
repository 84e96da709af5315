"""What an env step says about its episode: outcome codes and end-of-episode records.

Shared by every agent (`agents/dqn.py`, `agents/ppo.py`) and by `evaluate.py`, so the
mapping from the envs' per-step metrics to an outcome exists once.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from envs.outcomes import NAMES as OUTCOMES  # noqa: F401  (index = code; re-exported)
from envs.outcomes import Outcome


def task_reward(reward: jax.Array, metrics: dict[str, jax.Array]) -> jax.Array:
    """The step's reward without its potential-based shaping term (`reward_shaping`):
    what the logged and evaluated episode returns sum (docs/metrics.md).

    The learner trains on the full reward. The shaping's discounted sum over an episode
    is fixed by its start and end states, but its undiscounted sum grows with the time
    spent far from the target, so a return that kept it would rank a circling episode
    above one that reaches the target. Envs without the term: the reward itself.
    """
    shaping = metrics.get("reward_shaping")
    reward = reward.astype(jnp.float32)
    return reward if shaping is None else reward - shaping.astype(jnp.float32)


def outcome_code(metrics: dict[str, jax.Array]) -> jax.Array:
    """[...] i8 outcome of each step from the env's `success`, `collision`, `timeout`
    metrics ([...] f32 0/1; success wins over collision, collision over time-out)."""
    return jnp.where(
        metrics["success"] > 0,
        Outcome.SUCCESS,
        jnp.where(
            metrics["collision"] > 0,
            Outcome.COLLISION,
            jnp.where(metrics["timeout"] > 0, Outcome.TIMEOUT, Outcome.UNFINISHED),
        ),
    ).astype(jnp.int8)


class EpisodeRecords(NamedTuple):
    """End-of-episode records of one chunk, [C, E]; rows where `done` is False are padding."""

    done: jax.Array  # [C, E] bool
    episode_return: jax.Array  # [C, E] f32, of `task_reward` (shaping excluded)
    length: jax.Array  # [C, E] i32
    outcome: jax.Array  # [C, E] i8, an `envs.outcomes.Outcome` code


def episode_totals(records: EpisodeRecords) -> dict[str, jax.Array]:
    """Sums over the finished episodes of a chunk's records, as `ChunkMetrics` fields:
    episodes, return_sum, length_sum, successes, collisions, timeouts ([] each)."""
    done = records.done

    def count(x):
        return jnp.sum(x).astype(jnp.int32)

    return {
        "episodes": count(done),
        "return_sum": jnp.sum(jnp.where(done, records.episode_return, 0.0)),
        "length_sum": count(jnp.where(done, records.length, 0)),
        "successes": count(done & (records.outcome == Outcome.SUCCESS)),
        "collisions": count(done & (records.outcome == Outcome.COLLISION)),
        "timeouts": count(done & (records.outcome == Outcome.TIMEOUT)),
    }
