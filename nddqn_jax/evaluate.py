"""Greedy evaluation: one episode in each of a separate batch of environments.

`make_evaluate(env, policy_fn, num_episodes, max_steps)` returns a pure
`evaluate(params, key) -> EvalResult` that resets `num_episodes` fresh envs, runs the
greedy policy until every one of them has finished its first episode (at most
`max_steps` steps; the env's own time-out ends an episode earlier; the loop stops as
soon as the last one ends) and reports, per
episode, the return, the outcome and the path metrics the env accumulated
(`info["path"]`, a `PathMetrics`; defined in docs/metrics.md), plus the trajectory
of robot poses for figures.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from envs.outcomes import Outcome
from nddqn_jax.episodes import outcome_code, task_reward


class EvalResult(NamedTuple):
    """Per-episode results, [N] each, and poses [T + 1, N, 3] (NaN after the end)."""

    episode_return: jax.Array  # [N] f32 task return (`episodes.task_reward`: no shaping)
    length: jax.Array  # [N] i32 steps
    outcome: jax.Array  # [N] i8 `envs.outcomes.Outcome` (UNFINISHED: cut at max_steps)
    path: Any  # PathMetrics with [N] leaves, as the env reported at the episode end
    poses: (
        jax.Array
    )  # [T + 1, N, 3] f32 start pose, then the pose after each step; NaN after the end
    # [N] i32 targets reached in the episode (a tour's legs; one for a single target).
    legs_reached: Any = None
    # [T + 1, N, M, 2] f32 centres of the env's M moving obstacles (E2), as the poses
    # (NaN after the end; the final step shows the movers where they were one step
    # before, since the auto-reset has already moved them); None for envs without.
    movers: Any = None
    # [N] f32 shortest path length of each episode's own start and target (metres), for
    # envs that draw them (the grid maps' random-pairs task: ``info["shortest"]``);
    # None for envs with one start and target (their ``shortest_length``).
    shortest: Any = None
    # [N, 2] f32 first target of each episode (the grid's random pairs, a scene's task).
    target: Any = None
    # [N] i32 layout index of each episode in the env's pool (``info["layout"]`` of the
    # generated scenes, ``scene-random``; ``info["map"]`` of a grid pool, ``num_maps > 1``);
    # None for envs without a pool.
    layout: Any = None
    # [N] i32 steps of each episode on which `override_fn` said the acting policy
    # overrode its network (a safety layer, `nddqn_jax.shield`); None without one.
    overrides: Any = None


class MemoryPolicy(NamedTuple):
    """A policy that keeps a memory between steps (a tracking safety layer,
    `nddqn_jax.shield.make_tracking_policy`), for `make_evaluate` in place of a plain
    `policy_fn`: ``init(num_episodes) -> memory`` and
    ``act(params, obs [N, O], memory) -> (action [N] i32, overridden [N] bool, memory)``."""

    init: Callable[[int], Any]
    act: Callable[[Any, jax.Array, Any], tuple[jax.Array, jax.Array, Any]]


def noisy_observation(
    obs: jax.Array,
    key: jax.Array,
    noise_std,
    num_ranges: int,
    max_range: float,
    num_rates: int = 0,
) -> jax.Array:
    """`obs [..., O]` with Gaussian noise of std `noise_std` metres on its first
    `num_ranges` entries (ranges / `max_range`, every range frame:
    `RobotConfig.num_ranges`), clipped to [0, 1]: the observation the env itself gives
    with `RobotConfig.range_noise_std = noise_std` (same draw from `key`; with several
    range frames each step draws fresh noise for the past frames too, where the env
    keeps the noise a frame was observed with); unchanged when `noise_std` is 0.
    With `num_rates` (= S) range rates after the ranges, the previous scan (frame 0
    minus the rate) gets a fresh draw too and the rates are recomputed from the two
    noisy scans, as the env computes them."""
    scale = jnp.asarray(noise_std, obs.dtype) / max_range
    clean = obs[..., :num_ranges]
    noise = jax.random.normal(key, clean.shape, obs.dtype)
    ranges = jnp.clip(clean + noise * scale, 0.0, 1.0)
    noisy = obs.at[..., :num_ranges].set(ranges)
    if num_rates:
        previous = obs[..., :num_rates] - obs[..., num_ranges : num_ranges + num_rates]
        fresh = jax.random.normal(jax.random.fold_in(key, 1), previous.shape, obs.dtype)
        previous = jnp.clip(previous + fresh * scale, 0.0, 1.0)
        rates = ranges[..., :num_rates] - previous
        noisy = noisy.at[..., num_ranges : num_ranges + num_rates].set(rates)
    return jnp.where(noise_std > 0, noisy, obs)


def make_evaluate(
    env,
    policy_fn: Callable[[Any, jax.Array], jax.Array],
    num_episodes: int,
    max_steps: int,
    *,
    reset_fn: Callable[[jax.Array], Any] | None = None,
    alt_reset_fn: Callable[[jax.Array], Any] | None = None,
    sees_state: bool = False,
    stop_early: bool = True,
    override_fn: Callable[[Any, jax.Array], jax.Array] | None = None,
) -> Callable[..., EvalResult]:
    """Bind the evaluation of `policy_fn(params, obs [N, O]) -> [N] i32` on `env`.

    Returns `evaluate(params, key, range_noise_std=0.0, alt_reset=False)`.
    `range_noise_std` ([] f32, metres; a traced value, so every level shares one
    compilation) adds Gaussian
    noise to the range part of every observation the policy sees, clipped to [0, max
    range], as the env's own `RobotConfig.range_noise_std` does (the env's dynamics,
    safety and reward still see the true ranges); it needs an env with `config.robot`.
    `reset_fn(key) -> State` replaces `env.reset` for the first episode (e.g. a start
    pose with jitter). `alt_reset_fn(key) -> State`: a second start for the same
    evaluation, taken when `alt_reset` ([] bool, traced: one compilation serves both
    starts) is true; the episodes are then those of `reset_fn=alt_reset_fn`, and with
    `alt_reset` false those without it. `sees_state=True` passes the policy the
    batched env state instead of the observation (a privileged planner,
    `envs.lookahead`).
    `stop_early=False` steps all `max_steps` even after the last episode has ended (the
    same results, slower: the baseline of `python -m experiments.bench eval`).
    `override_fn(params, obs [N, O]) -> [N] bool`: whether the acting policy overrode
    its network at that observation (a safety layer); counted per episode into
    `EvalResult.overrides`. A `MemoryPolicy` as `policy_fn` carries its memory through
    the episode and reports its own overrides (`override_fn` must then be None).
    """
    if num_episodes < 1:
        raise ValueError(f"num_episodes must be >= 1, got {num_episodes}")
    if max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps}")
    with_memory = isinstance(policy_fn, MemoryPolicy)
    if with_memory and override_fn is not None:
        raise ValueError("a MemoryPolicy reports its own overrides: override_fn must be None")
    if with_memory and sees_state:
        raise ValueError("a MemoryPolicy acts on observations: sees_state must be False")
    counts_overrides = with_memory or override_fn is not None
    env_reset = jax.vmap(env.reset if reset_fn is None else reset_fn)
    alt_env_reset = None if alt_reset_fn is None else jax.vmap(alt_reset_fn)
    env_step = jax.vmap(env.step)
    robot = getattr(getattr(env, "config", None), "robot", None)

    def observe(obs: jax.Array, key: jax.Array, noise_std) -> jax.Array:
        if robot is None:  # an env without the robot's sensors: nothing to perturb
            return obs
        return noisy_observation(
            obs, key, noise_std, robot.num_ranges, robot.max_range, robot.num_rates
        )

    def movers_of(state) -> jax.Array | None:
        movers = state.info.get("movers")
        if movers is None or movers.pos.shape[-2] == 0:
            return None
        return movers.pos.astype(jnp.float32)

    def legs_of(state) -> jax.Array:
        legs = state.info.get("legs")
        if legs is None:  # one target: reached iff the episode succeeded
            return (state.metrics["success"] > 0).astype(jnp.int32)
        return jnp.sum(legs.reached, axis=-1).astype(jnp.int32)

    def pose_of(state) -> jax.Array:
        return state.info["robot"].pose.astype(jnp.float32)

    def pose_after_step(state) -> jax.Array:
        # `last_pose` is the pose the step ended in, before any auto-reset moved the
        # robot back to the start; envs without it lose only the final pose.
        pose = state.info.get("last_pose", state.info["robot"].pose)
        return pose.astype(jnp.float32)

    def evaluate(params, key: jax.Array, range_noise_std=0.0, alt_reset=False) -> EvalResult:
        noise_key = jax.random.fold_in(key, 1)  # the reset keys stay those of `key`
        reset_keys = jax.random.split(key, num_episodes)
        if alt_env_reset is None:
            state = env_reset(reset_keys)
        else:
            state = jax.lax.cond(alt_reset, alt_env_reset, env_reset, reset_keys)
        path0 = jax.tree_util.tree_map(jnp.zeros_like, state.info["path"])
        zeros = jnp.zeros((num_episodes,), jnp.float32)
        carry0 = (
            state,
            jnp.zeros((num_episodes,), bool),  # finished
            zeros,  # return
            jnp.zeros((num_episodes,), jnp.int32),  # length
            jnp.full((num_episodes,), Outcome.UNFINISHED, jnp.int8),  # outcome
            path0,
            jnp.zeros((num_episodes,), jnp.int32),  # legs reached
            jnp.zeros((num_episodes,), jnp.int32),  # steps overridden
            policy_fn.init(num_episodes) if with_memory else (),  # the policy's memory
        )
        movers0 = movers_of(state)
        shortest = state.info.get("shortest")
        target = state.info.get("target")
        layout = state.info.get("layout")
        if layout is None and getattr(env, "num_maps", 1) > 1:  # a grid map pool
            layout = state.info["map"]
        if target is None and "task" in state.info:
            target = state.info["task"].target

        def step(carry, step_key):
            state, finished, ret, length, outcome, path, legs, overrides, memory = carry
            movers_tm1 = movers_of(state)
            seen = state if sees_state else observe(state.obs, step_key, range_noise_std)
            if with_memory:
                action, overridden, memory = policy_fn.act(params, seen, memory)
            else:
                action = policy_fn(params, seen)
                overridden = None if override_fn is None else override_fn(params, seen)
            state = env_step(state, action)
            running = ~finished
            if overridden is not None:
                overrides = overrides + (overridden & running).astype(jnp.int32)
            ret = ret + jnp.where(running, task_reward(state.reward, state.metrics), 0.0)
            length = length + running.astype(jnp.int32)
            ends = running & (state.done > 0)
            outcome = jnp.where(ends, outcome_code(state.metrics), outcome)
            legs = jnp.where(ends, legs_of(state), legs)
            path = jax.tree_util.tree_map(
                lambda new, old: jnp.where(ends, new, old), state.info["path"], path
            )
            pose = jnp.where(running[:, None], pose_after_step(state), jnp.nan)
            movers = None
            if movers0 is not None:
                movers = jnp.where(ends[:, None, None], movers_tm1, movers_of(state))
                movers = jnp.where(running[:, None, None], movers, jnp.nan)
            carry = (state, finished | ends, ret, length, outcome, path, legs, overrides, memory)
            return carry, pose, movers

        # The loop ends once every episode has finished (or after max_steps): the steps
        # after that would change nothing that is reported, only cost time. Step t uses
        # the t-th of max_steps keys drawn up front, and the pose (and movers) after it
        # go into row t + 1 of buffers that start as NaN.
        step_keys = jax.random.split(noise_key, max_steps)
        poses0 = jnp.full((max_steps + 1, num_episodes, 3), jnp.nan, jnp.float32)
        poses0 = poses0.at[0].set(pose_of(state))
        movers_buf0 = None
        if movers0 is not None:
            movers_buf0 = jnp.full((max_steps + 1, *movers0.shape), jnp.nan, jnp.float32)
            movers_buf0 = movers_buf0.at[0].set(movers0)

        def unfinished(loop):
            t, carry, _, _ = loop
            more = t < max_steps
            return more & ~jnp.all(carry[1]) if stop_early else more

        def body(loop):
            t, carry, poses, movers_buf = loop
            carry, pose, movers = step(carry, step_keys[t])
            poses = jax.lax.dynamic_update_index_in_dim(poses, pose, t + 1, 0)
            if movers_buf is not None:
                movers_buf = jax.lax.dynamic_update_index_in_dim(movers_buf, movers, t + 1, 0)
            return t + 1, carry, poses, movers_buf

        loop0 = (jnp.zeros((), jnp.int32), carry0, poses0, movers_buf0)
        _, carry, poses, movers = jax.lax.while_loop(unfinished, body, loop0)
        _, _, ret, length, outcome, path, legs, overrides, _ = carry
        return EvalResult(
            ret,
            length,
            outcome,
            path,
            poses,
            legs,
            movers,
            shortest,
            target,
            layout,
            overrides if counts_overrides else None,
        )

    return evaluate
