"""PPO's arithmetic as pure functions: GAE(lambda) advantages, the clipped losses, entropy.

What `nddqn_jax.agents.ppo.make_train` computes per rollout and per minibatch, free of
any set-up, so each piece can be tested against its paper formula on its own:
`gae_advantages` and `rollout_advantages` (with the bootstrap per step at episode
ends and time-outs), `clipped_surrogate_loss`, `value_loss`, `categorical_entropy`,
`action_log_prob` and `normalize`. `Rollout` is the collected data the advantages
are computed over.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class Rollout(NamedTuple):
    """One rollout of T steps from E envs, [T, E, ...] leaves."""

    obs: jax.Array  # [T, E, O] f32, the observation acted on
    action: jax.Array  # [T, E] i32
    log_prob: jax.Array  # [T, E] f32, log pi_old(action | obs)
    value: jax.Array  # [T, E] f32, V_old(obs)
    reward: jax.Array  # [T, E] f32, unscaled
    terminated: jax.Array  # [T, E] bool, episode ended without bootstrap
    done: jax.Array  # [T, E] bool, episode ended (terminated or timed out)
    last_obs: jax.Array  # [T, E, O] f32, info["last_obs"]: the true next observation


def gae_advantages(
    reward_t: jax.Array,
    value_t: jax.Array,
    bootstrap_t: jax.Array,
    terminated_t: jax.Array,
    done_t: jax.Array,
    gamma: float,
    gae_lambda: float,
) -> jax.Array:
    """GAE(lambda) advantages over a rollout that may cross episode boundaries.

    With `delta_t = r_t + gamma (1 - terminated_t) b_t - V(s_t)` (GAE paper eq. 10),
    `A_t = delta_t + gamma lambda (1 - done_t) A_{t+1}` and `A_T = 0` past the end of
    the rollout (eq. 16 truncated at episode ends). `b_t` is the value of the state
    reached by step t: the next observation's value inside an episode, the value of
    the true last observation at a time-out, anything (ignored) at a termination.
    At the rollout's last step `b_t` carries the whole tail's value, which is why no
    separate "last value" argument is needed.

    Args:
      reward_t: [T, ...] f32 rewards of the steps.
      value_t: [T, ...] f32 V(s_t) of the observations acted on.
      bootstrap_t: [T, ...] f32 value of the state each step reached (see above).
      terminated_t: [T, ...] bool, the step ended its episode with no future.
      done_t: [T, ...] bool, the step ended its episode (terminated or timed out);
        must include `terminated_t`.
      gamma, gae_lambda: Python floats.

    Returns:
      [T, ...] f32 advantages; `advantages + value_t` are the lambda-returns.
    """
    shapes = {x.shape for x in (reward_t, value_t, bootstrap_t, terminated_t, done_t)}
    if len(shapes) != 1 or reward_t.ndim < 1:
        raise ValueError(
            "reward_t, value_t, bootstrap_t, terminated_t and done_t must share one "
            f"[T, ...] shape, got {[x.shape for x in (reward_t, value_t, bootstrap_t)]}, "
            f"{terminated_t.shape}, {done_t.shape}"
        )
    live = 1.0 - terminated_t.astype(jnp.float32)
    delta = reward_t + gamma * live * bootstrap_t - value_t
    carry_on = gamma * gae_lambda * (1.0 - done_t.astype(jnp.float32))

    def backward(next_advantage, step):
        delta_t, carry_t = step
        advantage = delta_t + carry_t * next_advantage
        return advantage, advantage

    _, advantages = jax.lax.scan(
        backward, jnp.zeros_like(delta[0]), (delta, carry_on), reverse=True
    )
    return advantages


def rollout_advantages(
    rollout: Rollout,
    last_obs_value: jax.Array,
    final_value: jax.Array,
    gamma: float,
    gae_lambda: float,
    reward_scale: float = 1.0,
) -> tuple[jax.Array, jax.Array]:
    """Advantages and value targets of one rollout, with the right bootstrap per step.

    Inside an episode a step bootstraps from the value of the next row's observation
    (after the last row: `final_value`, the observation the next rollout starts
    from). At an episode end the next row belongs to a new episode (the env's
    auto-reset), so the step bootstraps from `last_obs_value`, the value of the true
    last observation; `gae_advantages` uses it at a time-out and drops it at a
    termination.

    Args:
      rollout: [T, E] leaves; uses `reward`, `value`, `terminated`, `done`.
      last_obs_value: [T, E] f32 V(rollout.last_obs).
      final_value: [E] f32 V of the observation after the rollout's last step.
      gamma, gae_lambda, reward_scale: Python floats; rewards are multiplied by
        `reward_scale` first.

    Returns:
      (advantages [T, E] f32, targets [T, E] f32 = advantages + rollout.value).
    """
    next_value = jnp.concatenate([rollout.value[1:], final_value[None]], axis=0)
    bootstrap = jnp.where(rollout.done, last_obs_value, next_value)
    advantages = gae_advantages(
        rollout.reward * reward_scale,
        rollout.value,
        bootstrap,
        rollout.terminated,
        rollout.done,
        gamma,
        gae_lambda,
    )
    return advantages, advantages + rollout.value


def clipped_surrogate_loss(
    log_prob: jax.Array, old_log_prob: jax.Array, advantage: jax.Array, clip_eps: float
) -> jax.Array:
    """PPO's clipped policy loss (PPO paper eq. 7), negated to be minimised.

    `-mean(min(rho A, clip(rho, 1 - eps, 1 + eps) A))` with `rho = pi / pi_old`:
    the pessimistic bound removes any incentive to move `rho` outside the clip range.

    Args:
      log_prob: [B] f32 log pi(a | s) under the parameters being trained.
      old_log_prob: [B] f32 log pi_old(a | s) from the rollout.
      advantage: [B] f32 (already normalised if that is wanted).
      clip_eps: Python float epsilon.

    Returns:
      [] f32.
    """
    ratio = jnp.exp(log_prob - old_log_prob)
    unclipped = ratio * advantage
    clipped = jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps) * advantage
    return -jnp.mean(jnp.minimum(unclipped, clipped))


def value_loss(
    value: jax.Array, old_value: jax.Array, target: jax.Array, clip_eps: float | None
) -> jax.Array:
    """Half squared error of the critic against its targets, optionally clipped.

    Clipped form: `0.5 mean(max((V - R)^2, (V_old + clip(V - V_old, -eps, eps) - R)^2))`,
    the pessimistic bound that keeps one rollout from moving a value far from the
    value it had while acting (as in the PPO reference implementation).

    Args:
      value: [B] f32 V(s) under the parameters being trained.
      old_value: [B] f32 V_old(s) from the rollout.
      target: [B] f32 lambda-returns.
      clip_eps: Python float, or None for the plain squared error.

    Returns:
      [] f32.
    """
    squared = jnp.square(value - target)
    if clip_eps is None:
        return 0.5 * jnp.mean(squared)
    clipped_value = old_value + jnp.clip(value - old_value, -clip_eps, clip_eps)
    return 0.5 * jnp.mean(jnp.maximum(squared, jnp.square(clipped_value - target)))


def categorical_entropy(logits: jax.Array) -> jax.Array:
    """Entropy of the softmax policy, nats: logits [..., A] f32 -> [...] f32."""
    log_p = jax.nn.log_softmax(logits, axis=-1)
    return -jnp.sum(jnp.exp(log_p) * log_p, axis=-1)


def action_log_prob(logits: jax.Array, action: jax.Array) -> jax.Array:
    """log pi(action): logits [..., A] f32, action [...] i32 -> [...] f32."""
    log_p = jax.nn.log_softmax(logits, axis=-1)
    return jnp.take_along_axis(log_p, action[..., None], axis=-1)[..., 0]


def normalize(x: jax.Array, eps: float = 1e-8) -> jax.Array:
    """Zero mean, unit standard deviation over all entries of x: [B] -> [B]."""
    return (x - jnp.mean(x)) / (jnp.std(x) + eps)
