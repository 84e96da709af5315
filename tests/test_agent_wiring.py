"""The DQN agent's wiring, observed from outside and checked against numpy.

`tests/test_losses.py` and `tests/test_returns.py` check the pieces (targets, TD
loss, the n-step accumulator); these tests check that `agents/dqn.py` connects them
as documented. Every expected value is recomputed here from the state *before* the
call (numpy forward passes, a textbook n-step loop over a script, the closed-form
schedules), never by calling the agent's own target or accumulator code:

* one gradient update on a hand-filled replay: the new priorities are
  `(|r + d Q_t(s', argmax_a Q_o(s', a)) - Q_o(s, a)| + eps)^alpha` (Double DQN) or
  with `max_a Q_t(s', a)` (the -DQL switch); the loss and mean |delta| metrics; the
  first Adam step; the soft target update `tau online + (1 - tau) target`;
* a scripted env whose rewards, ends and time-outs are known: the n-step transitions
  in replay (time-outs bootstrap from `info["last_obs"]` with gamma^k, collisions and
  successes with discount 0), the episode records, and the epsilon and beta
  schedules together with the greedy actions once epsilon reaches 0.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import State

from nddqn_jax import replay, returns, sum_tree
from nddqn_jax.agents import dqn

# ---------------------------------------------------------------------------
# A scripted brax-style env
# ---------------------------------------------------------------------------

# Episode kinds, cycled: (length in steps, outcome code: 0 success, 1 collision,
# 2 time-out). Every kind appears inside one n = 3 window and at its edges.
KINDS = ((4, 2), (2, 1), (3, 0), (1, 2), (2, 1))
NUM_KINDS = len(KINDS)


def _reward(kind: int, phase: int) -> float:
    """Reward of the step into `phase` (1, 2, ...) of an episode of `kind`."""
    return phase + 10.0 * kind


class ScriptedEnv:
    """Episodes follow `KINDS` whatever the action; env k starts at a random kind.

    obs [3] = (kind, phase, 1) with phase 0 at the start of an episode; after the step
    that ends an episode `obs` is the next episode's first observation and
    `info["last_obs"]` the true last one, (kind, length, 1).
    """

    observation_size = 3
    action_size = 4

    def __init__(self):
        self.lengths = jnp.asarray([k[0] for k in KINDS], jnp.int32)
        self.outcomes = jnp.asarray([k[1] for k in KINDS], jnp.int32)

    @staticmethod
    def _obs(kind, phase):
        return jnp.stack([kind, phase, jnp.ones_like(kind)]).astype(jnp.float32)

    def reset(self, rng):
        zero = jnp.zeros((), jnp.float32)
        episode = jax.random.randint(rng, (), 0, NUM_KINDS, jnp.int32)
        phase = jnp.zeros((), jnp.int32)
        obs = self._obs(episode % NUM_KINDS, phase)
        info = {"phase": phase, "episode": episode, "truncation": zero, "last_obs": obs}
        metrics = {"success": zero, "collision": zero, "timeout": zero}
        return State(None, obs, zero, zero, metrics, info)

    def step(self, state, action):
        del action
        phase = state.info["phase"] + 1
        episode = state.info["episode"]
        kind = episode % NUM_KINDS
        ends = phase == self.lengths[kind]
        outcome = self.outcomes[kind]
        f32 = lambda b: b.astype(jnp.float32)
        next_episode = episode + ends.astype(jnp.int32)
        next_phase = jnp.where(ends, 0, phase)
        info = {
            "phase": next_phase,
            "episode": next_episode,
            "truncation": f32(ends & (outcome == 2)),
            "last_obs": self._obs(kind, phase),
        }
        metrics = {
            "success": f32(ends & (outcome == 0)),
            "collision": f32(ends & (outcome == 1)),
            "timeout": f32(ends & (outcome == 2)),
        }
        return state.replace(
            obs=self._obs(next_episode % NUM_KINDS, next_phase),
            reward=f32(phase) + 10.0 * f32(kind),
            done=f32(ends),
            metrics=metrics,
            info=info,
        )


def script(first_episode: int, num_steps: int):
    """The env's stream for one env, by hand: a list of per-step dicts."""
    steps = []
    episode, phase = first_episode, 0
    for _ in range(num_steps):
        kind = episode % NUM_KINDS
        length, outcome = KINDS[kind]
        obs = np.array([kind, phase, 1.0], np.float32)
        phase += 1
        ends = phase == length
        true_next = np.array([kind, phase, 1.0], np.float32)
        steps.append(
            dict(
                obs=obs,
                reward=_reward(kind, phase),
                terminated=ends and outcome != 2,
                truncated=ends and outcome == 2,
                outcome=outcome if ends else None,
                true_next=true_next,
            )
        )
        if ends:
            episode, phase = episode + 1, 0
    return steps


def textbook_nstep(steps, n: int, gamma: float):
    """(obs, reward, discount, next_obs) of the n-step transition from every step
    that has n steps after it: the sum stops after the first step that ends the
    episode; a termination gives discount 0, otherwise gamma^k with k the steps summed
    and the bootstrap observation the true one after the k-th step."""
    out = []
    for start in range(len(steps) - n + 1):
        total, k = 0.0, 0
        while True:
            step = steps[start + k]
            total += gamma**k * step["reward"]
            k += 1
            if step["terminated"]:
                discount = 0.0
                break
            if step["truncated"] or k == n:
                discount = gamma**k
                break
        out.append((steps[start]["obs"], total, discount, steps[start + k - 1]["true_next"]))
    return out


# ---------------------------------------------------------------------------
# Numpy references of the network
# ---------------------------------------------------------------------------


def np_q(params, obs):
    """The Q-network by hand: ReLU after every layer but the last."""
    x = np.asarray(obs, np.float64)
    for layer in params[:-1]:
        x = np.maximum(x @ np.asarray(layer.w, np.float64) + np.asarray(layer.b), 0.0)
    last = params[-1]
    return x @ np.asarray(last.w, np.float64) + np.asarray(last.b)


def _leaves(tree):
    return [np.asarray(x, np.float64) for x in jax.tree_util.tree_leaves(tree)]


# ---------------------------------------------------------------------------
# One gradient update on a hand-filled replay
# ---------------------------------------------------------------------------

BATCH = 16
TAU = 0.1  # 1 - tau = 0.9 is far from tau: a swapped soft update shows
ALPHA = 0.6
PRIORITY_EPS = 0.05
LEARNING_RATE = 1e-3


def _hand_filled(preset: str):
    """The agent, its state with a full replay of random transitions at priority 1
    and a target network independent of the online one, and the transitions."""
    config = dqn.preset(
        preset,
        num_envs=1,
        iterations_per_chunk=1,
        updates_per_iteration=1,
        learning_starts=0,
        batch_size=BATCH,
        capacity=BATCH,  # B = N equal priorities: stratified sampling draws each slot once
        hidden_sizes=(16,),
        tau=TAU,
        alpha=ALPHA,
        priority_eps=PRIORITY_EPS,
        learning_rate=LEARNING_RATE,
    )
    assert config.n_step == 3  # the first iteration emits no transition: replay stays ours
    env = ScriptedEnv()
    agent = dqn.make_train(config, env)
    state = agent.init(jax.random.PRNGKey(0))
    rng = np.random.default_rng(7)
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    transitions = returns.Transition(
        obs=f32(rng.normal(size=(BATCH, 3))),
        action=jnp.asarray(rng.integers(0, env.action_size, BATCH), jnp.int32),
        reward=f32(rng.normal(size=BATCH)),
        discount=f32(rng.choice([0.0, 0.95, 0.95**2, 0.95**3], BATCH)),
        next_obs=f32(rng.normal(size=(BATCH, 3))),
    )
    state = state._replace(
        replay=replay.add(state.replay, transitions),
        target_params=agent.init(jax.random.PRNGKey(1)).params,
    )
    return agent, state, jax.device_get(transitions)


def _expected_update(state, batch, double: bool):
    """Targets, TD errors and gradient of the weighted loss, by hand from `state`."""
    q = np_q(state.params, batch.obs)
    q_next_target = np_q(state.target_params, batch.next_obs)
    q_next_online = np_q(state.params, batch.next_obs)
    rows = np.arange(BATCH)
    if double:
        bootstrap = q_next_target[rows, q_next_online.argmax(axis=1)]
    else:
        bootstrap = q_next_target.max(axis=1)
    target = batch.reward + batch.discount * bootstrap
    delta = target - q[rows, batch.action]

    # The gradient of 0.5 mean(w delta^2) (w = 1: equal priorities) by autodiff of a
    # loss written here, not the agent's.
    def loss(params):
        x = jnp.asarray(batch.obs)
        for layer in params[:-1]:
            x = jax.nn.relu(x @ layer.w + layer.b)
        q_sa = (x @ params[-1].w + params[-1].b)[rows, batch.action]
        return 0.5 * jnp.mean((jnp.asarray(target, jnp.float32) - q_sa) ** 2)

    grads = jax.grad(loss)(state.params)
    return dict(
        delta=delta,
        picks_differ=(q_next_online.argmax(1) != q_next_target.argmax(1)) & (batch.discount > 0),
        grads=grads,
    )


@pytest.fixture(scope="module", params=["nddqn", "no-double"])
def one_update(request):
    agent, state, batch = _hand_filled(request.param)
    new_state, metrics, _ = jax.jit(agent.train_chunk)(state)
    expected = _expected_update(state, batch, agent.config.double)
    return agent, state, new_state, metrics, expected


def test_one_update_new_priorities_match_numpy(one_update):
    agent, state, new_state, metrics, expected = one_update
    # The online and target nets disagree on the next action somewhere, so the
    # Double-DQN and max targets (and a target net standing in for the online one)
    # differ on this batch.
    assert expected["picks_differ"].sum() >= 3
    assert int(metrics.updates) == 1 and not bool(metrics.nonfinite)
    priorities = np.asarray(sum_tree.get(new_state.replay.tree, jnp.arange(BATCH)))
    want = (np.abs(expected["delta"]) + PRIORITY_EPS) ** ALPHA
    # Every slot was drawn once (B = N, equal priorities, one draw per stratum).
    np.testing.assert_allclose(priorities, want, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(float(new_state.replay.max_priority), max(1.0, want.max()))


def test_one_update_loss_and_td_metrics_match_numpy(one_update):
    _, _, _, metrics, expected = one_update
    delta = expected["delta"]
    np.testing.assert_allclose(float(metrics.loss_sum), np.mean(0.5 * delta**2), rtol=1e-4)
    np.testing.assert_allclose(float(metrics.abs_td_sum), np.mean(np.abs(delta)), rtol=1e-4)


def test_one_update_takes_the_first_adam_step_on_the_online_net(one_update):
    # Adam's first step is -lr g / (|g| + 1e-8): -lr sign(g) wherever g is not tiny.
    _, state, new_state, _, expected = one_update
    moved = zip(
        _leaves(new_state.params), _leaves(state.params), _leaves(expected["grads"]), strict=True
    )
    checked = 0
    for new, old, grad in moved:
        step = new - old
        clear = np.abs(grad) > 1e-5
        np.testing.assert_allclose(
            step[clear], -LEARNING_RATE * np.sign(grad[clear]), rtol=1e-3, atol=1e-7
        )
        assert np.all(np.abs(step) <= LEARNING_RATE * 1.001)
        checked += int(clear.sum())
    assert checked > 20


def test_soft_target_update_is_tau_online_plus_one_minus_tau_target(one_update):
    _, state, new_state, _, _ = one_update
    old_target = _leaves(state.target_params)
    for got, online, target in zip(
        _leaves(new_state.target_params), _leaves(new_state.params), old_target, strict=True
    ):
        np.testing.assert_allclose(got, TAU * online + (1 - TAU) * target, rtol=1e-5, atol=1e-6)

    # ... so the gap to the online net shrank by a tenth: not to 0, not nowhere.
    def gap(a, b):
        return sum(np.sum(np.abs(x - y)) for x, y in zip(_leaves(a), _leaves(b), strict=True))

    gap_before = gap(state.params, state.target_params)
    gap_after = gap(new_state.params, new_state.target_params)
    assert 0.8 * gap_before < gap_after < 0.95 * gap_before


# ---------------------------------------------------------------------------
# The agent on the scripted env: n-step transitions, episode records, schedules
# ---------------------------------------------------------------------------

NUM_ENVS = 3
ITERATIONS = 6  # per chunk
CHUNKS = 2
GAMMA = 0.5  # powers 1, 0.5, 0.25, 0.125 tell k apart
EPSILON_DECAY = 18  # env steps: epsilon reaches 0 after the first chunk
BETA_STEPS = 30


@pytest.fixture(scope="module", params=["nddqn", "dqn"])  # n = 3 and the one-step DQN
def scripted_run(request):
    config = dqn.preset(
        request.param,
        num_envs=NUM_ENVS,
        iterations_per_chunk=ITERATIONS,
        updates_per_iteration=0,  # the net stays at its init: greedy actions are known
        gamma=GAMMA,
        capacity=64,
        batch_size=4,
        hidden_sizes=(8,),
        epsilon_start=1.0,
        epsilon_end=0.0,
        epsilon_decay_steps=EPSILON_DECAY,
        beta0=0.4,
        beta_final=1.0,
        beta_steps=BETA_STEPS,
    )
    agent = dqn.make_train(config, ScriptedEnv())
    state = agent.init(jax.random.PRNGKey(3))
    first = np.asarray(state.env_state.info["episode"])
    params = state.params
    chunk = jax.jit(agent.train_chunk)
    metrics, records = [], []
    for _ in range(CHUNKS):
        state, m, r = chunk(state)
        metrics.append(jax.device_get(m))
        records.append(jax.device_get(r))
    return dict(
        agent=agent,
        first=first,
        params=params,
        state=state,
        metrics=metrics,
        records=jax.tree_util.tree_map(lambda *x: np.concatenate(x), *records),
    )


def test_nstep_transitions_in_replay_bootstrap_timeouts_and_cut_collisions(scripted_run):
    n = scripted_run["agent"].config.n_step
    num_steps = CHUNKS * ITERATIONS
    storage = jax.device_get(scripted_run["state"].replay.storage)
    emitted = num_steps - n + 1  # per env: the last n - 1 steps are still in the window
    assert int(scripted_run["state"].replay.size) == emitted * NUM_ENVS
    # The envs start in different episode kinds, so a mix-up of envs would show.
    assert len(set(scripted_run["first"].tolist())) > 1
    seen = {"timeout": 0, "collision": 0, "success": 0}
    for e in range(NUM_ENVS):
        steps = script(int(scripted_run["first"][e]), num_steps)
        expected = textbook_nstep(steps, n, GAMMA)
        assert len(expected) == emitted
        for t, (obs, reward, discount, next_obs) in enumerate(expected):
            slot = t * NUM_ENVS + e  # one add of all envs per iteration, from n - 1 on
            np.testing.assert_array_equal(storage.obs[slot], obs, err_msg=f"env {e} step {t}")
            np.testing.assert_allclose(storage.reward[slot], reward, rtol=1e-6)
            np.testing.assert_allclose(storage.discount[slot], discount, rtol=1e-6)
            np.testing.assert_array_equal(storage.next_obs[slot], next_obs)
            window = steps[t : t + n]
            ended = [s for s in window if s["terminated"] or s["truncated"]]
            if ended:
                kind = {0: "success", 1: "collision", 2: "timeout"}[ended[0]["outcome"]]
                seen[kind] += 1
        # A time-out's bootstrap observation is the true last one, never a reset one
        # (phase 0 is only ever the observation an action is taken in).
        assert np.all(storage.next_obs[e : emitted * NUM_ENVS : NUM_ENVS, 1] > 0)
    # The script covered every case, with the episode end at every place of the window.
    assert min(seen.values()) >= 3, seen
    discounts = storage.discount[: emitted * NUM_ENVS]
    assert set(np.round(discounts, 6).tolist()) == {0.0, *(GAMMA**k for k in range(1, n + 1))}


def test_episode_records_and_totals_follow_the_script(scripted_run):
    records = scripted_run["records"]
    num_steps = CHUNKS * ITERATIONS
    assert records.done.shape == (num_steps, NUM_ENVS)
    for e in range(NUM_ENVS):
        steps = script(int(scripted_run["first"][e]), num_steps)
        ends, returns_, lengths, outcomes = [], [], [], []
        total, length = 0.0, 0
        for t, step in enumerate(steps):
            total, length = total + step["reward"], length + 1
            if step["outcome"] is not None:
                ends.append(t)
                returns_.append(total)
                lengths.append(length)
                outcomes.append(step["outcome"])
                total, length = 0.0, 0
        done = records.done[:, e]
        np.testing.assert_array_equal(np.nonzero(done)[0], ends)
        np.testing.assert_allclose(records.episode_return[done, e], returns_, rtol=1e-6)
        np.testing.assert_array_equal(records.length[done, e], lengths)
        np.testing.assert_array_equal(records.outcome[done, e], outcomes)
        np.testing.assert_array_equal(scripted_run["state"].episode_length[e], length)
        np.testing.assert_allclose(scripted_run["state"].episode_return[e], total, rtol=1e-6)
    # The chunk metrics are the sums of the records of their chunk.
    for k, m in enumerate(scripted_run["metrics"]):
        part = slice(k * ITERATIONS, (k + 1) * ITERATIONS)
        done = records.done[part]
        assert int(m.episodes) == int(done.sum())
        np.testing.assert_allclose(float(m.return_sum), records.episode_return[part][done].sum())
        assert int(m.length_sum) == int(records.length[part][done].sum())
        outcome = records.outcome[part][done]
        assert (int(m.successes), int(m.collisions), int(m.timeouts)) == tuple(
            int(np.sum(outcome == c)) for c in (0, 1, 2)
        )
        assert int(m.env_steps) == (k + 1) * ITERATIONS * NUM_ENVS
        assert int(m.updates) == 0


def test_epsilon_and_beta_follow_their_linear_schedules(scripted_run):
    # Both are reported at the chunk's last iteration: epsilon as used to act (env
    # steps before it), beta as used to learn (env steps after it).
    for k, m in enumerate(scripted_run["metrics"]):
        steps_after = (k + 1) * ITERATIONS * NUM_ENVS
        steps_before = steps_after - NUM_ENVS
        epsilon = 1.0 + (0.0 - 1.0) * min(steps_before / EPSILON_DECAY, 1.0)
        beta = 0.4 + (1.0 - 0.4) * min(steps_after / BETA_STEPS, 1.0)
        np.testing.assert_allclose(float(m.epsilon), epsilon, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(float(m.beta), beta, rtol=1e-6)
    assert 0.0 < float(scripted_run["metrics"][0].epsilon) < 1.0


def test_actions_are_greedy_once_epsilon_is_zero(scripted_run):
    storage = jax.device_get(scripted_run["state"].replay.storage)
    size = int(scripted_run["state"].replay.size)
    greedy = np_q(scripted_run["params"], storage.obs[:size]).argmax(axis=1)
    # Steps t >= EPSILON_DECAY / NUM_ENVS act with epsilon 0; slot = t * E + e.
    late = np.arange(size) >= (EPSILON_DECAY // NUM_ENVS) * NUM_ENVS
    assert late.sum() >= 3 * NUM_ENVS
    np.testing.assert_array_equal(storage.action[:size][late], greedy[late])
    # Epsilon near 1 early on: random actions, not only the greedy ones.
    assert np.any(storage.action[:size][: NUM_ENVS * 3] != greedy[: NUM_ENVS * 3])
