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
The config (`DQNConfig`, `preset`, `TRACEABLE_FIELDS`, `traced_values`) lives in
`nddqn_jax.agents.dqn_config` and the returned `Agent` and `ChunkMetrics` in
`nddqn_jax.agents.agent`; this module holds the learner itself (the training state,
schedules, targets and `make_train`) and re-exports the config's names.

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
`["timeout"]` per step. Every env registered in `envs` satisfies it. A fleet (K robots
per env, `envs.mjx.fleet`) trains as `num_envs` single-robot rows, K per fleet env,
with one set of parameters for all robots (`nddqn_jax.fleet_rows`).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from nddqn_jax import (
    fleet_rows,
    losses,
    networks,
    replay,
    returns,
    shield,
    shield_training,
    teacher,
)
from nddqn_jax.agents.agent import Agent, ChunkMetrics
from nddqn_jax.agents.dqn_config import TRACEABLE_FIELDS, DQNConfig, preset, traced_values
from nddqn_jax.episodes import EpisodeRecords, episode_totals, outcome_code, task_reward

__all__ = [
    # defined here
    "TrainState",
    "epsilon_schedule",
    "beta_schedule",
    "make_optimizer",
    "td_targets",
    "replay_config",
    "make_train",
    # the config's names, re-exported from `nddqn_jax.agents.dqn_config` (`dqn.preset`,
    # `dqn.DQNConfig`, ... are what the experiments and tests call)
    "DQNConfig",
    "preset",
    "TRACEABLE_FIELDS",
    "traced_values",
]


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
    # The label ring (`nddqn_jax.teacher`) of the teacher (`teacher_weight > 0`) or of
    # the safety layer (`shield_weight > 0`); empty (no leaves) otherwise.
    labels: Any = ()
    # The training safety layer's previous scan and action per env
    # (`nddqn_jax.shield_training`, with `config.shielded`); empty otherwise.
    shield_memory: Any = ()


def epsilon_schedule(config: DQNConfig) -> optax.Schedule:
    """Linear epsilon from `epsilon_start` to `epsilon_end` over `epsilon_decay_steps`."""
    return optax.linear_schedule(
        config.epsilon_start, config.epsilon_end, max(config.epsilon_decay_steps, 1)
    )


def beta_schedule(config: DQNConfig) -> optax.Schedule:
    """Linear importance-sampling exponent from `beta0` to `beta_final` over `beta_steps`."""
    return optax.linear_schedule(config.beta0, config.beta_final, max(config.beta_steps, 1))


def make_optimizer(config: DQNConfig) -> optax.GradientTransformation:
    """Adam (paper Table 1), optionally after global-norm gradient clipping; its rate
    constant, or annealed linearly to `learning_rate_end` (`learning_rate_schedule`)."""
    return _optimizer(learning_rate_schedule(config), config.max_grad_norm)


def learning_rate_schedule(config: DQNConfig) -> float | optax.Schedule:
    """Adam's rate per gradient update: `learning_rate`, or with `learning_rate_end` a
    linear anneal to it over `learning_rate_decay_updates`. A long run's late updates
    then refine the policy rather than keep moving it at the early rate."""
    if config.learning_rate_end is None:
        return config.learning_rate
    return optax.linear_schedule(
        config.learning_rate, config.learning_rate_end, config.learning_rate_decay_updates
    )


def _optimizer(learning_rate, max_grad_norm) -> optax.GradientTransformation:
    """`make_optimizer`'s chain for values that may be traced ([] f32 arrays)."""
    adam = optax.adam(learning_rate)
    if max_grad_norm is None:
        return adam
    return optax.chain(optax.clip_by_global_norm(max_grad_norm), adam)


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
    if trace_opt and config.learning_rate_end is not None:
        raise ValueError(
            "a sweep over learning_rate or max_grad_norm keeps a constant rate: "
            "learning_rate_end must be None"
        )
    num_envs = config.num_envs
    obs_size = int(env.observation_size)
    num_actions = int(env.action_size)
    q_net = networks.make_q_network(
        obs_size,
        num_actions,
        networks.MLPConfig(hidden_sizes=config.hidden_sizes),
        dueling=config.dueling,
    )
    optimizer = make_optimizer(config)
    buffer_config = replay_config(config)
    epsilon_fn = epsilon_schedule(config)
    beta_fn = beta_schedule(config)
    batch_size = config.batch_size
    # A fleet's robots are rows of their own (`nddqn_jax.fleet_rows`): shared parameters.
    env_reset, env_step = fleet_rows.batched(env, num_envs)
    teaching = config.teacher_weight > 0
    if teaching and fleet_rows.is_fleet(env):
        raise ValueError("the teacher (teacher_weight > 0) plans for one robot, not a fleet")
    labeller = (
        teacher.make_labeller(env, config.teacher_envs, config.teacher_horizon)
        if teaching
        else None
    )
    shielding = config.shielded
    if shielding and fleet_rows.is_fleet(env):
        raise ValueError("the training safety layer (shield_*) is built for one robot, not a fleet")
    if shielding and not hasattr(getattr(env, "config", None), "robot"):
        raise ValueError("the training safety layer (shield_*) needs an env with range sensors")
    shield_tables = (
        shield.make_tables(env.config.robot, shield.tracking_config(config.shield_speed))
        if shielding
        else None
    )
    # The margin loss over a label ring: the teacher's or the safety layer's labels.
    label_weight = config.teacher_weight if teaching else config.shield_weight
    with_labels = label_weight > 0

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
            labels=(
                teacher.init_buffer(config.teacher_capacity, config.teacher_batch, obs_size)
                if with_labels
                else ()
            ),
            shield_memory=(
                shield_training.empty_memory(num_envs, shield_tables.num_sensors)
                if shielding
                else ()
            ),
        )

    def q_values(params, obs):
        return q_net.apply_fn(params, obs)

    def greedy_action(params, obs):
        """obs [..., O] f32 -> [...] i32, the argmax action."""
        return jnp.argmax(q_net.apply_fn(params, obs), axis=-1).astype(jnp.int32)

    def loss_fn(params, batch: returns.Transition, weights, target, labels=None):
        # Only the Q(s_t) pass is differentiated: forwarding next_obs through the
        # online net inside the gradient (even under stop_gradient, as one concatenated
        # batch) makes the backward matmuls run over 2B rows instead of B, about 40 %
        # more FLOPs per update for nothing.
        q_tm1 = q_net.apply_fn(params, batch.obs)
        loss, abs_td = losses.td_loss(
            q_tm1, batch.action, target, weights, config.loss, config.huber_delta
        )
        if labels is not None:  # the teacher's labels: DQfD's margin loss beside the TD loss
            q_labels = q_net.apply_fn(params, labels.obs)
            margin = teacher.margin_loss(
                q_labels, labels.action, labels.mask, config.teacher_margin
            )
            loss = loss + label_weight * margin
        return loss, (abs_td, jnp.all(jnp.isfinite(q_tm1)))

    def bootstrap_targets(params, target_params, batch: returns.Transition):
        """[B] TD targets from next_obs (no gradient) and whether they are finite."""
        q_next_target = q_net.apply_fn(target_params, batch.next_obs)
        q_next_online = q_net.apply_fn(params, batch.next_obs) if config.double else None
        target = td_targets(config, q_next_target, q_next_online, batch.reward, batch.discount)
        return target, jnp.all(jnp.isfinite(q_next_target))

    def gradient_update(carry, key, beta, hparams, label_buffer=()):
        """One sampled batch: TD loss (and the teacher's margin loss over a batch of
        `label_buffer`, when teaching), Adam step, new priorities, soft target update."""
        params, target_params, opt_state, buffer = carry
        labels = None
        if with_labels:
            key, label_key = jax.random.split(key)
            labels = teacher.sample(label_buffer, label_key, config.teacher_batch)
        batch, indices, weights = replay.sample(buffer, key, batch_size, beta)
        target, target_finite = bootstrap_targets(params, target_params, batch)
        (loss, (abs_td, finite)), grads = jax.value_and_grad(loss_fn, has_aux=True)(
            params, batch, weights, target, labels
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

    def gradient_updates(carry, key, beta, hparams, num_updates: int, label_buffer=()):
        """`num_updates` `gradient_update`s in one scan, each with its own key ->
        (carry, (loss [K], mean |TD| [K], finite [K]))."""
        keys = jax.random.split(key, num_updates)
        update = lambda c, k: gradient_update(c, k, beta, hparams, label_buffer)  # noqa: E731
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
            carry, learn_key, beta, state.hparams, num_updates, state.labels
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
        """Epsilon-greedy actions in all envs (through the safety layer when it acts)
        and one env step -> (env_state, action, eps, layer), where layer is the
        safety layer's `shield_training.Step` (None without it)."""
        obs = state.env_state.obs  # [E, O]
        epsilon = epsilon_at(state.hparams, state.env_steps)
        q = q_net.apply_fn(state.params, obs)
        greedy = jnp.argmax(q, axis=-1).astype(jnp.int32)
        random_action = jax.random.randint(action_key, (num_envs,), 0, num_actions, jnp.int32)
        explore = jax.random.uniform(explore_key, (num_envs,)) < epsilon
        action = jnp.where(explore, random_action, greedy)
        layer = None
        if shielding:
            layer = shield_training.step(
                q, obs, action, state.shield_memory, shield_tables, config.shield_envs
            )
            if config.shield_act:
                action = layer.action
            else:  # labels only: nothing was replaced
                layer = layer._replace(action=action, fired=jnp.zeros_like(layer.fired))
        return env_step(state.env_state, action), action, epsilon, layer

    def store(state: TrainState, env_state, action, layer=None):
        """The step into the n-step accumulator, and its emitted transitions into replay.

        A time-out bootstraps from `info["last_obs"]`; a termination does not. A step
        whose proposal the safety layer replaced stores `shield_penalty` more reward."""
        done = env_state.done > 0
        truncated = env_state.info["truncation"] > 0
        reward = env_state.reward.astype(jnp.float32)
        if layer is not None and config.shield_penalty != 0:
            reward = reward + config.shield_penalty * layer.fired.astype(jnp.float32)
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

    def learn(state: TrainState, buffer, beta, key: jax.Array, label_buffer=()):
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
                carry, key, beta, state.hparams, num_updates, label_buffer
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

    def label(state: TrainState):
        """The teacher's labels of this iteration's states into their ring (teaching only)."""
        if not teaching:
            return state.labels
        return replay.add(state.labels, labeller(state.env_state, state.env_state.obs))

    def iteration(state: TrainState, _):
        key, explore_key, action_key, learn_key = jax.random.split(state.key, 4)
        label_buffer = label(state)
        env_state, action, epsilon, layer = act(state, explore_key, action_key)
        nstep, buffer = store(state, env_state, action, layer)
        shield_memory = state.shield_memory
        if layer is not None:
            shield_memory = shield_training.next_memory(
                state.env_state.obs, action, env_state.done > 0, shield_tables.num_sensors
            )
            if with_labels:
                label_buffer = replay.add(label_buffer, layer.labels)
        env_steps = state.env_steps + num_envs
        beta = beta_at(state.hparams, env_steps)
        (params, target_params, opt_state, buffer), loss_sum, abs_td_sum, finite, count = learn(
            state, buffer, beta, learn_key, label_buffer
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
            labels=label_buffer,
            shield_memory=shield_memory,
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
