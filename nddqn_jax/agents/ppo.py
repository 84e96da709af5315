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
returns a `dqn.Agent` whose `init(key) -> PPOTrainState` and `train_chunk(state) ->
(state, dqn.ChunkMetrics, dqn.EpisodeRecords)` are pure, so `nddqn_jax.train.run`
vmaps, jits, logs, checkpoints and evaluates it exactly as it does the DQN family.
One *iteration* collects `rollout_length` steps from each of the `num_envs` envs with
the current stochastic policy, then runs `update_epochs` passes of `num_minibatches`
gradient updates over that rollout. A chunk is `iterations_per_chunk` iterations in
one `lax.scan`, i.e. `steps_per_chunk = iterations_per_chunk * rollout_length *
num_envs` env steps.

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
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Literal, NamedTuple

import jax
import jax.numpy as jnp
import optax

from envs import validation as v
from nddqn_jax import networks
from nddqn_jax.agents.dqn import Agent, ChunkMetrics
from nddqn_jax.episodes import EpisodeRecords, episode_totals, outcome_code, task_reward


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """Hyper-parameters of PPO; validated on construction.

    Defaults, and why:

    * `gamma = 0.95`: the DQN family's discount (paper Table 1) and the envs' default
      `shaping_gamma`, so a default agent and a default env agree; a shaped reward
      must use the learner's own discount, which `make_train` checks
      (`env.check_gamma`; docs/reward.md). The experiments train PPO at 0.99
      (`experiments.agent_options.agent_config` says why) and build the env with it.
    * `gae_lambda = 0.95`, `clip_eps = 0.2`, `vf_coef = 0.5`, `ent_coef = 0.01`,
      `learning_rate = 3e-4`, `max_grad_norm = 0.5`, `update_epochs = 4`,
      `num_minibatches = 4`, `rollout_length = 128`: the common PPO settings (PPO
      paper's Atari table, and the usual open implementations).
    * `value_clip_eps = 0.2`: the value loss is clipped around the rollout's value
      (in scaled-return units); `None` gives the plain squared error.
    * `reward_scale = 0.01`: rewards are multiplied by this before GAE and the
      losses (logged returns stay unscaled). The env pays +-100 at the end of an
      episode, so unscaled value targets are of order 100; their squared error would
      dominate the global gradient norm and, under `max_grad_norm`, shrink the
      policy's gradient to almost nothing. At 0.01 the targets are of order 1.
    * `hidden_sizes = (256, 256, 128)` with `tanh`: the paper's widths, so both
      agents have the same capacity per network; tanh is PPO's usual activation.
    * `num_envs = 16`, `iterations_per_chunk = 2`: 4096 env steps per chunk, about
      the DQN family's 16 x 250.
    * `policy_head_scale = 0.01`: the actor's last layer starts 100x smaller, so the
      first policy is nearly uniform and exploration does not start from an
      arbitrary preference; `normalize_advantages` standardises each minibatch's
      advantages (their scale then follows no reward unit).
    * `lr_schedule = "constant"`; "linear" anneals from `learning_rate` to 0 over
      `lr_decay_steps` env steps (set it to the run's budget).

    Step counts are in environment steps summed over all envs of one seed.
    """

    hidden_sizes: tuple[int, ...] = networks.PAPER_HIDDEN_SIZES
    activation: str = "tanh"
    policy_head_scale: float = 0.01
    learning_rate: float = 3e-4
    lr_schedule: Literal["constant", "linear"] = "constant"
    lr_decay_steps: int = 0
    max_grad_norm: float | None = 0.5
    gamma: float = 0.95
    gae_lambda: float = 0.95
    clip_eps: float = 0.2
    value_clip_eps: float | None = 0.2
    vf_coef: float = 0.5
    ent_coef: float = 0.01
    normalize_advantages: bool = True
    reward_scale: float = 0.01
    rollout_length: int = 128
    update_epochs: int = 4
    num_minibatches: int = 4
    num_envs: int = 16
    iterations_per_chunk: int = 2

    def __post_init__(self):
        v.hidden_sizes_tuple(self)
        v.check(
            isinstance(self.activation, str), f"activation must be a name, got {self.activation!r}"
        )
        networks.MLPConfig(hidden_sizes=self.hidden_sizes, activation=self.activation)
        for name in (
            "rollout_length",
            "update_epochs",
            "num_minibatches",
            "num_envs",
            "iterations_per_chunk",
        ):
            v.int_at_least(self, name, 1)
        v.int_at_least(self, "lr_decay_steps", 0)
        for name in ("learning_rate", "clip_eps", "reward_scale", "policy_head_scale"):
            v.positive(self, name)
        for name in ("max_grad_norm", "value_clip_eps"):
            v.positive(self, name, allow_none=True)
        for name in ("vf_coef", "ent_coef"):
            v.non_negative(self, name)
        for name in ("gamma", "gae_lambda"):
            v.unit_interval(self, name)
        v.boolean(self, "normalize_advantages")
        v.one_of(self, "lr_schedule", ("constant", "linear"))
        v.check(
            self.lr_schedule != "linear" or self.lr_decay_steps >= 1,
            "lr_schedule='linear' needs lr_decay_steps >= 1 (env steps to anneal over), "
            f"got {self.lr_decay_steps}",
        )
        batch = self.num_envs * self.rollout_length
        v.check(
            batch % self.num_minibatches == 0,
            f"num_envs * rollout_length ({batch}) must be divisible by num_minibatches "
            f"({self.num_minibatches})",
        )
        v.check(
            not self.normalize_advantages or batch // self.num_minibatches >= 2,
            f"advantage normalisation needs minibatches of >= 2 samples, got "
            f"{batch // self.num_minibatches}",
        )

    @property
    def algorithm(self) -> str:
        return "ppo"

    @property
    def minibatch_size(self) -> int:
        return self.num_envs * self.rollout_length // self.num_minibatches

    @property
    def steps_per_iteration(self) -> int:
        """Env steps collected per rollout, summed over envs."""
        return self.num_envs * self.rollout_length

    @property
    def steps_per_chunk(self) -> int:
        """Env steps of one `train_chunk`, summed over envs."""
        return self.steps_per_iteration * self.iterations_per_chunk

    @property
    def updates_per_iteration(self) -> int:
        """Gradient updates after each rollout."""
        return self.update_epochs * self.num_minibatches

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields (tuples as lists), so that a dict read back from a
        checkpoint's JSON metadata compares equal; `PPOConfig(**d)` rebuilds it."""
        fields = dataclasses.asdict(self)
        fields["hidden_sizes"] = list(self.hidden_sizes)
        return fields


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


class Batch(NamedTuple):
    """Flattened training samples, [N, ...] leaves (N = T * E, or a minibatch)."""

    obs: jax.Array  # [N, O] f32
    action: jax.Array  # [N] i32
    log_prob: jax.Array  # [N] f32
    value: jax.Array  # [N] f32
    advantage: jax.Array  # [N] f32
    target: jax.Array  # [N] f32, GAE(lambda) return = advantage + value


# ---------------------------------------------------------------------------
# The math, pure functions
# ---------------------------------------------------------------------------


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
      a `dqn.Agent` (see the module docstring for what each function means here).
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
    env_reset = jax.vmap(env.reset)
    env_step = jax.vmap(env.step)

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
