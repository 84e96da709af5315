"""Tests for nddqn_jax/fleet_rows.py: a fleet trained as single-robot rows.

A scripted fleet (rewards, terminations and time-outs from hand-built tables, robots
ending at different steps) runs through the real DQN learner; its replay and episode
records are checked against a plain-numpy brute force of each robot's n-step
transitions and episodes. The reshape is checked against explicit index arithmetic,
and a tiny training run on `e1-fleet` (K = 2) must run end to end with finite losses.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import State

from nddqn_jax import fleet_rows, train
from nddqn_jax.agents import dqn, ppo

GAMMA = 0.9
N_STEP = 3
T = 12  # steps scripted
E = 2  # fleet envs
# Robot 0 terminates at steps 2 and 7 and at 9 with a time-out at the same step (the
# termination wins); robot 1 times out at 4 and terminates right after, at 5; robot 2
# never ends.
TERMINATED = np.zeros((T, 3), bool)
TRUNCATED = np.zeros((T, 3), bool)
TERMINATED[[2, 7, 9], 0] = True
TRUNCATED[9, 0] = True
TRUNCATED[4, 1] = True
TERMINATED[5, 1] = True
K = TERMINATED.shape[1]
REWARDS = (1.0 + np.arange(T)[:, None] + 0.1 * np.arange(K)[None, :]).astype(np.float32)


class ScriptedFleet:
    """K robots whose rewards and episode ends follow the tables above.

    Robot k of an env observes `[tag, k, t, episode, last action]`: `tag` a number
    drawn from the env's reset key (so the envs differ), `t` the env's step count.
    Rewards are the table's times `1 + tag`. An ended episode restarts at once
    (episode + 1); `info["last_obs"]` is the observation before that restart.
    """

    observation_size = 5
    action_size = 3

    def __init__(self):
        self.num_robots = K
        self._rewards = jnp.asarray(REWARDS)
        self._terminated = jnp.asarray(TERMINATED)
        self._truncated = jnp.asarray(TRUNCATED)

    def _obs(self, tag, t, episode, action):
        k = jnp.arange(K, dtype=jnp.float32)
        return jnp.stack(
            [jnp.broadcast_to(tag, (K,)), k, t.astype(jnp.float32), episode, action], axis=-1
        )

    def reset(self, key) -> State:
        tag = jax.random.uniform(key, (), jnp.float32)
        zero = jnp.zeros((K,), jnp.float32)
        t = jnp.zeros((K,), jnp.int32)
        obs = self._obs(tag, t, zero, zero)
        info = {"tag": jnp.broadcast_to(tag, (K,)), "t": t, "episode": zero}
        info.update(truncation=zero, last_obs=obs, last_action=t)
        metrics = {"success": zero, "collision": zero, "timeout": zero}
        return State(None, obs, zero, zero, metrics, info)

    def step(self, state: State, action) -> State:
        info = state.info
        t, tag, episode = info["t"], info["tag"], info["episode"]
        action = action.astype(jnp.int32)
        terminated, truncated = self._terminated[t[0]], self._truncated[t[0]]
        done = terminated | truncated
        reward = self._rewards[t[0]] * (1.0 + tag)
        a = action.astype(jnp.float32)
        last_obs = self._obs(tag[0], t + 1, episode, a)
        episode = episode + done.astype(jnp.float32)
        obs = self._obs(tag[0], t + 1, episode, a)
        timeout = (truncated & ~terminated).astype(jnp.float32)
        metrics = {"success": terminated.astype(jnp.float32), "collision": 0.0 * timeout}
        metrics["timeout"] = timeout
        info = {**info, "t": t + 1, "episode": episode, "truncation": timeout}
        info.update(last_obs=last_obs, last_action=action)
        return state.replace(
            obs=obs, reward=reward, done=done.astype(jnp.float32), metrics=metrics, info=info
        )


def _reference_rows(tags: np.ndarray):
    """Per row r (robot r % K of env r // K, tag `tags[r]`), in plain numpy: the
    scripted observations and the n-step transitions starting at every step whose
    window has filled, and the finished episodes (end step, return, length, outcome)."""
    rows = []
    for r, tag in enumerate(tags):
        k = r % K
        rew = REWARDS[:, k] * (1.0 + tag)
        term, ended = TERMINATED[:, k], TERMINATED[:, k] | TRUNCATED[:, k]
        episode = np.concatenate([[0], np.cumsum(ended)])  # episode at each step's start
        obs = [(tag, k, t, episode[t]) for t in range(T + 1)]  # without the action
        true_next = [(tag, k, t + 1, episode[t]) for t in range(T)]
        transitions = []
        for t in range(T - N_STEP + 1):
            ret, steps, s = 0.0, 0, t
            for j in range(N_STEP):
                s = t + j
                ret += GAMMA**j * rew[s]
                steps = j + 1
                if ended[s]:
                    break
            discount = 0.0 if term[s] else GAMMA**steps
            transitions.append((obs[t], ret, discount, true_next[s]))
        episodes, start, total = [], 0, 0.0
        for t in range(T):
            total += rew[t]
            if ended[t]:
                outcome = 0 if term[t] else 2  # envs.outcomes.Outcome: success 0, time-out 2
                episodes.append((t, total, t + 1 - start, outcome))
                start, total = t + 1, 0.0
        rows.append((transitions, episodes))
    return rows


def _scripted_run():
    config = dqn.DQNConfig(
        num_envs=E * K,
        n_step=N_STEP,
        gamma=GAMMA,
        iterations_per_chunk=T,
        capacity=E * K * T,
        batch_size=4,
        learning_starts=10 * E * K * T,  # no update: the replay is only written
        hidden_sizes=(8,),
    )
    agent = dqn.make_train(config, ScriptedFleet())
    state = jax.jit(agent.init)(jax.random.key_data(jax.random.key(3)))
    tags = np.asarray(state.env_state.obs[:, 0])
    state, metrics, records = jax.jit(agent.train_chunk)(state)
    return tags, state, metrics, records


@pytest.fixture(scope="module")
def scripted():
    return _scripted_run()


def test_replay_holds_each_robots_own_nstep_transitions(scripted):
    tags, state, _, _ = scripted
    rows = E * K
    assert len(set(tags.tolist())) == E and np.all(tags[::K].repeat(K) == tags)
    storage = jax.tree.map(np.asarray, state.replay.storage)
    assert int(state.replay.size) == rows * (T - N_STEP + 1)
    reference = _reference_rows(tags)
    for r in range(rows):
        for t, (obs, ret, discount, next_obs) in enumerate(reference[r][0]):
            slot = t * rows + r  # one add of every row per filled window, rows in order
            np.testing.assert_allclose(storage.obs[slot][:4], obs, rtol=1e-6)
            np.testing.assert_allclose(storage.reward[slot], ret, rtol=1e-5)
            np.testing.assert_allclose(storage.discount[slot], discount, rtol=1e-6)
            np.testing.assert_allclose(storage.next_obs[slot][:4], next_obs, rtol=1e-6)
            if t + 1 < len(reference[r][0]):
                # The action stored with step t is the one the robot of this row took
                # at t: the scripted fleet shows it in the row's observation at t + 1.
                assert storage.action[slot] == storage.obs[slot + rows][4]


def test_episode_records_are_per_robot_row(scripted):
    tags, state, metrics, records = scripted
    reference = _reference_rows(tags)
    done = np.asarray(records.done)
    assert done.shape == (T, E * K)
    for r in range(E * K):
        ends = np.flatnonzero(done[:, r])
        expected = reference[r][1]
        assert ends.tolist() == [t for t, *_ in expected]
        for t, total, length, outcome in expected:
            np.testing.assert_allclose(records.episode_return[t, r], total, rtol=1e-5)
            assert records.length[t, r] == length and records.outcome[t, r] == outcome
    assert int(metrics.episodes) == sum(len(ref[1]) for ref in reference)
    assert int(metrics.env_steps) == T * E * K  # robot steps


def test_reshape_round_trip_and_row_order():
    x = np.arange(E * K * 5, dtype=np.float32).reshape(E, K, 5)
    flat = fleet_rows.flatten_rows({"x": jnp.asarray(x)})["x"]
    for e in range(E):
        for k in range(K):
            np.testing.assert_array_equal(flat[e * K + k], x[e, k])
    back = fleet_rows.unflatten_rows({"x": flat}, K)["x"]
    np.testing.assert_array_equal(back, x)
    with pytest.raises(ValueError, match="not a whole number of 3-robot envs"):
        fleet_rows.unflatten_rows(jnp.zeros((4, 2)), K)


def test_rows_step_sends_each_row_its_own_action():
    rows = fleet_rows.FleetRows(ScriptedFleet())
    keys = jax.random.split(jax.random.key(0), E * K)
    state = rows.reset(keys)
    assert state.obs.shape == (E * K, ScriptedFleet.observation_size)
    action = jnp.arange(E * K, dtype=jnp.int32) % 3
    state = rows.step(state, action)
    np.testing.assert_array_equal(state.info["last_action"], np.arange(E * K) % 3)
    np.testing.assert_array_equal(state.obs[:, 1], np.arange(E * K) % K)  # robot index
    with pytest.raises(ValueError, match="positive multiple of 3"):
        fleet_rows.batched(ScriptedFleet(), 4)
    with pytest.raises(ValueError, match="teacher"):
        dqn.make_train(dqn.DQNConfig(num_envs=K, teacher_weight=1.0), ScriptedFleet())


@pytest.mark.slow  # end to end through train.run: in .ci/run's slow pass
def test_tiny_training_on_e1_fleet(tmp_path):
    import envs

    env = envs.make("e1-fleet", num_robots=2, task="random-goals")
    config = dqn.DQNConfig(
        num_envs=4,  # 2 fleet envs x 2 robots
        iterations_per_chunk=16,
        capacity=512,
        batch_size=16,
        learning_starts=32,
        hidden_sizes=(16,),
    )
    agent = dqn.make_train(config, env)
    result = train.run(
        agent, train.RunConfig(total_env_steps=128, num_seeds=1), tmp_path, progress=False
    )
    rows = result.history
    assert len(rows) == 2 and rows[-1]["num_updates"] > 0 and rows[-1]["env_steps"] == 128
    assert np.isfinite(rows[-1]["loss"])
    assert (tmp_path / "episodes.csv").is_file()
    # PPO through the same rows: one chunk, finite.
    ppo_config = ppo.PPOConfig(
        num_envs=4, rollout_length=8, num_minibatches=1, iterations_per_chunk=1, hidden_sizes=(16,)
    )
    ppo_agent = ppo.make_train(ppo_config, env)
    state = jax.jit(ppo_agent.init)(jax.random.key_data(jax.random.key(0)))
    state, metrics, _ = jax.jit(ppo_agent.train_chunk)(state)
    assert not bool(metrics.nonfinite) and int(metrics.env_steps) == 32


def test_the_fleets_learner_is_e1s_under_the_learner_options_given():
    from experiments import fleet

    parse = fleet.parser().parse_args
    plain = fleet.fleet_agent_config(parse([]), 3_000_000, 16)
    assert (plain.updates_per_iteration, plain.batch_size, plain.capacity) == (2, 64, 50_000)
    argv = ["--num-envs", "16", "--updates-per-iteration", "4", "--batch-size", "128",
            "--replay-capacity", "2000000", "--learning-rate-end", "5e-5"]  # fmt: skip
    scaled = fleet.fleet_agent_config(parse(argv), 12_800_000, 64)
    assert (scaled.updates_per_iteration, scaled.batch_size, scaled.capacity) == (4, 128, 2_000_000)
    assert scaled.learning_rate_end == 5e-5 and scaled.learning_rate_decay_steps == 12_800_000
    assert scaled.num_envs == 64
    with pytest.raises(ValueError, match="PPO trains with PPOConfig's own"):
        fleet.fleet_agent_config(parse(["--algo", "ppo", "--batch-size", "32"]), 3_000_000, 16)
