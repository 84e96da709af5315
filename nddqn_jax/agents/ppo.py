"""PPO for discrete actions, the on-policy baseline, behind the DQN family's agent shape.

Proximal Policy Optimisation (Schulman et al. 2017, "Proximal Policy Optimization
Algorithms") with the clipped surrogate objective (their eq. 7), generalised
advantage estimation (Schulman et al. 2016, "High-Dimensional Continuous Control
Using Generalized Advantage Estimation", eq. 16), a squared-error value loss that
may be clipped around the rollout's value, an entropy bonus, several epochs of
shuffled minibatches per rollout, per-minibatch advantage normalisation, optional
global-norm gradient clipping and a constant or linearly annealed learning rate.

Networks: two separate MLPs from `nddqn_jax.networks`, an actor `obs -> logits [A]`
and a critic `obs -> value [1]`, with no shared torso. Separate networks keep the
value loss (whose scale follows the rewards) from pulling on the policy's features,
which makes `vf_coef` matter only through gradient clipping; both use the same
hidden widths and activation. The actor's output layer is scaled down at
initialisation (`policy_head_scale`) so the first policy is close to uniform.

The agent has the same shape as `nddqn_jax.agents.dqn`: `make_train(config, env)`
returns an `Agent` (`nddqn_jax.agents.agent`) whose `init(key) -> PPOTrainState`
and `train_chunk(state) -> (state, ChunkMetrics, EpisodeRecords)` are pure, so
`nddqn_jax.train.run` vmaps, jits, logs, checkpoints and evaluates it exactly as it
does the DQN family. One *iteration* collects `rollout_length` steps from each of
the `num_envs` envs with the current stochastic policy, then runs `update_epochs`
passes of `num_minibatches` gradient updates over that rollout. A chunk is
`iterations_per_chunk` iterations in one `lax.scan`, i.e. `steps_per_chunk =
iterations_per_chunk * rollout_length * num_envs` env steps.

What the shared records mean here:

* `EpisodeRecords` are `[C * T, E]` with C = `iterations_per_chunk`, T =
  `rollout_length`: one row per env step, in time order, exactly as the DQN family's
  one row per iteration (each of which is one env step per env), so the host's
  `env_steps` bookkeeping per episode is the same.
* `ChunkMetrics.loss_sum` sums the total PPO loss (policy + `vf_coef` * value -
  `ent_coef` * entropy) over the chunk's gradient updates; `abs_td_sum` sums, per
  update, the minibatch mean of `|return - V(obs)|`, the critic's error against its
  GAE(lambda) target (the analogue of the DQN family's |TD error|); `updates` counts
  gradient updates (`iterations * update_epochs * num_minibatches`); `epsilon` and
  `beta` are NaN (PPO has neither; metrics.csv logs them as `nan`); `nonfinite` is
  set when a loss, a logit, a value or a parameter became NaN/inf.
* `Agent.greedy_action(params, obs)` is the argmax of the policy logits (the mode
  of the policy), used for evaluation; `Agent.action_values(params, obs)` returns the
  policy *logits* `[..., A]` (`Agent.output_name` is "logits"): PPO learns no
  Q-function.

Termination vs truncation (docs/env-contract.md): a time-out bootstraps from the critic's value
of `info["last_obs"]`, the true last observation of the finished episode; a
termination (collision, goal) bootstraps from 0; in both cases the advantage
recursion stops at the episode boundary, so the first observation of the next
episode, which the env's auto-reset put in `obs`, never stands in for the last one
of the previous episode.

The config (`PPOConfig`) lives in `nddqn_jax.agents.ppo_config` and the advantages and
losses in `nddqn_jax.agents.ppo_math`; this module holds the training state and
`make_train`, and re-exports `PPOConfig`.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from nddqn_jax import fleet_rows, networks
from nddqn_jax.agents.agent import Agent, ChunkMetrics
from nddqn_jax.agents.ppo_config import PPOConfig
from nddqn_jax.agents.ppo_math import (
    Rollout,
    action_log_prob,
    categorical_entropy,
    clipped_surrogate_loss,
    normalize,
    rollout_advantages,
    value_loss,
)
from nddqn_jax.episodes import EpisodeRecords, episode_totals, outcome_code, task_reward

__all__ = [
    # defined here
    "PPOParams",
    "PPOTrainState",
    "Batch",
    "make_optimizer",
    "make_train",
    # re-exported from `nddqn_jax.agents.ppo_config` (`ppo.PPOConfig` is what the
    # experiments and tests call)
    "PPOConfig",
]


class PPOParams(NamedTuple):
    """The two networks; `greedy_action` and `action_values` take this."""

    actor: networks.MLPParams  # obs [..., O] -> logits [..., A]
    critic: networks.MLPParams  # obs [..., O] -> value [..., 1]


class PPOTrainState(NamedTuple):
    """Everything one seed's training needs to continue, as one pytree."""

    params: PPOParams
    opt_state: optax.OptState
    env_state: Any  # brax State with a leading [E] axis
    key: jax.Array  # raw PRNG key data, [2] u32
    env_steps: jax.Array  # [] i32, summed over envs
    num_updates: jax.Array  # [] i32, gradient updates so far
    episode_return: jax.Array  # [E] f32, task return (unscaled, no shaping) so far
    episode_length: jax.Array  # [E] i32


class Batch(NamedTuple):
    """Flattened training samples, [N, ...] leaves (N = T * E, or a minibatch)."""

    obs: jax.Array  # [N, O] f32
    action: jax.Array  # [N] i32
    log_prob: jax.Array  # [N] f32
    value: jax.Array  # [N] f32
    advantage: jax.Array  # [N] f32
    target: jax.Array  # [N] f32, GAE(lambda) return = advantage + value


# ---------------------------------------------------------------------------
# Set-up
# ---------------------------------------------------------------------------


def make_optimizer(config: PPOConfig) -> optax.GradientTransformation:
    """Adam, constant or linearly annealed, optionally after global-norm clipping."""
    if config.lr_schedule == "linear":
        iterations = math.ceil(config.lr_decay_steps / config.steps_per_iteration)
        learning_rate = optax.linear_schedule(
            config.learning_rate, 0.0, max(1, iterations * config.updates_per_iteration)
        )
    else:
        learning_rate = config.learning_rate
    # eps = 1e-5 rather than optax's 1e-8, the usual PPO choice: where a gradient is
    # tiny (second moment near 0) it bounds the step instead of normalising noise up
    # to a full learning-rate step.
    adam = optax.adam(learning_rate, eps=1e-5)
    if config.max_grad_norm is None:
        return adam
    return optax.chain(optax.clip_by_global_norm(config.max_grad_norm), adam)


def _tree_finite(tree) -> jax.Array:
    leaves = jax.tree_util.tree_leaves(tree)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in leaves]))


def make_train(config: PPOConfig, env) -> Agent:
    """Static set-up for `config` on `env`; returns the agent's pure functions.

    Args:
      config: a validated `PPOConfig`.
      env: a brax-style `Env` for one environment satisfying the contract of
        `nddqn_jax.agents.dqn` (auto-reset, `info["truncation"]`, `info["last_obs"]`,
        `metrics["success" | "collision" | "timeout"]`).

    Returns:
      an `Agent` (see the module docstring for what each function means here).
    """
    getattr(env, "check_gamma", lambda gamma: None)(config.gamma)  # shaped reward's γ
    num_envs = config.num_envs
    obs_size = int(env.observation_size)
    num_actions = int(env.action_size)
    mlp_config = networks.MLPConfig(hidden_sizes=config.hidden_sizes, activation=config.activation)
    actor_net = networks.make_mlp(mlp_config, obs_size, num_actions)
    critic_net = networks.make_mlp(mlp_config, obs_size, 1)
    optimizer = make_optimizer(config)
    num_samples = config.steps_per_iteration
    minibatch_size = config.minibatch_size
    # A fleet's robots are rows of their own (`nddqn_jax.fleet_rows`): shared parameters.
    env_reset, env_step = fleet_rows.batched(env, num_envs)

    def init_params(key: jax.Array) -> PPOParams:
        actor_key, critic_key = jax.random.split(key)
        actor = actor_net.init_fn(actor_key)
        head = actor[-1]
        actor = (*actor[:-1], head._replace(w=head.w * config.policy_head_scale))
        return PPOParams(actor=actor, critic=critic_net.init_fn(critic_key))

    def init(key: jax.Array) -> PPOTrainState:
        """A fresh training state for one seed. `key`: a raw [2] u32 PRNG key."""
        net_key, env_key, run_key = jax.random.split(key, 3)
        params = init_params(net_key)
        return PPOTrainState(
            params=params,
            opt_state=optimizer.init(params),
            env_state=env_reset(jax.random.split(env_key, num_envs)),
            key=run_key,
            env_steps=jnp.zeros((), jnp.int32),
            num_updates=jnp.zeros((), jnp.int32),
            episode_return=jnp.zeros((num_envs,), jnp.float32),
            episode_length=jnp.zeros((num_envs,), jnp.int32),
        )

    def policy_logits(params: PPOParams, obs: jax.Array) -> jax.Array:
        """obs [..., O] f32 -> logits [..., A] f32 (what `action_values` returns)."""
        return actor_net.apply_fn(params.actor, obs)

    def state_value(params: PPOParams, obs: jax.Array) -> jax.Array:
        """obs [..., O] f32 -> V(obs) [...] f32."""
        return critic_net.apply_fn(params.critic, obs)[..., 0]

    def greedy_action(params: PPOParams, obs: jax.Array) -> jax.Array:
        """obs [..., O] f32 -> [...] i32, the policy's most likely action."""
        return jnp.argmax(policy_logits(params, obs), axis=-1).astype(jnp.int32)

    def collect(params: PPOParams, carry, key: jax.Array):
        """`rollout_length` steps of all envs -> (carry, Rollout, [T, E] records)."""

        def step(carry, step_key):
            env_state, episode_return, episode_length = carry
            obs = env_state.obs  # [E, O]
            logits = policy_logits(params, obs)
            value = state_value(params, obs)
            action = jax.random.categorical(step_key, logits, axis=-1).astype(jnp.int32)
            log_prob = action_log_prob(logits, action)
            env_state = env_step(env_state, action)
            done = env_state.done > 0
            truncated = env_state.info["truncation"] > 0
            reward = env_state.reward.astype(jnp.float32)
            metrics = env_state.metrics
            episode_return = episode_return + task_reward(reward, metrics)
            episode_length = episode_length + 1
            record = EpisodeRecords(done, episode_return, episode_length, outcome_code(metrics))
            transition = Rollout(
                obs=obs,
                action=action,
                log_prob=log_prob,
                value=value,
                reward=reward,
                terminated=done & ~truncated,
                done=done,
                last_obs=env_state.info["last_obs"],
            )
            finite = jnp.all(jnp.isfinite(logits)) & jnp.all(jnp.isfinite(value))
            carry = (
                env_state,
                jnp.where(done, 0.0, episode_return),
                jnp.where(done, 0, episode_length),
            )
            return carry, (transition, record, finite)

        keys = jax.random.split(key, config.rollout_length)
        return jax.lax.scan(step, carry, keys)

    def loss_fn(params: PPOParams, batch: Batch):
        logits = policy_logits(params, batch.obs)
        value = state_value(params, batch.obs)
        advantage = batch.advantage
        if config.normalize_advantages:
            advantage = normalize(advantage)
        policy_loss = clipped_surrogate_loss(
            action_log_prob(logits, batch.action), batch.log_prob, advantage, config.clip_eps
        )
        critic_loss = value_loss(value, batch.value, batch.target, config.value_clip_eps)
        entropy = jnp.mean(categorical_entropy(logits))
        total = policy_loss + config.vf_coef * critic_loss - config.ent_coef * entropy
        abs_error = jnp.mean(jnp.abs(batch.target - value))
        finite = jnp.all(jnp.isfinite(logits)) & jnp.all(jnp.isfinite(value))
        return total, (abs_error, finite)

    def minibatch_update(carry, minibatch: Batch):
        params, opt_state = carry
        (loss, (abs_error, finite)), grads = jax.value_and_grad(loss_fn, has_aux=True)(
            params, minibatch
        )
        # optax's Adam computes `b1 ** count` (Python float ** i32), which strict
        # dtype promotion rejects; relax it for optax's internals only.
        with jax.numpy_dtype_promotion("standard"):
            updates, opt_state = optimizer.update(grads, opt_state, params)
            params = optax.apply_updates(params, updates)
        return (params, opt_state), (loss, abs_error, finite & jnp.isfinite(loss))

    def epoch(carry, key: jax.Array, batch: Batch):
        # A fresh permutation per epoch; every sample is used once per epoch.
        order = jax.random.permutation(key, num_samples)
        minibatches = jax.tree_util.tree_map(
            lambda x: x[order].reshape((config.num_minibatches, minibatch_size, *x.shape[1:])),
            batch,
        )
        return jax.lax.scan(minibatch_update, carry, minibatches)

    def iteration(state: PPOTrainState, _):
        key, rollout_key, shuffle_key = jax.random.split(state.key, 3)
        carry = (state.env_state, state.episode_return, state.episode_length)
        carry, (rollout, records, rollout_finite) = collect(state.params, carry, rollout_key)
        env_state, episode_return, episode_length = carry
        advantages, targets = rollout_advantages(
            rollout,
            state_value(state.params, rollout.last_obs),
            state_value(state.params, env_state.obs),
            config.gamma,
            config.gae_lambda,
            config.reward_scale,
        )
        flat = lambda x: x.reshape((num_samples, *x.shape[2:]))
        batch = Batch(
            obs=flat(rollout.obs),
            action=flat(rollout.action),
            log_prob=flat(rollout.log_prob),
            value=flat(rollout.value),
            advantage=flat(advantages),
            target=flat(targets),
        )
        (params, opt_state), (loss, abs_error, update_finite) = jax.lax.scan(
            lambda c, k: epoch(c, k, batch),
            (state.params, state.opt_state),
            jax.random.split(shuffle_key, config.update_epochs),
        )
        finite = (
            jnp.all(rollout_finite)
            & jnp.all(update_finite)
            & jnp.all(jnp.isfinite(advantages))
            & _tree_finite(params)
        )
        new_state = PPOTrainState(
            params=params,
            opt_state=opt_state,
            env_state=env_state,
            key=key,
            env_steps=state.env_steps + num_samples,
            num_updates=state.num_updates + config.updates_per_iteration,
            episode_return=episode_return,
            episode_length=episode_length,
        )
        return new_state, (records, jnp.sum(loss), jnp.sum(abs_error), finite)

    def train_chunk(state: PPOTrainState):
        """`iterations_per_chunk` rollouts + updates in one scan -> (state, metrics, records).

        `records` are [C * T, E], one row per env step in time order.
        """
        state, (records, loss_sum, abs_error_sum, finite) = jax.lax.scan(
            iteration, state, None, length=config.iterations_per_chunk
        )
        records = jax.tree_util.tree_map(
            lambda x: x.reshape((-1, *x.shape[2:])), records
        )  # [C, T, E] -> [C * T, E]
        none = jnp.full((), jnp.nan, jnp.float32)  # PPO has no epsilon or beta
        metrics = ChunkMetrics(
            env_steps=state.env_steps,
            num_updates=state.num_updates,
            **episode_totals(records),
            loss_sum=jnp.sum(loss_sum),
            abs_td_sum=jnp.sum(abs_error_sum),
            updates=jnp.asarray(
                config.iterations_per_chunk * config.updates_per_iteration, jnp.int32
            ),
            epsilon=none,
            beta=none,
            nonfinite=~jnp.all(finite),
        )
        return state, metrics, records

    return Agent(
        config=config,
        init=init,
        train_chunk=train_chunk,
        greedy_action=greedy_action,
        action_values=policy_logits,
        output_name="logits",
    )
