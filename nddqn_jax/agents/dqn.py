"""The DQN family as one agent: NDDQN, its ablations and baseline DQN by config switches.

Three switches select the algorithm (paper §3, Table 5):

* `double`: Double-DQN targets (online argmax, target value; eq. 12/16) instead of
  the max over the target network;
* `prioritized`: proportional prioritised replay with importance weights (eq. 13)
  instead of uniform replay;
* `n_step`: n-step returns (eq. 15-16); `n_step=1` is the one-step target.

`PRESETS` (from `nddqn_jax.presets`) names the paper's configurations: `nddqn` (all
on, the default), `no-nstep`, `no-per`, `no-double` and `dqn` (all off); tables show
them with the paper's labels (`presets.LABELS`: NDDQN, −N-step, −PER, −DQL, DQN).

`make_train(config, env)` does the static set-up and returns pure `init(key)` and
`train_chunk(state)`. One *iteration* acts epsilon-greedily in all `num_envs`
environments, feeds the n-step accumulator, adds the emitted transitions to replay
and runs `updates_per_iteration` gradient updates (sample, target, weighted loss,
priority update, soft target update). `train_chunk` runs `iterations_per_chunk`
iterations in one `lax.scan` and returns the new state with per-chunk metrics that
are reduced inside the scan (no per-step history grows with the run), plus the
[C, E] end-of-episode records needed for `episodes.csv`.

Seeds in parallel: `jax.vmap(init)(keys)` and `jax.vmap(train_chunk)` (see
`nddqn_jax.train` for the sharded, jitted host loop).

The env contract: a brax `Env` for one environment whose `step` auto-resets, with
`state.done` ending an episode, `state.info["truncation"]` marking a time-out,
`state.info["last_obs"]` the true last observation of an episode that just ended
(for bootstrapping a time-out), and `state.metrics["success"]`, `["collision"]`,
`["timeout"]` per step. Every env registered in `envs` satisfies it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from envs import validation as v
from nddqn_jax import losses, networks, replay, returns
from nddqn_jax.episodes import (  # noqa: F401  (OUTCOMES, EpisodeRecords re-exported)
    OUTCOMES,
    EpisodeRecords,
    episode_totals,
    outcome_code,
    task_reward,
)
from nddqn_jax.presets import PRESETS, SWITCH_NAMES


@dataclasses.dataclass(frozen=True)
class DQNConfig:
    """Hyper-parameters of the DQN family; defaults are NDDQN (docs/training.md).

    Step counts (`epsilon_decay_steps`, `beta_steps`, `learning_starts`) are in
    environment steps summed over all envs of one seed.
    """

    double: bool = True
    prioritized: bool = True
    n_step: int = 3
    hidden_sizes: tuple[int, ...] = networks.PAPER_HIDDEN_SIZES
    learning_rate: float = 5e-4
    max_grad_norm: float | None = None
    loss: Literal["mse", "huber"] = "mse"
    huber_delta: float = 1.0
    batch_size: int = 64
    gamma: float = 0.95
    tau: float = 0.001
    capacity: int = 50_000
    alpha: float = 0.6
    beta0: float = 0.4
    beta_final: float = 1.0
    beta_steps: int = 200_000
    priority_eps: float = 1e-6
    epsilon_start: float = 1.0
    epsilon_end: float = 0.05
    epsilon_decay_steps: int = 50_000
    num_envs: int = 16
    updates_per_iteration: int = 4
    learning_starts: int = 1_000
    iterations_per_chunk: int = 250

    def __post_init__(self):
        v.hidden_sizes_tuple(self)
        networks.MLPConfig(hidden_sizes=self.hidden_sizes)  # validates the widths
        for name in ("double", "prioritized"):
            v.boolean(self, name)
        for name in ("n_step", "batch_size", "capacity", "num_envs", "iterations_per_chunk"):
            v.int_at_least(self, name, 1)
        for name in ("beta_steps", "epsilon_decay_steps", "updates_per_iteration"):
            v.int_at_least(self, name, 0)
        v.int_at_least(self, "learning_starts", 0)
        v.positive(self, "learning_rate")
        v.positive(self, "max_grad_norm", allow_none=True)
        v.positive(self, "huber_delta")
        # Zero-priority items are never sampled, so the offset must be positive.
        v.positive(self, "priority_eps")
        v.one_of(self, "loss", ("mse", "huber"))
        v.unit_interval(self, "gamma", low_open=True)
        v.unit_interval(self, "tau", low_open=True)
        for name in ("alpha", "beta0", "beta_final", "epsilon_start", "epsilon_end"):
            v.unit_interval(self, name)
        v.check(
            self.batch_size <= self.capacity,
            f"batch_size ({self.batch_size}) must be <= capacity ({self.capacity})",
        )
        v.check(
            self.num_envs <= self.capacity,
            f"num_envs ({self.num_envs}) must be <= capacity ({self.capacity})",
        )

    @property
    def steps_per_chunk(self) -> int:
        """Env steps of one `train_chunk` call, summed over envs."""
        return self.num_envs * self.iterations_per_chunk

    @property
    def algorithm(self) -> str:
        """The preset name these switches correspond to, or "custom"."""
        switches = (self.double, self.prioritized, self.n_step > 1)
        return SWITCH_NAMES.get(switches, "custom")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def preset(name: str, **overrides: Any) -> DQNConfig:
    """`DQNConfig` of a named preset, with field overrides on top."""
    if name not in PRESETS:
        raise ValueError(f"unknown DQN preset {name!r}; choose one of {sorted(PRESETS)}")
    fields = {f.name for f in dataclasses.fields(DQNConfig)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(f"unknown DQNConfig field(s) {unknown}; valid fields: {sorted(fields)}")
    return DQNConfig(**{**PRESETS[name], **overrides})


class TrainState(NamedTuple):
    """Everything one seed's training needs to continue, as one pytree."""

    params: networks.MLPParams
    target_params: networks.MLPParams
    opt_state: optax.OptState
    replay: replay.ReplayState
    nstep: returns.NStepState
    env_state: Any  # brax State with a leading [E] axis
    key: jax.Array  # raw PRNG key data, [2] u32
    env_steps: jax.Array  # [] i32, summed over envs
    num_updates: jax.Array  # [] i32
    episode_return: jax.Array  # [E] f32, task return (no shaping) of the running episode
    episode_length: jax.Array  # [E] i32
    # The traced hyper-parameters of a sweep ({name: [] f32}, `traced_values`); empty
    # (no leaves, so no change to the program or the checkpoints) otherwise.
    hparams: Any = ()


class ChunkMetrics(NamedTuple):
    """Per-chunk reductions (one seed); divide sums by counts on the host."""

    env_steps: jax.Array  # [] i32, cumulative at the end of the chunk
    num_updates: jax.Array  # [] i32, cumulative
    episodes: jax.Array  # [] i32, finished in this chunk
    return_sum: jax.Array  # [] f32, over episodes finished in this chunk
    length_sum: jax.Array  # [] i32
    successes: jax.Array  # [] i32
    collisions: jax.Array  # [] i32
    timeouts: jax.Array  # [] i32
    loss_sum: jax.Array  # [] f32, over gradient updates in this chunk
    abs_td_sum: jax.Array  # [] f32, mean |delta| of each update, summed
    updates: jax.Array  # [] i32, gradient updates in this chunk
    epsilon: jax.Array  # [] f32 at the end of the chunk (NaN for PPO: none)
    beta: jax.Array  # [] f32 at the end of the chunk (NaN for PPO: none)
    nonfinite: jax.Array  # [] bool, a loss, Q-value or priority was NaN/inf


class Agent(NamedTuple):
    """Bound pure functions of one configured agent on one env (DQN family and PPO).

    `action_values(params, obs [..., O]) -> [..., A]` f32 is what the greedy action is
    the argmax of: Q-values for the DQN family, the policy logits for PPO (which
    learns no Q-function). `output_name` says which: "q_values" or "logits", the names
    the exported policy uses (`nddqn_jax.export.OUTPUT_NAMES`). PPO's `ChunkMetrics`
    have NaN for `epsilon` and `beta` (it has neither schedule).
    """

    config: DQNConfig
    init: Callable[[jax.Array], TrainState]
    train_chunk: Callable[[TrainState], tuple[TrainState, ChunkMetrics, EpisodeRecords]]
    greedy_action: Callable[[networks.MLPParams, jax.Array], jax.Array]
    action_values: Callable[[networks.MLPParams, jax.Array], jax.Array]
    output_name: str
    # DQN family only (None for PPO): `learn_only(state, K) -> (state, stats)`, K
    # gradient updates without acting (`make_train`), for benchmarking the learner.
    learn_only: Callable[[TrainState, int], tuple[TrainState, Any]] | None = None


def epsilon_schedule(config: DQNConfig) -> optax.Schedule:
    """Linear epsilon from `epsilon_start` to `epsilon_end` over `epsilon_decay_steps`."""
    return optax.linear_schedule(
        config.epsilon_start, config.epsilon_end, max(config.epsilon_decay_steps, 1)
    )


def beta_schedule(config: DQNConfig) -> optax.Schedule:
    """Linear importance-sampling exponent from `beta0` to `beta_final` over `beta_steps`."""
    return optax.linear_schedule(config.beta0, config.beta_final, max(config.beta_steps, 1))


def make_optimizer(config: DQNConfig) -> optax.GradientTransformation:
    """Adam (paper Table 1), optionally after global-norm gradient clipping."""
    return _optimizer(config.learning_rate, config.max_grad_norm)


def _optimizer(learning_rate, max_grad_norm) -> optax.GradientTransformation:
    """`make_optimizer`'s chain for values that may be traced ([] f32 arrays)."""
    adam = optax.adam(learning_rate)
    if max_grad_norm is None:
        return adam
    return optax.chain(optax.clip_by_global_norm(max_grad_norm), adam)


# The fields `make_train(config, env, traced=...)` reads from the training state instead
# of compiling them in as constants, so that one compiled call trains several values of
# them (`nddqn_jax.sweep`). Every other field is a switch, a shape or a step count.
TRACEABLE_FIELDS = (
    "learning_rate",
    "gamma",
    "tau",
    "epsilon_start",
    "epsilon_end",
    "alpha",
    "beta0",
    "beta_final",
    "max_grad_norm",
)


def traced_values(config: DQNConfig, fields) -> dict[str, np.float32]:
    """{name: f32} of `config` that `make_train(..., traced=fields)` reads from the state.

    Derived constants (1 - tau, the schedules' spans) are computed here in float64 and
    rounded to float32 once, as Python constants are in the untraced program, so that a
    traced value computes the same numbers as the constant would.
    """
    fields = set(fields)
    unknown = sorted(fields - set(TRACEABLE_FIELDS))
    if unknown:
        raise ValueError(f"cannot trace {unknown}; traceable fields: {', '.join(TRACEABLE_FIELDS)}")
    values: dict[str, float] = {}
    for name in ("learning_rate", "gamma", "alpha"):
        if name in fields:
            values[name] = getattr(config, name)
    if "tau" in fields:
        values.update(tau=config.tau, one_minus_tau=1.0 - config.tau)
    if fields & {"epsilon_start", "epsilon_end"}:
        values.update(
            epsilon_span=config.epsilon_start - config.epsilon_end, epsilon_end=config.epsilon_end
        )
    if fields & {"beta0", "beta_final"}:
        values.update(beta_span=config.beta0 - config.beta_final, beta_final=config.beta_final)
    if "max_grad_norm" in fields:
        if config.max_grad_norm is None:
            raise ValueError("a traced max_grad_norm needs a number, not None")
        values["max_grad_norm"] = config.max_grad_norm
    return {name: np.float32(value) for name, value in values.items()}


def _linear(span, end, steps: int) -> optax.Schedule:
    """optax.linear_schedule(end + span, end, steps), the same operations, for traced
    `span` (init - end) and `end`."""

    def schedule(count):
        count = jnp.clip(count - 0, 0, steps)
        frac = 1 - count / steps
        return span * (frac**1) + end

    return schedule


def td_targets(
    config: DQNConfig,
    q_next_target: jax.Array,
    q_next_online: jax.Array | None,
    reward: jax.Array,
    discount: jax.Array,
) -> jax.Array:
    """[B] targets: Double-DQN when `config.double`, else the DQN max (the -DQL switch).

    `reward` and `discount` come from the n-step accumulator, so for n > 1 they are
    the n-step sum and gamma^k (eq. 16); with `n_step=1` this is the one-step target.
    """
    if config.double:
        return losses.double_q_targets(q_next_target, q_next_online, reward, discount)
    return losses.q_learning_targets(q_next_target, reward, discount)


def replay_config(config: DQNConfig) -> replay.ReplayConfig:
    return replay.ReplayConfig(
        capacity=config.capacity,
        batch_size=config.batch_size,
        alpha=config.alpha,
        priority_eps=config.priority_eps,
        prioritized=config.prioritized,
    )


def make_train(config: DQNConfig, env, traced=()) -> Agent:
    """Static set-up for `config` on `env`; returns the agent's pure functions.

    Args:
      config: a validated `DQNConfig`.
      env: a brax-style `Env` for one environment (see the module docstring).
      traced: names in `TRACEABLE_FIELDS` read from `state.hparams` (given to
        `init(key, hparams)`, `traced_values`) instead of `config`; vmapping `init`
        over different hparams trains several values in one call (`nddqn_jax.sweep`).
        Empty (the default): the program is exactly the untraced one.
    """
    getattr(env, "check_gamma", lambda gamma: None)(config.gamma)  # shaped reward's γ
    traced = frozenset(traced)
    traced_values(config, traced)  # validates the names
    trace_eps = bool(traced & {"epsilon_start", "epsilon_end"})
    trace_beta = bool(traced & {"beta0", "beta_final"})
    trace_opt = bool(traced & {"learning_rate", "max_grad_norm"})
    num_envs = config.num_envs
    obs_size = int(env.observation_size)
    num_actions = int(env.action_size)
    q_net = networks.make_q_network(
        obs_size, num_actions, networks.MLPConfig(hidden_sizes=config.hidden_sizes)
    )
    optimizer = make_optimizer(config)
    buffer_config = replay_config(config)
    epsilon_fn = epsilon_schedule(config)
    beta_fn = beta_schedule(config)
    batch_size = config.batch_size
    env_reset = jax.vmap(env.reset)
    env_step = jax.vmap(env.step)

    def example_transition() -> returns.Transition:
        obs = jnp.zeros((obs_size,), jnp.float32)
        zero = jnp.zeros((), jnp.float32)
        return returns.Transition(obs, jnp.zeros((), jnp.int32), zero, zero, obs)

    def optimizer_for(hparams) -> optax.GradientTransformation:
        """The optimiser with the traced learning rate / clip norm, if any are traced."""
        if not trace_opt:
            return optimizer
        return _optimizer(
            hparams.get("learning_rate", config.learning_rate),
            hparams["max_grad_norm"] if "max_grad_norm" in traced else config.max_grad_norm,
        )

    def epsilon_at(hparams, count):
        if not trace_eps:
            return epsilon_fn(count)
        steps = max(config.epsilon_decay_steps, 1)
        return _linear(hparams["epsilon_span"], hparams["epsilon_end"], steps)(count)

    def beta_at(hparams, count):
        if not trace_beta:
            return beta_fn(count)
        return _linear(hparams["beta_span"], hparams["beta_final"], max(config.beta_steps, 1))(
            count
        )

    def init(key: jax.Array, hparams=None) -> TrainState:
        """A fresh training state for one seed. `key`: a raw [2] u32 PRNG key;
        `hparams`: `traced_values(...)` of the traced fields (only with `traced`)."""
        if traced and hparams is None:
            raise ValueError(f"make_train(..., traced={sorted(traced)}) needs init(key, hparams)")
        hparams = {k: jnp.asarray(v, jnp.float32) for k, v in (hparams or {}).items()}
        net_key, env_key, run_key = jax.random.split(key, 3)
        params = q_net.init_fn(net_key)
        env_state = env_reset(jax.random.split(env_key, num_envs))
        buffer = replay.init(buffer_config, example_transition())
        if "alpha" in traced:
            buffer = buffer._replace(alpha=hparams["alpha"])
        return TrainState(
            params=params,
            target_params=params,
            opt_state=optimizer_for(hparams).init(params),
            replay=buffer,
            nstep=returns.nstep_init(config.n_step, num_envs, obs_size),
            env_state=env_state,
            key=run_key,
            env_steps=jnp.zeros((), jnp.int32),
            num_updates=jnp.zeros((), jnp.int32),
            episode_return=jnp.zeros((num_envs,), jnp.float32),
            episode_length=jnp.zeros((num_envs,), jnp.int32),
            hparams=hparams if traced else (),
        )

    def q_values(params, obs):
        return q_net.apply_fn(params, obs)

    def greedy_action(params, obs):
        """obs [..., O] f32 -> [...] i32, the argmax action."""
        return jnp.argmax(q_net.apply_fn(params, obs), axis=-1).astype(jnp.int32)

    def loss_fn(params, batch: returns.Transition, weights, target):
        # Only the Q(s_t) pass is differentiated: forwarding next_obs through the
        # online net inside the gradient (even under stop_gradient, as one concatenated
        # batch) makes the backward matmuls run over 2B rows instead of B, about 40 %
        # more FLOPs per update for nothing.
        q_tm1 = q_net.apply_fn(params, batch.obs)
        loss, abs_td = losses.td_loss(
            q_tm1, batch.action, target, weights, config.loss, config.huber_delta
        )
        return loss, (abs_td, jnp.all(jnp.isfinite(q_tm1)))

    def bootstrap_targets(params, target_params, batch: returns.Transition):
        """[B] TD targets from next_obs (no gradient) and whether they are finite."""
        q_next_target = q_net.apply_fn(target_params, batch.next_obs)
        q_next_online = q_net.apply_fn(params, batch.next_obs) if config.double else None
        target = td_targets(config, q_next_target, q_next_online, batch.reward, batch.discount)
        return target, jnp.all(jnp.isfinite(q_next_target))

    def gradient_update(carry, key, beta, hparams):
        """One sampled batch: TD loss, Adam step, new priorities, soft target update."""
        params, target_params, opt_state, buffer = carry
        batch, indices, weights = replay.sample(buffer, key, batch_size, beta)
        target, target_finite = bootstrap_targets(params, target_params, batch)
        (loss, (abs_td, finite)), grads = jax.value_and_grad(loss_fn, has_aux=True)(
            params, batch, weights, target
        )
        finite = finite & target_finite
        # optax's Adam raises a float to an i32 step count, which strict dtype
        # promotion rejects; standard promotion is what it is written for.
        with jax.numpy_dtype_promotion("standard"):
            updates, opt_state = optimizer_for(hparams).update(grads, opt_state, params)
            params = optax.apply_updates(params, updates)
        if config.prioritized:
            buffer = replay.update_priorities(buffer, indices, abs_td)
        # Soft target update every gradient step (tau, paper Table 1).
        if "tau" in traced:  # optax.incremental_update's operations, 1 - tau from the host
            tau, keep = hparams["tau"], hparams["one_minus_tau"]
            target_params = jax.tree.map(
                lambda new, old: tau * new + keep * old, params, target_params
            )
        else:
            target_params = optax.incremental_update(params, target_params, config.tau)
        finite = finite & jnp.isfinite(loss) & jnp.all(jnp.isfinite(abs_td))
        return (params, target_params, opt_state, buffer), (loss, jnp.mean(abs_td), finite)

    def gradient_updates(carry, key, beta, hparams, num_updates: int):
        """`num_updates` `gradient_update`s in one scan, each with its own key ->
        (carry, (loss [K], mean |TD| [K], finite [K]))."""
        keys = jax.random.split(key, num_updates)
        update = lambda c, k: gradient_update(c, k, beta, hparams)  # noqa: E731
        return jax.lax.scan(update, carry, keys)

    def learn_only(state: TrainState, num_updates: int):
        """`num_updates` (static) gradient updates and nothing else: no acting, no env
        step, no replay add. The learner of `train_chunk` (the same `gradient_update`s,
        beta at `state.env_steps`), for timing it alone (`experiments.bench learner`);
        the replay buffer must already hold at least `batch_size` transitions.

        Returns (state, (loss [K], mean |TD| [K], finite [K])); `num_updates` counts them."""
        key, learn_key = jax.random.split(state.key)
        beta = beta_at(state.hparams, state.env_steps)
        carry = (state.params, state.target_params, state.opt_state, state.replay)
        (params, target_params, opt_state, buffer), stats = gradient_updates(
            carry, learn_key, beta, state.hparams, num_updates
        )
        state = state._replace(
            params=params,
            target_params=target_params,
            opt_state=opt_state,
            replay=buffer,
            key=key,
            num_updates=state.num_updates + num_updates,
        )
        return state, stats

    # One iteration in four named steps: act, store, learn, record.

    def act(state: TrainState, explore_key: jax.Array, action_key: jax.Array):
        """Epsilon-greedy actions in all envs and one env step -> (env_state, action, eps)."""
        obs = state.env_state.obs  # [E, O]
        epsilon = epsilon_at(state.hparams, state.env_steps)
        greedy = greedy_action(state.params, obs)
        random_action = jax.random.randint(action_key, (num_envs,), 0, num_actions, jnp.int32)
        explore = jax.random.uniform(explore_key, (num_envs,)) < epsilon
        action = jnp.where(explore, random_action, greedy)
        return env_step(state.env_state, action), action, epsilon

    def store(state: TrainState, env_state, action):
        """The step into the n-step accumulator, and its emitted transitions into replay.

        A time-out bootstraps from `info["last_obs"]`; a termination does not."""
        done = env_state.done > 0
        truncated = env_state.info["truncation"] > 0
        reward = env_state.reward.astype(jnp.float32)
        nstep, transition, valid = returns.nstep_push(
            state.nstep,
            state.env_state.obs,
            action,
            reward,
            done & ~truncated,
            truncated,
            env_state.info["last_obs"],
            state.hparams["gamma"] if "gamma" in traced else config.gamma,
        )
        # `valid` is all-or-nothing: only the first n - 1 pushes are incomplete.
        buffer = jax.lax.cond(
            valid[0], lambda b: replay.add(b, transition), lambda b: b, state.replay
        )
        return nstep, buffer

    def learn(state: TrainState, buffer, beta, key: jax.Array):
        """`updates_per_iteration` gradient updates once replay holds enough transitions.

        Returns ((params, target_params, opt_state, buffer), loss sum, |TD| sum, all
        finite, number of updates)."""
        carry = (state.params, state.target_params, state.opt_state, buffer)
        num_updates = config.updates_per_iteration
        zero = jnp.zeros((), jnp.float32)
        if num_updates == 0:
            return carry, zero, zero, jnp.ones((), bool), jnp.zeros((), jnp.int32)

        def run(carry):
            carry, (loss, abs_td, finite) = gradient_updates(
                carry, key, beta, state.hparams, num_updates
            )
            return carry, jnp.sum(loss), jnp.sum(abs_td), jnp.all(finite), num_updates

        def skip(carry):
            return carry, zero, zero, jnp.ones((), bool), 0

        ready = buffer.size >= max(config.learning_starts, batch_size)
        carry, loss_sum, abs_td_sum, finite, count = jax.lax.cond(ready, run, skip, carry)
        return carry, loss_sum, abs_td_sum, finite, jnp.asarray(count, jnp.int32)

    def record(state: TrainState, env_state):
        """The episode bookkeeping: returns and lengths so far, and this step's records."""
        done = env_state.done > 0
        episode_return = state.episode_return + task_reward(env_state.reward, env_state.metrics)
        episode_length = state.episode_length + 1
        outcome = outcome_code(env_state.metrics)
        records = EpisodeRecords(done, episode_return, episode_length, outcome)
        return (
            records,
            jnp.where(done, 0.0, episode_return),
            jnp.where(done, 0, episode_length),
        )

    def iteration(state: TrainState, _):
        key, explore_key, action_key, learn_key = jax.random.split(state.key, 4)
        env_state, action, epsilon = act(state, explore_key, action_key)
        nstep, buffer = store(state, env_state, action)
        env_steps = state.env_steps + num_envs
        beta = beta_at(state.hparams, env_steps)
        (params, target_params, opt_state, buffer), loss_sum, abs_td_sum, finite, count = learn(
            state, buffer, beta, learn_key
        )
        records, episode_return, episode_length = record(state, env_state)
        new_state = TrainState(
            params=params,
            target_params=target_params,
            opt_state=opt_state,
            replay=buffer,
            nstep=nstep,
            env_state=env_state,
            key=key,
            env_steps=env_steps,
            num_updates=state.num_updates + count,
            episode_return=episode_return,
            episode_length=episode_length,
            hparams=state.hparams,
        )
        return new_state, (records, (loss_sum, abs_td_sum, count, finite, epsilon, beta))

    def train_chunk(state: TrainState):
        """`iterations_per_chunk` iterations in one scan -> (state, metrics, records)."""
        state, (records, stats) = jax.lax.scan(
            iteration, state, None, length=config.iterations_per_chunk
        )
        loss_sum, abs_td_sum, count, finite, epsilon, beta = stats
        metrics = ChunkMetrics(
            env_steps=state.env_steps,
            num_updates=state.num_updates,
            **episode_totals(records),
            loss_sum=jnp.sum(loss_sum),
            abs_td_sum=jnp.sum(abs_td_sum),
            updates=jnp.sum(count).astype(jnp.int32),
            epsilon=epsilon[-1],
            beta=beta[-1],
            nonfinite=~jnp.all(finite),
        )
        return state, metrics, records

    return Agent(
        config=config,
        init=init,
        train_chunk=train_chunk,
        greedy_action=greedy_action,
        action_values=q_values,
        output_name="q_values",
        learn_only=learn_only,
    )
