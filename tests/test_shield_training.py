"""The safety layer inside training (`nddqn_jax.shield_training`, `DQNConfig.shield_*`).

The layer's clearance is checked against brute force in test_shield.py and
test_shield_tracking.py; here the reference for what training does with it (which envs
it runs on, which proposals it replaces, the labels, the memory, the stored penalty) is
a plain loop over the envs in numpy."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from nddqn_jax import scan_motion, shield, shield_training
from nddqn_jax.agents import dqn

PENALTY = -1000.0  # far below any reward the env gives, so a stored reward shows it


def _reference_step(q, obs, proposal, memory, tables, count):
    """(action, fired, label rows, label actions, label mask) by a loop over the envs."""
    num_envs = obs.shape[0]
    nearest = obs[:, : tables.num_sensors].min(axis=1)
    rows = np.argsort(nearest, kind="stable")[:count]
    action, fired = proposal.copy(), np.zeros(num_envs, bool)
    labels = []
    for e in rows:
        memo = scan_motion.ScanMemory(memory.ranges[e], memory.action[e], memory.valid[e])
        clear = shield.clearance(obs[e], tables, np, memo)
        allowed = clear >= tables.margin
        if allowed.any():
            choice = int(np.argmax(np.where(allowed, q[e], -np.inf)))
        else:
            choice = int(np.argmax(clear))
        if not allowed[proposal[e]]:
            action[e], fired[e] = choice, choice != proposal[e]
        labels.append((choice, float(choice != int(np.argmax(q[e])))))
    return action, fired, rows, np.array([c for c, _ in labels]), np.array([m for _, m in labels])


def test_step_replaces_only_blocked_proposals_of_the_nearest_envs():
    env = envs.make("e2")
    robot = env.config.robot
    tables = shield.make_tables(robot, shield.tracking_config())
    rng = np.random.default_rng(0)
    num_envs, count, s = 12, 5, robot.num_sensors
    obs = rng.uniform(0.0, 1.0, (num_envs, env.observation_size)).astype(np.float32)
    # Close hits in front of some robots, so the layer has something to block.
    obs[:, :s] = rng.uniform(0.02, 1.0, (num_envs, s)).astype(np.float32)
    obs[::2, s // 2 - 1 : s // 2 + 2] = rng.uniform(0.02, 0.08, (num_envs // 2, 3))
    obs[5, :s] = 1.0  # a robot that sees nothing
    previous = np.clip(obs[:, :s] + rng.normal(0, 0.01, (num_envs, s)), 0, 1).astype(np.float32)
    memory = scan_motion.ScanMemory(
        previous, rng.integers(0, tables.num_actions, num_envs).astype(np.int32),
        rng.uniform(size=num_envs) < 0.7,
    )  # fmt: skip
    q = rng.normal(size=(num_envs, tables.num_actions)).astype(np.float32)
    proposal = rng.integers(0, tables.num_actions, num_envs).astype(np.int32)

    got = shield_training.step(
        jnp.asarray(q), jnp.asarray(obs), jnp.asarray(proposal),
        jax.tree.map(jnp.asarray, memory), tables, count,
    )  # fmt: skip
    action, fired, rows, choice, mask = _reference_step(q, obs, proposal, memory, tables, count)
    assert fired.any() and not fired.all()  # the case tests something
    np.testing.assert_array_equal(np.asarray(got.action), action)
    np.testing.assert_array_equal(np.asarray(got.fired), fired)
    np.testing.assert_array_equal(np.asarray(got.labels.obs), obs[rows])
    np.testing.assert_array_equal(np.asarray(got.labels.action), choice)
    np.testing.assert_array_equal(np.asarray(got.labels.mask), mask)


def test_threatened_refuses_a_count_beyond_the_envs():
    obs = jnp.ones((3, 8))
    with pytest.raises(ValueError, match="count"):
        shield_training.threatened(obs, 5, 4)


def test_next_memory_forgets_the_scan_where_an_episode_ended():
    obs = jnp.arange(12.0).reshape(2, 6) / 12
    memory = shield_training.next_memory(obs, jnp.array([3, 1]), jnp.array([False, True]), 4)
    np.testing.assert_array_equal(memory.ranges, obs[:, :4])
    np.testing.assert_array_equal(memory.action, [3, 1])
    np.testing.assert_array_equal(memory.valid, [True, False])


@pytest.mark.parametrize(
    "fields, match",
    [
        ({"shield_penalty": -1.0}, "needs shield_act"),
        ({"shield_act": True, "shield_penalty": 1.0}, "shield_penalty"),
        ({"shield_weight": -1.0}, "shield_weight"),
        ({"shield_act": True, "shield_speed": -0.1}, "shield_speed"),
        ({"shield_act": True, "shield_envs": 17}, "shield_envs"),
        ({"shield_weight": 1.0, "teacher_weight": 1.0}, "one label ring"),
        ({"shield_act": 1}, "shield_act"),
    ],
)
def test_config_refuses_bad_shield_fields(fields, match):
    with pytest.raises(ValueError, match=match):
        dqn.DQNConfig(num_envs=16, **fields)


def test_the_layer_off_adds_no_state():
    env = envs.make("e1", task="random-goals")
    agent = dqn.make_train(dqn.preset("nddqn", num_envs=4, capacity=256), env)
    state = agent.init(jax.random.key(0))
    assert state.shield_memory == () and state.labels == ()


@pytest.mark.slow
def test_training_executes_and_penalises_what_the_layer_replaces():
    """Random proposals (epsilon 1) on E1 with one-step transitions: every stored
    transition's action is one the layer allows at its observation and memory (the
    previous transition of the same env), or its own choice where none is; exactly the
    replaced ones carry the penalty; and the labels are the layer's choices."""
    env = envs.make("e1", task="random-goals")
    num_envs, iterations = 8, 60
    config = dqn.preset(
        "nddqn", num_envs=num_envs, iterations_per_chunk=iterations, n_step=1,
        epsilon_start=1.0, epsilon_end=1.0, learning_starts=10_000, capacity=4096,
        shield_act=True, shield_penalty=PENALTY, shield_weight=1.0, shield_envs=num_envs,
        teacher_batch=16, teacher_capacity=4096,
    )  # fmt: skip
    agent = dqn.make_train(config, env)
    state, _, _ = jax.jit(agent.train_chunk)(agent.init(jax.random.key(1)))
    tables = shield.make_tables(env.config.robot, shield.tracking_config(config.shield_speed))
    n = iterations * num_envs
    stored = jax.tree.map(
        lambda x: np.asarray(x[:n]).reshape(iterations, num_envs, *x.shape[1:]),
        state.replay.storage,
    )
    q = np.asarray(agent.action_values(state.params, stored.obs))  # the params never changed
    fired_seen = checked = 0
    for i in range(1, iterations):
        for e in range(num_envs):
            s = tables.num_sensors
            valid = bool(np.array_equal(stored.next_obs[i - 1, e], stored.obs[i, e]))
            memory = scan_motion.ScanMemory(
                stored.obs[i - 1, e, :s], np.int32(stored.action[i - 1, e]), np.bool_(valid)
            )
            clear = shield.clearance(stored.obs[i, e], tables, np, memory)
            allowed = clear >= tables.margin
            a, penalised = int(stored.action[i, e]), stored.reward[i, e] < PENALTY / 2
            if allowed.any():
                choice = int(np.argmax(np.where(allowed, q[i, e], -np.inf)))
            else:
                choice = int(np.argmax(clear))
            if penalised:
                assert a == choice, (i, e)
                fired_seen += 1
            else:
                assert allowed[a] or (not allowed.any() and a == choice), (i, e)
            checked += 1
    assert fired_seen >= 5, fired_seen  # random driving in E1 meets walls
    ring = state.labels
    size = int(ring.size)
    assert size == iterations * num_envs
    label_q = np.asarray(agent.action_values(state.params, ring.storage.obs[:size]))
    labelled = np.asarray(ring.storage.action[:size])
    mask = np.asarray(ring.storage.mask[:size])
    np.testing.assert_array_equal(mask, (labelled != np.argmax(label_q, axis=1)).astype(np.float32))
    assert mask.sum() >= 1
