"""Greedy evaluation: one episode in each of a separate batch of environments.

`make_evaluate(env, policy_fn, num_episodes, max_steps)` returns a pure
`evaluate(params, key) -> EvalResult` that resets `num_episodes` fresh envs, runs the
greedy policy until every one of them has finished its first episode (at most
`max_steps` steps; the env's own time-out ends an episode earlier) and reports, per
episode, the return, the outcome and the path metrics the env accumulated
(`info["path"]`, a `PathMetrics`; defined in docs/metrics.md), plus the trajectory
of robot poses for figures.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from nddqn_jax.episodes import outcome_code


class EvalResult(NamedTuple):
    """Per-episode results, [N] each, and poses [T + 1, N, 3] (NaN after the end)."""

    episode_return: jax.Array  # [N] f32
    length: jax.Array  # [N] i32 steps
    outcome: jax.Array  # [N] i8: 0 success, 1 collision, 2 time-out, 3 unfinished
    path: Any  # PathMetrics with [N] leaves, as the env reported at the episode end
    poses: (
        jax.Array
    )  # [T + 1, N, 3] f32 start pose, then the pose after each step; NaN after the end


def make_evaluate(
    env,
    policy_fn: Callable[[Any, jax.Array], jax.Array],
    num_episodes: int,
    max_steps: int,
) -> Callable[[Any, jax.Array], EvalResult]:
    """Bind the evaluation of `policy_fn(params, obs [N, O]) -> [N] i32` on `env`."""
    if num_episodes < 1:
        raise ValueError(f"num_episodes must be >= 1, got {num_episodes}")
    if max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps}")
    env_reset = jax.vmap(env.reset)
    env_step = jax.vmap(env.step)

    def pose_of(state) -> jax.Array:
        return state.info["robot"].pose.astype(jnp.float32)

    def pose_after_step(state) -> jax.Array:
        # `last_pose` is the pose the step ended in, before any auto-reset moved the
        # robot back to the start; envs without it lose only the final pose.
        pose = state.info.get("last_pose", state.info["robot"].pose)
        return pose.astype(jnp.float32)

    def evaluate(params, key: jax.Array) -> EvalResult:
        state = env_reset(jax.random.split(key, num_episodes))
        path0 = jax.tree_util.tree_map(jnp.zeros_like, state.info["path"])
        zeros = jnp.zeros((num_episodes,), jnp.float32)
        carry0 = (
            state,
            jnp.zeros((num_episodes,), bool),  # finished
            zeros,  # return
            jnp.zeros((num_episodes,), jnp.int32),  # length
            jnp.full((num_episodes,), 3, jnp.int8),  # outcome
            path0,
        )

        def body(carry, _):
            state, finished, ret, length, outcome, path = carry
            state = env_step(state, policy_fn(params, state.obs))
            running = ~finished
            ret = ret + jnp.where(running, state.reward, 0.0)
            length = length + running.astype(jnp.int32)
            ends = running & (state.done > 0)
            outcome = jnp.where(ends, outcome_code(state.metrics), outcome)
            path = jax.tree_util.tree_map(
                lambda new, old: jnp.where(ends, new, old), state.info["path"], path
            )
            recorded = jnp.where(running[:, None], pose_after_step(state), jnp.nan)
            return (state, finished | ends, ret, length, outcome, path), recorded

        first = pose_of(state)[None]
        (state, finished, ret, length, outcome, path), poses = jax.lax.scan(
            body, carry0, None, length=max_steps
        )
        return EvalResult(ret, length, outcome, path, jnp.concatenate([first, poses], axis=0))

    return evaluate
