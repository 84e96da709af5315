"""N-step returns: sequence targets and the lock-step n-step accumulator for E envs.

Two views of the same quantity (paper eq. 15-16, Sutton & Barto §7.1):

* `n_step_targets` works on a whole sequence (an offline trajectory), with exactly
  the semantics of `rlax.n_step_bootstrapped_returns(..., lambda_t=1)`.
* `nstep_init` / `nstep_push` turn a stream of single environment steps from E
  environments stepping in lock-step into n-step transitions for the replay buffer,
  one per environment per step, delayed by n - 1 steps.

Termination and truncation stay distinct (docs/env-contract.md): a termination cuts the sum and
zeroes the bootstrap; a truncation (time-out) cuts the sum and bootstraps from the
*true* last observation of the episode, never from the first observation of the next
episode that an auto-reset put in its place.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


def n_step_targets(r_t: jax.Array, discount_t: jax.Array, v_t: jax.Array, n: int) -> jax.Array:
    """Strided n-step bootstrapped returns over one sequence.

    For each t, with m = min(n, T - t) steps left in the sequence:
        G_t = r_t + d_t r_{t+1} + ... + (d_t ... d_{t+m-2}) r_{t+m-1}
              + (d_t ... d_{t+m-1}) v_{t+m-1}
    where index t of `r_t`, `discount_t`, `v_t` refers to the transition into time
    t + 1 (rlax's convention). A zero discount inside the window stops both the
    later rewards and the bootstrap. Near the end of the sequence the window shrinks
    and bootstraps from the last value, as rlax does.

    Args:
      r_t: [T] f32 rewards at times 1..T.
      discount_t: [T] f32 discounts at times 1..T (gamma, or 0 at a termination).
      v_t: [T] f32 values to bootstrap from at times 1..T.
      n: static number of steps, >= 1.

    Returns:
      [T] f32 targets for times 0..T-1.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    if r_t.ndim != 1 or r_t.shape != discount_t.shape or r_t.shape != v_t.shape:
        raise ValueError(
            "r_t, discount_t and v_t must be equal-shape [T] vectors, got "
            f"{r_t.shape}, {discount_t.shape}, {v_t.shape}"
        )
    seq_len = r_t.shape[0]
    t = jnp.arange(seq_len)
    last = jnp.minimum(t + n - 1, seq_len - 1)
    target = v_t[last]
    # Fold the window from its far end back to t; offsets past the sequence end are
    # skipped, which is the same as padding with zero reward and unit discount.
    for k in reversed(range(n)):
        idx = t + k
        inside = idx < seq_len
        safe = jnp.minimum(idx, seq_len - 1)
        target = jnp.where(inside, r_t[safe] + discount_t[safe] * target, target)
    return target


class Transition(NamedTuple):
    """An n-step transition as the replay buffer stores it (leading axes free).

    `discount` already contains gamma^k and the termination mask, so the learner's
    target is `reward + discount * Q(next_obs, ·)`.
    """

    obs: jax.Array  # [..., O] f32, observation at t
    action: jax.Array  # [...] i32, action at t
    reward: jax.Array  # [...] f32, sum_{i<k} gamma^i r_{t+i}
    discount: jax.Array  # [...] f32, gamma^k, or 0 if the episode terminated inside
    next_obs: jax.Array  # [..., O] f32, true observation at t + k


class NStepState(NamedTuple):
    """The last n steps of E lock-step environments, oldest first (index 0)."""

    obs: jax.Array  # [n, E, O] f32
    action: jax.Array  # [n, E] i32
    reward: jax.Array  # [n, E] f32
    terminated: jax.Array  # [n, E] bool
    ended: jax.Array  # [n, E] bool, terminated or truncated
    next_obs: jax.Array  # [n, E, O] f32, the true next observation of each step
    num_pushed: jax.Array  # [] i32, steps pushed so far, saturating at n


def nstep_init(n: int, num_envs: int, obs_size: int) -> NStepState:
    """An empty accumulator for `num_envs` environments with [obs_size] observations."""
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    if num_envs < 1:
        raise ValueError(f"num_envs must be >= 1, got {num_envs}")
    if obs_size < 1:
        raise ValueError(f"obs_size must be >= 1, got {obs_size}")
    obs = jnp.zeros((n, num_envs, obs_size), jnp.float32)
    flags = jnp.zeros((n, num_envs), bool)
    return NStepState(
        obs=obs,
        action=jnp.zeros((n, num_envs), jnp.int32),
        reward=jnp.zeros((n, num_envs), jnp.float32),
        terminated=flags,
        ended=flags,
        next_obs=obs,
        num_pushed=jnp.zeros((), jnp.int32),
    )


def nstep_push(
    state: NStepState,
    obs_t: jax.Array,
    action_t: jax.Array,
    reward_t: jax.Array,
    terminated_t: jax.Array,
    truncated_t: jax.Array,
    next_obs_t: jax.Array,
    gamma: float | jax.Array,
) -> tuple[NStepState, Transition, jax.Array]:
    """Push one step of every env; emit the n-step transition that starts n - 1 steps ago.

    Args:
      state: the accumulator.
      obs_t: [E, O] f32 observation the action was taken in.
      action_t: [E] i32.
      reward_t: [E] f32 reward of the step.
      terminated_t: [E] bool, the step ended the episode in a terminal state.
      truncated_t: [E] bool, the step ended the episode by a time-out (ignored where
        `terminated_t` is also set).
      next_obs_t: [E, O] f32 the *true* observation after the step (before any
        auto-reset replaced it).
      gamma: discount per step.

    Returns:
      (state, transition [E], valid [E] bool). `valid` is False only for the first
      n - 1 pushes, while the window is still filling; afterwards every env step is
      emitted exactly once, starting at the oldest step in the window. Its sum runs
      over at most n steps and stops after the first step that ended the episode.
    """
    n, num_envs = state.action.shape
    if obs_t.shape != state.obs.shape[1:] or next_obs_t.shape != obs_t.shape:
        raise ValueError(
            f"obs_t and next_obs_t must be {state.obs.shape[1:]}, got "
            f"{obs_t.shape} and {next_obs_t.shape}"
        )
    for name, x in (("action_t", action_t), ("reward_t", reward_t)):
        if x.shape != (num_envs,):
            raise ValueError(f"{name} must be [{num_envs}], got {x.shape}")

    def shift_in(history, new):
        return jnp.concatenate([history[1:], new[None].astype(history.dtype)], axis=0)

    terminated_t = jnp.asarray(terminated_t, bool)
    ended_t = terminated_t | jnp.asarray(truncated_t, bool)
    state = NStepState(
        obs=shift_in(state.obs, obs_t),
        action=shift_in(state.action, action_t),
        reward=shift_in(state.reward, reward_t),
        terminated=shift_in(state.terminated, terminated_t),
        ended=shift_in(state.ended, ended_t),
        next_obs=shift_in(state.next_obs, next_obs_t),
        num_pushed=jnp.minimum(state.num_pushed + 1, n),
    )

    # Step k of the window counts while no earlier step of it ended the episode.
    ended_int = state.ended.astype(jnp.int32)
    ended_before = jnp.cumsum(ended_int, axis=0) - ended_int
    included = ended_before == 0  # [n, E]
    gamma = jnp.asarray(gamma, jnp.float32)
    powers = gamma ** jnp.arange(n, dtype=jnp.float32)  # [n]
    reward = jnp.sum(jnp.where(included, powers[:, None] * state.reward, 0.0), axis=0)
    num_steps = jnp.sum(included, axis=0)  # [E], k in 1..n
    last = num_steps - 1
    env = jnp.arange(num_envs)
    discount = jnp.where(state.terminated[last, env], 0.0, gamma ** num_steps.astype(jnp.float32))
    transition = Transition(
        obs=state.obs[0],
        action=state.action[0],
        reward=reward,
        discount=discount,
        next_obs=state.next_obs[last, env],
    )
    valid = jnp.broadcast_to(state.num_pushed >= n, (num_envs,))
    return state, transition, valid
