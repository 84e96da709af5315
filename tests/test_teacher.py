"""The privileged teacher (`nddqn_jax.teacher`): DQfD's margin loss on a hand-computed
batch, the labeller's choice of states and its labels on a hand-made scene, and the
label buffer."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import lookahead
from nddqn_jax import replay, teacher
from nddqn_jax.agents import dqn


def test_margin_loss_on_a_hand_computed_batch():
    q = jnp.asarray(
        [
            [1.0, 2.0, 0.5],  # teacher 1: wins by 1.5 >= margin -> 0
            [1.0, 2.0, 0.5],  # teacher 0: max(1, 2.8, 1.3) - 1 = 1.8
            [3.0, 3.0, 3.0],  # teacher 2: ties -> the margin, 0.8
            [0.0, 9.0, 0.0],  # masked out
        ]
    )
    action = jnp.asarray([1, 0, 2, 0])
    mask = jnp.asarray([1.0, 1.0, 1.0, 0.0])
    got = teacher.margin_loss(q, action, mask, 0.8)
    assert float(got) == pytest.approx((0.0 + 1.8 + 0.8) / 3, abs=1e-6)
    # No kept label: 0, not a division by zero.
    assert float(teacher.margin_loss(q, action, jnp.zeros(4), 0.8)) == 0.0
    # Gradient: +1 on the argmax of q + margin, -1 on the teacher's action, per label.
    grad = np.asarray(jax.grad(lambda x: teacher.margin_loss(x, action, mask, 0.8))(q))
    want = np.zeros((4, 3))
    want[1, 1], want[1, 0] = 1 / 3, -1 / 3
    # Row 2 ties at 3.8 for actions 0 and 1: the max's gradient is shared between them.
    want[2, 0], want[2, 1], want[2, 2] = 1 / 6, 1 / 6, -1 / 3
    np.testing.assert_allclose(grad, want, atol=1e-6)
    with pytest.raises(ValueError, match="margin"):
        teacher.margin_loss(q, action, mask, -1.0)
    with pytest.raises(ValueError, match=r"\[B, A\]"):
        teacher.margin_loss(q[0], action, mask, 0.8)


def _facing_a_wall(env):
    """A free pose of E1 1 m (surface to surface) from the arena's east wall, heading
    straight at it (the arena spans [0, arena_size] on both axes): one step ahead
    (0.8 m) is free, two collide; a quick turn (radius 0.8 m) escapes."""
    x = float(env.config.layout.arena_size) - env.config.robot.radius - 1.0
    for y in np.linspace(1.0, 11.0, 41):
        if float(env.clearance_at(jnp.asarray([x, y], jnp.float32))) > 0.99:
            return jnp.asarray([x, y, 0.0], jnp.float32)
    raise AssertionError("no free pose by the east wall")


def test_labeller_picks_the_closest_states_and_labels_where_the_choice_matters():
    env = envs.make("e1", task="random-goals")
    keys = jax.random.split(jax.random.key(0), 8)
    states = jax.vmap(env.reset)(keys)
    # Env 5 faces a wall close by: driving on collides, turning away does not.
    wall = env.reset_at(jax.random.key(9), _facing_a_wall(env))
    states = jax.tree.map(lambda all_, one: all_.at[5].set(one), states, wall)
    obs = states.obs
    s = env.config.robot.num_sensors
    nearest = np.min(np.asarray(obs[:, :s]), axis=-1)
    label = jax.jit(teacher.make_labeller(env, num_labelled=3, horizon=2))
    labels = label(states, obs)
    order = np.argsort(nearest, kind="stable")[:3]
    np.testing.assert_array_equal(np.asarray(labels.obs), np.asarray(obs)[order])
    # Every env labelled: the wall state's label is kept, and the teacher's action is
    # not straight ahead (whose every continuation collides within two steps) but the
    # quick turn away from the box-side ray (the robot's left here, action 3).
    every = jax.jit(teacher.make_labeller(env, num_labelled=8, horizon=2))(states, obs)
    row = int(np.flatnonzero(np.all(np.asarray(every.obs) == np.asarray(obs[5]), axis=-1))[0])
    assert float(every.mask[row]) == 1.0
    assert int(every.action[row]) == 3
    planner = lookahead.make_lookahead(env, 2, progress="euclidean")
    scores = jax.jit(planner.first_action_scores)(wall)
    assert not lookahead.is_safe_score(float(scores[0]), 2)
    assert lookahead.is_safe_score(float(scores[3]), 2)
    with pytest.raises(ValueError, match="num_labelled"):
        teacher.make_labeller(env, num_labelled=9, horizon=2)(states, obs)


def test_label_buffer_masks_until_a_batch_is_held():
    buffer = teacher.init_buffer(capacity=8, batch_size=4, obs_size=3)
    labels = teacher.Labels(jnp.ones((2, 3)), jnp.asarray([1, 2]), jnp.ones(2))
    buffer = replay.add(buffer, labels)
    early = teacher.sample(buffer, jax.random.key(0), 4)
    np.testing.assert_array_equal(np.asarray(early.mask), 0.0)
    buffer = replay.add(buffer, labels)
    ready = teacher.sample(buffer, jax.random.key(0), 4)
    np.testing.assert_array_equal(np.asarray(ready.mask), 1.0)
    assert set(np.asarray(ready.action).tolist()) <= {1, 2}


@pytest.mark.slow
def test_teacher_off_adds_nothing_and_on_teaches_its_labels():
    """teacher_weight = 0: no label ring in the state (the program is the plain
    learner's). > 0: every iteration adds `teacher_envs` labels, and a heavy weight
    makes the greedy action agree with the teacher on the kept labels."""

    env = envs.make("e1", task="random-goals")
    small = dict(
        num_envs=8, iterations_per_chunk=40, learning_starts=64, batch_size=32, capacity=4096
    )
    plain = dqn.make_train(dqn.preset("nddqn", **small), env)
    assert plain.init(jax.random.key(0)).labels == ()

    config = dqn.preset(
        "nddqn",
        **small,
        teacher_weight=100.0,
        teacher_envs=4,
        teacher_horizon=2,
        teacher_batch=16,
        teacher_capacity=2048,
    )
    agent = dqn.make_train(config, env)
    state = agent.init(jax.random.key(0))
    chunk = jax.jit(agent.train_chunk)
    for _ in range(6):
        state, metrics, _ = chunk(state)
    ring = state.labels
    assert int(ring.size) == 6 * 40 * 4
    kept = np.asarray(ring.storage.mask[: int(ring.size)]) > 0
    assert kept.sum() >= 20  # states near obstacles where the choice mattered
    obs = ring.storage.obs[: int(ring.size)][kept]
    greedy = np.asarray(agent.greedy_action(state.params, obs))
    agree = float(np.mean(greedy == np.asarray(ring.storage.action[: int(ring.size)])[kept]))
    assert agree > 0.7, agree
    assert not bool(metrics.nonfinite)
    with pytest.raises(ValueError, match="teacher_envs"):
        dqn.preset("nddqn", num_envs=4, teacher_envs=5, teacher_weight=1.0)
    dqn.preset("nddqn", num_envs=2)  # the teacher's defaults do not bind without it


@pytest.mark.parametrize(
    "field, value", [("teacher_weight", True), ("teacher_weight", -1.0), ("teacher_margin", False)]
)
def test_teacher_numbers_refuse_bools_and_negatives(field, value):
    with pytest.raises(ValueError, match=field):
        dqn.DQNConfig(**{field: value})
