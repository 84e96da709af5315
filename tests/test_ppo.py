"""PPO: GAE against slow references, the losses by hand, the agent's wiring and learning."""

from __future__ import annotations

import dataclasses
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import rlax
from brax.envs.base import State

import envs
from nddqn_jax import episodes, networks, train
from nddqn_jax.agents import agent as agent_types
from nddqn_jax.agents import ppo, ppo_math
from nddqn_jax.evaluate import make_evaluate

# ---------------------------------------------------------------------------
# Slow references
# ---------------------------------------------------------------------------


def reference_gae(reward, value, next_value, last_obs_value, terminated, truncated, gamma, lam):
    """Advantages by the forward definition, one env: A_t = sum_k (gamma lam)^k delta_{t+k}.

    The sum runs to the end of t's episode (the first step that ends it, inclusive)
    or to the end of the rollout. `next_value[t]` is V of the observation after step
    t as the env returned it (after an episode end: the reset observation, which
    must not be used); `last_obs_value[t]` is V of the true last observation.
    """
    steps = len(reward)
    delta = np.zeros(steps)
    for t in range(steps):
        if terminated[t]:
            bootstrap = 0.0
        elif truncated[t]:
            bootstrap = last_obs_value[t]
        else:
            bootstrap = next_value[t]
        delta[t] = reward[t] + gamma * bootstrap - value[t]
    advantages = np.zeros(steps)
    for t in range(steps):
        total, weight = 0.0, 1.0
        for j in range(t, steps):
            total += weight * delta[j]
            if terminated[j] or truncated[j]:
                break
            weight *= gamma * lam
        advantages[t] = total
    return advantages


def random_rollout(seed: int, steps: int = 40, num_envs: int = 3):
    """A rollout with random terminations and time-outs, [T, E] numpy arrays."""
    rng = np.random.default_rng(seed)
    u = rng.random((steps, num_envs))
    terminated = u < 0.1
    truncated = (u >= 0.1) & (u < 0.2)
    value = rng.normal(size=(steps + 1, num_envs))  # V of obs_0..obs_T as returned
    return dict(
        reward=rng.normal(size=(steps, num_envs)),
        value=value[:-1],
        final_value=value[-1],
        next_value=value[1:],
        # Far from every reset value, so bootstrapping from the wrong one shows.
        last_obs_value=rng.normal(size=(steps, num_envs)) + 10.0,
        terminated=terminated,
        truncated=truncated,
    )


def as_rollout(data) -> ppo_math.Rollout:
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    steps, num_envs = data["reward"].shape
    zeros = jnp.zeros((steps, num_envs), jnp.float32)
    return ppo_math.Rollout(
        obs=zeros[..., None],
        action=jnp.zeros((steps, num_envs), jnp.int32),
        log_prob=zeros,
        value=f32(data["value"]),
        reward=f32(data["reward"]),
        terminated=jnp.asarray(data["terminated"]),
        done=jnp.asarray(data["terminated"] | data["truncated"]),
        last_obs=zeros[..., None],
    )


# ---------------------------------------------------------------------------
# GAE
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("jit", [False, True])
def test_rollout_advantages_match_slow_reference(seed, jit):
    data = random_rollout(seed)
    assert data["truncated"].any() and data["terminated"].any()
    gamma, lam, scale = 0.95, 0.9, 0.5
    fn = lambda r, lv, fv: ppo_math.rollout_advantages(r, lv, fv, gamma, lam, scale)
    fn = jax.jit(fn) if jit else fn
    advantages, targets = fn(
        as_rollout(data),
        jnp.asarray(data["last_obs_value"], jnp.float32),
        jnp.asarray(data["final_value"], jnp.float32),
    )
    for e in range(data["reward"].shape[1]):
        expected = reference_gae(
            scale * data["reward"][:, e],
            data["value"][:, e],
            data["next_value"][:, e],
            data["last_obs_value"][:, e],
            data["terminated"][:, e],
            data["truncated"][:, e],
            gamma,
            lam,
        )
        np.testing.assert_allclose(np.asarray(advantages[:, e]), expected, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(
        np.asarray(targets), np.asarray(advantages) + data["value"], rtol=1e-6, atol=1e-6
    )


def test_gae_matches_rlax_without_timeouts():
    # With only terminations, GAE is rlax's truncated GAE with discount 0 at the ends.
    data = random_rollout(5, steps=50, num_envs=4)
    terminated = data["terminated"] | data["truncated"]
    gamma, lam = 0.99, 0.95
    got = ppo_math.gae_advantages(
        jnp.asarray(data["reward"], jnp.float32),
        jnp.asarray(data["value"], jnp.float32),
        jnp.asarray(data["next_value"], jnp.float32),
        jnp.asarray(terminated),
        jnp.asarray(terminated),
        gamma,
        lam,
    )
    values = np.concatenate([data["value"], data["final_value"][None]], axis=0)
    discount = gamma * (1.0 - terminated)
    for e in range(4):
        expected = rlax.truncated_generalized_advantage_estimation(
            jnp.asarray(data["reward"][:, e], jnp.float32),
            jnp.asarray(discount[:, e], jnp.float32),
            lam,
            jnp.asarray(values[:, e], jnp.float32),
        )
        np.testing.assert_allclose(np.asarray(got[:, e]), np.asarray(expected), atol=1e-4)


def test_gae_hand_case_timeout_bootstraps_termination_does_not():
    # Three steps: a time-out at t=0 (true last obs worth 10), a plain step, then a
    # termination at t=2. gamma = 0.5, lambda = 1, all values 0 except as noted.
    reward = jnp.array([1.0, 2.0, 4.0])
    value = jnp.zeros(3)
    bootstrap = jnp.array([10.0, 3.0, 99.0])  # 99 must be ignored (termination)
    terminated = jnp.array([False, False, True])
    done = jnp.array([True, False, True])
    got = ppo_math.gae_advantages(reward, value, bootstrap, terminated, done, 0.5, 1.0)
    # t=2: 4; t=1: 2 + 0.5 * 3 + 0.5 * (A_2 - 0.5 * 0 ... ) = delta_1 + 0.5 * A_2
    #   delta_1 = 2 + 0.5 * 3 - 0 = 3.5, A_1 = 3.5 + 0.5 * 4 = 5.5
    # t=0: delta_0 = 1 + 0.5 * 10 = 6, and the recursion stops at the time-out.
    np.testing.assert_allclose(np.asarray(got), [6.0, 5.5, 4.0])


def test_gae_rejects_mismatched_shapes():
    x = jnp.zeros(4)
    with pytest.raises(ValueError, match="share one"):
        ppo_math.gae_advantages(x, x, jnp.zeros(3), x > 0, x > 0, 0.9, 0.9)


# ---------------------------------------------------------------------------
# Losses
# ---------------------------------------------------------------------------


def test_clipped_surrogate_hand_case_and_gradients():
    ratio = jnp.array([1.5, 0.5, 1.5, 0.5])
    advantage = jnp.array([1.0, 1.0, -1.0, -1.0])
    old_log_prob = jnp.zeros(4)
    # min(rho A, clip(rho) A): 1.2 (clipped), 0.5, -1.5, -0.8 (clipped); mean -0.15.
    loss = ppo_math.clipped_surrogate_loss(jnp.log(ratio), old_log_prob, advantage, 0.2)
    np.testing.assert_allclose(float(loss), 0.15, rtol=1e-6)
    grad = jax.grad(ppo_math.clipped_surrogate_loss)(jnp.log(ratio), old_log_prob, advantage, 0.2)
    # Clipped terms pass no gradient; the others give d(-rho A / 4)/d log rho = -rho A / 4.
    np.testing.assert_allclose(np.asarray(grad), [0.0, -0.125, 0.375, 0.0], rtol=1e-6)


def test_value_loss_hand_cases():
    value, old, target = jnp.array([2.0, 1.2]), jnp.array([1.0, 1.0]), jnp.array([3.0, 0.0])
    # Sample 0: (2 - 3)^2 = 1 unclipped, clipped value 1.5 -> 2.25; the max wins.
    # Sample 1: inside the clip range, both are 1.44.
    clipped = ppo_math.value_loss(value, old, target, 0.5)
    np.testing.assert_allclose(float(clipped), 0.5 * (2.25 + 1.44) / 2, rtol=1e-6)
    plain = ppo_math.value_loss(value, old, target, None)
    np.testing.assert_allclose(float(plain), 0.5 * (1.0 + 1.44) / 2, rtol=1e-6)


def test_entropy_log_prob_and_normalize():
    logits = jnp.array([[0.0, 0.0, 0.0, 0.0], [100.0, 0.0, 0.0, 0.0]])
    np.testing.assert_allclose(
        np.asarray(ppo_math.categorical_entropy(logits)), [math.log(4), 0.0], atol=1e-5
    )
    log_p = ppo_math.action_log_prob(jnp.log(jnp.array([[0.1, 0.2, 0.7]])), jnp.array([2]))
    np.testing.assert_allclose(np.asarray(log_p), [math.log(0.7)], rtol=1e-6)
    x = ppo_math.normalize(jnp.array([1.0, 2.0, 3.0, 6.0]))
    np.testing.assert_allclose([float(jnp.mean(x)), float(jnp.std(x))], [0.0, 1.0], atol=1e-6)


# ---------------------------------------------------------------------------
# Config
# ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"rollout_length": 0}, "rollout_length must be an int >= 1"),
        ({"num_envs": 2.0}, "num_envs must be an int"),
        ({"update_epochs": True}, "update_epochs must be an int"),
        ({"gamma": 1.5}, r"gamma must be in \[0, 1\]"),
        ({"gae_lambda": -0.1}, r"gae_lambda must be in \[0, 1\]"),
        ({"clip_eps": 0.0}, "clip_eps must be finite and > 0"),
        ({"value_clip_eps": -1.0}, "value_clip_eps must be None or finite and > 0"),
        ({"max_grad_norm": 0.0}, "max_grad_norm must be None or"),
        ({"learning_rate": float("nan")}, "learning_rate must be finite"),
        ({"ent_coef": -0.01}, "ent_coef must be finite and >= 0"),
        ({"reward_scale": 0.0}, "reward_scale must be finite and > 0"),
        ({"lr_schedule": "cosine"}, "lr_schedule must be 'constant' or 'linear'"),
        ({"lr_schedule": "linear"}, "needs lr_decay_steps >= 1"),
        ({"num_envs": 3, "rollout_length": 5}, "must be divisible by num_minibatches"),
        ({"num_envs": 1, "rollout_length": 4, "num_minibatches": 4}, "minibatches of >= 2"),
        ({"hidden_sizes": (64, 0)}, r"hidden_sizes\[1\] must be >= 1"),
        ({"activation": "sigmoid"}, "activation must be one of"),
        ({"normalize_advantages": 1}, "normalize_advantages must be a bool"),
    ],
)
def test_config_validation(overrides, message):
    with pytest.raises(ValueError, match=message):
        ppo.PPOConfig(**overrides)


def test_config_defaults_and_dict():
    config = ppo.PPOConfig(hidden_sizes=[32, 32])
    assert config.hidden_sizes == (32, 32)
    assert config.algorithm == "ppo"
    assert config.steps_per_chunk == 16 * 128 * 2
    assert config.minibatch_size == 16 * 128 // 4
    assert config.updates_per_iteration == 16
    as_dict = config.to_dict()
    assert as_dict["gamma"] == 0.95 and as_dict["num_envs"] == 16
    assert json.loads(json.dumps(as_dict)) == as_dict  # survives checkpoint metadata
    assert ppo.PPOConfig(**as_dict) == config
    hash(config)


# ---------------------------------------------------------------------------
# The agent on a scripted env whose advantages are known
# ---------------------------------------------------------------------------

EPISODE_STEPS = 3


class ScriptedEnv:
    """Episodes of 3 steps whatever the action; even episodes time out, odd ones collide.

    obs [1] = phase + 1 with phase 0, 1, 2 inside the episode; the true last
    observation is [4], the reset observation [1]. Reward of the step into phase p is p.
    """

    observation_size = 1
    action_size = 2

    def _obs(self, phase):
        return (phase + 1).astype(jnp.float32)[None]

    def reset(self, rng):
        zero = jnp.zeros((), jnp.float32)
        phase = jnp.zeros((), jnp.int32)
        info = {
            "phase": phase,
            "episode": phase,
            "truncation": zero,
            "last_obs": self._obs(phase),
        }
        metrics = {"success": zero, "collision": zero, "timeout": zero}
        return State(None, self._obs(phase), zero, zero, metrics, info)

    def step(self, state, action):
        phase = state.info["phase"] + 1
        episode = state.info["episode"]
        ends = phase == EPISODE_STEPS
        timeout = ends & (episode % 2 == 0)
        collision = ends & (episode % 2 == 1)
        next_phase = jnp.where(ends, 0, phase)
        f32 = lambda b: b.astype(jnp.float32)
        info = {
            "phase": next_phase,
            "episode": episode + ends.astype(jnp.int32),
            "truncation": f32(timeout),
            "last_obs": self._obs(phase),
        }
        metrics = {
            "success": f32(ends & False),
            "collision": f32(collision),
            "timeout": f32(timeout),
        }
        return state.replace(
            obs=self._obs(next_phase),
            reward=f32(phase),
            done=f32(ends),
            metrics=metrics,
            info=info,
        )


def scripted_reference(num_steps: int, rollout_length: int, gamma: float, lam: float):
    """Per-rollout mean |advantage| on ScriptedEnv with V(obs) = obs, by the slow reference."""
    reward, value, next_value, last_value, terminated, truncated = ([] for _ in range(6))
    phase, episode = 0, 0
    for _ in range(num_steps):
        value.append(phase + 1.0)
        phase += 1
        ends = phase == EPISODE_STEPS
        reward.append(float(phase))
        last_value.append(phase + 1.0)
        terminated.append(ends and episode % 2 == 1)
        truncated.append(ends and episode % 2 == 0)
        if ends:
            phase, episode = 0, episode + 1
        next_value.append(phase + 1.0)
    means = []
    for start in range(0, num_steps, rollout_length):
        part = slice(start, start + rollout_length)
        advantages = reference_gae(
            *(np.asarray(x[part]) for x in (reward, value, next_value, last_value)),
            terminated[part],
            truncated[part],
            gamma,
            lam,
        )
        means.append(np.mean(np.abs(advantages)))
    return means


def _scripted_agent(**overrides):
    fields = dict(
        hidden_sizes=(),
        num_envs=2,
        rollout_length=7,  # not a multiple of the episode: rollouts end mid-episode
        update_epochs=1,
        num_minibatches=1,
        iterations_per_chunk=1,
        learning_rate=1e-12,  # keeps V(obs) = obs while training
        gamma=0.9,
        gae_lambda=0.8,
        reward_scale=1.0,
    )
    fields.update(overrides)
    agent = ppo.make_train(ppo.PPOConfig(**fields), ScriptedEnv())
    state = agent.init(jax.random.PRNGKey(0))
    # A linear critic V(obs) = obs[0].
    identity = (networks.Dense(w=jnp.ones((1, 1)), b=jnp.zeros((1,))),)
    return agent, state._replace(params=state.params._replace(critic=identity))


def test_train_chunk_bootstraps_timeouts_from_last_obs():
    agent, state = _scripted_agent()
    chunk = jax.jit(agent.train_chunk)
    expected = scripted_reference(21, 7, 0.9, 0.8)
    for k in range(3):
        state, metrics, records = chunk(state)
        # One update per chunk on the whole rollout, before which V = V_old, so the
        # critic error |target - V| is exactly the mean |advantage|.
        assert int(metrics.updates) == 1
        np.testing.assert_allclose(float(metrics.abs_td_sum), expected[k], rtol=1e-5)
        assert records.done.shape == (7, 2)
    assert int(state.env_steps) == 3 * 7 * 2
    assert int(state.num_updates) == 3


def test_train_chunk_episode_records_and_counts():
    agent, state = _scripted_agent(iterations_per_chunk=2)
    state, metrics, records = jax.jit(agent.train_chunk)(state)
    # 14 steps per env: episodes end at steps 3, 6, 9, 12 (time-out, collision, ...).
    done = np.asarray(records.done)
    assert done.shape == (14, 2)
    np.testing.assert_array_equal(np.nonzero(done[:, 0])[0], [2, 5, 8, 11])
    np.testing.assert_array_equal(np.asarray(records.outcome)[[2, 5, 8, 11], 0], [2, 1, 2, 1])
    np.testing.assert_allclose(np.asarray(records.episode_return)[done], 6.0)
    np.testing.assert_array_equal(np.asarray(records.length)[done], 3)
    assert int(metrics.episodes) == 8
    assert (int(metrics.timeouts), int(metrics.collisions), int(metrics.successes)) == (4, 4, 0)
    assert float(metrics.return_sum) == 48.0 and int(metrics.length_sum) == 24
    assert int(metrics.env_steps) == 28 and int(metrics.updates) == 2
    # PPO has neither schedule: NaN, not a number that reads like one.
    assert np.isnan(float(metrics.epsilon)) and np.isnan(float(metrics.beta))
    assert not bool(metrics.nonfinite)
    # The running episode carries over: 2 steps into the fifth one.
    np.testing.assert_array_equal(np.asarray(state.episode_length), [2, 2])


def test_nonfinite_params_are_flagged():
    agent, state = _scripted_agent()
    actor = state.params.actor
    bad = (actor[0]._replace(b=jnp.full_like(actor[0].b, jnp.nan)),)
    state = state._replace(params=state.params._replace(actor=bad))
    _, metrics, _ = jax.jit(agent.train_chunk)(state)
    assert bool(metrics.nonfinite)


def test_linear_schedule_reaches_zero():
    # Anneal over exactly one iteration: the second iteration's updates use lr 0.
    agent, state = _scripted_agent(
        learning_rate=1e-2, lr_schedule="linear", lr_decay_steps=14, update_epochs=2
    )
    chunk = jax.jit(agent.train_chunk)
    state, _, _ = chunk(state)
    moved = state.params
    state, _, _ = chunk(state)
    leaves = zip(
        jax.tree_util.tree_leaves(moved), jax.tree_util.tree_leaves(state.params), strict=True
    )
    for a, b in leaves:
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    fresh = _scripted_agent(learning_rate=1e-2)[1].params
    assert not np.allclose(np.asarray(fresh.actor[0].w), np.asarray(moved.actor[0].w))


# ---------------------------------------------------------------------------
# The agent on grid10: tracing, seeds, the host loop, learning
# ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def grid10():
    return envs.make("grid10")


def _small_config(**overrides) -> ppo.PPOConfig:
    fields = dict(
        hidden_sizes=(32,), num_envs=4, rollout_length=16, num_minibatches=2, update_epochs=2
    )
    fields.update(overrides)
    return ppo.PPOConfig(**fields)


def test_agent_shapes_and_train_chunk_traces_once(grid10, trace_counter):
    agent = ppo.make_train(_small_config(), grid10)
    assert isinstance(agent, agent_types.Agent)
    state = jax.jit(agent.init)(jax.random.PRNGKey(0))
    assert state.env_steps.dtype == jnp.int32 and state.num_updates.dtype == jnp.int32
    obs = state.env_state.obs
    assert agent.greedy_action(state.params, obs).shape == (4,)
    assert agent.greedy_action(state.params, obs).dtype == jnp.int32
    assert agent.action_values(state.params, obs).shape == (4, grid10.action_size)
    assert agent.output_name == "logits"
    # The policy starts close to uniform (scaled-down output layer).
    logits = agent.action_values(state.params, obs)
    assert float(jnp.max(jnp.abs(logits))) < 0.1
    chunk, counter = trace_counter(agent.train_chunk)
    for _ in range(3):
        state, metrics, records = chunk(state)
    assert counter.count == 1
    assert isinstance(metrics, agent_types.ChunkMetrics)
    assert isinstance(records, episodes.EpisodeRecords)
    assert records.done.shape == (2 * 16, 4)
    assert int(metrics.env_steps) == 3 * 2 * 16 * 4
    assert int(metrics.num_updates) == 3 * 2 * 2 * 2
    assert np.isfinite(float(metrics.loss_sum)) and not bool(metrics.nonfinite)


def test_seeds_differ_under_vmap_and_match_single_runs():
    # The scripted env compiles in a fraction of grid10's time; what differs between
    # seeds here is the networks' initialisation and the sampled actions.
    config = dataclasses.replace(_scripted_agent()[0].config, hidden_sizes=(8,))
    agent = ppo.make_train(dataclasses.replace(config, learning_rate=1e-3), ScriptedEnv())
    keys = train.seed_keys(3, 2)
    state, metrics, _ = jax.jit(jax.vmap(agent.train_chunk))(jax.jit(jax.vmap(agent.init))(keys))
    for layer in (*state.params.actor, *state.params.critic):
        assert not np.allclose(np.asarray(layer.w)[0], np.asarray(layer.w)[1])
    assert not np.array_equal(np.asarray(state.key)[0], np.asarray(state.key)[1])
    single, single_metrics, _ = jax.jit(agent.train_chunk)(jax.jit(agent.init)(keys[1]))
    for a, b in zip(
        jax.tree_util.tree_leaves(single.params),
        jax.tree_util.tree_leaves(state.params),
        strict=True,
    ):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b)[1], rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(
        float(single_metrics.loss_sum), float(metrics.loss_sum[1]), rtol=1e-4, atol=1e-6
    )


def test_host_loop_runs_ppo_and_resumes(grid10, tmp_path):
    # rollout_length = 1 makes a chunk num_envs * iterations_per_chunk env steps, the
    # count train.py uses today, so the chunk arithmetic is right whatever it uses.
    config = _small_config(rollout_length=1, num_minibatches=2, iterations_per_chunk=2)
    agent = ppo.make_train(config, grid10)
    steps = 3 * config.steps_per_chunk
    run = lambda out, total, resume=False: train.run(
        agent,
        train.RunConfig(total_env_steps=total, num_seeds=2, seed=0, stop_at_threshold=False),
        out,
        resume=resume,
        progress=False,
    )
    whole = run(tmp_path / "whole", steps)
    assert whole.chunks == 3
    assert (tmp_path / "whole" / "metrics.csv").exists()
    np.testing.assert_array_equal(np.asarray(whole.state.env_steps), [steps, steps])
    run(tmp_path / "split", config.steps_per_chunk)
    resumed = run(tmp_path / "split", steps, resume=True)
    for a, b in zip(
        jax.tree_util.tree_leaves(whole.state),
        jax.tree_util.tree_leaves(resumed.state),
        strict=True,
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # Evaluation reads `state.params` exactly as for the DQN family.
    evaluate = make_evaluate(grid10, agent.greedy_action, 2, 5)
    result = jax.jit(jax.vmap(evaluate))(whole.state.params, train.seed_keys(9, 2))
    assert result.outcome.shape == (2, 2)


# Budget of the learning test, in chunks of 2 x 128 steps x 16 envs = 4096 env steps.
# On a loaded 2-core CPU seed 0 first reaches greedy success at chunk 21 (~86k env
# steps) and keeps it; the run stops once two evaluations in a row succeed, so the
# budget is margin, not cost (compiling dominates the test's time).
LEARNING_CHUNKS = 40


def test_ppo_learns_grid10(grid10):
    config = ppo.PPOConfig(hidden_sizes=(64, 64))
    agent = ppo.make_train(config, grid10)
    state = jax.jit(agent.init)(jax.random.PRNGKey(0))
    evaluate = jax.jit(make_evaluate(grid10, agent.greedy_action, 8, 801))
    before = evaluate(state.params, jax.random.PRNGKey(1))
    assert float(jnp.mean(before.outcome == 0)) == 0.0
    chunk = jax.jit(agent.train_chunk)
    success_rates, greedy = [], []
    while len(greedy) < LEARNING_CHUNKS and greedy[-2:] != [1.0, 1.0]:
        state, metrics, _ = chunk(state)
        assert not bool(metrics.nonfinite)
        success_rates.append(int(metrics.successes) / max(int(metrics.episodes), 1))
        after = evaluate(state.params, jax.random.PRNGKey(1))
        greedy.append(float(jnp.mean(after.outcome == 0)))
    # The committed map and start are fixed, so the 8 greedy episodes agree: success
    # is all or nothing; its path is near the 14-step optimum of the map.
    assert greedy[-2:] == [1.0, 1.0], f"greedy success {greedy}, train {success_rates}"
    assert int(jnp.max(after.length)) <= 2 * grid10.fewest_steps
    # The stochastic policy has started to succeed too, not only its mode.
    assert success_rates[0] < 0.1 and success_rates[-1] >= 0.25, success_rates


def test_config_is_a_frozen_dataclass():
    config = ppo.PPOConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.gamma = 0.5  # type: ignore[misc]


def test_the_experiments_train_ppo_at_their_own_discount():
    from experiments import common, defaults

    config = common.agent_config(defaults.E1, "ppo", total_steps=100_000, num_envs=16)
    assert config.gamma == defaults.PPO_GAMMA == 0.99
    # The env is then built with the same discount for its shaping (experiments.pipeline).
    ppo.make_train(config, envs.make("grid10", shaping_gamma=config.gamma))
