"""Replay buffers against numpy references: ring order, valid slots, PER priorities/weights."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nddqn_jax import replay, sum_tree
from nddqn_jax.replay import ReplayConfig


class Transition(NamedTuple):
    obs: jax.Array  # [3] f32
    action: jax.Array  # [] i32
    uid: jax.Array  # [] i32, which transition this is (0, 1, 2, ... in order added)


EXAMPLE = Transition(jnp.zeros(3, jnp.float32), jnp.int32(0), jnp.int32(0))


def make_batch(first_uid: int, num: int) -> Transition:
    uid = jnp.arange(first_uid, first_uid + num, dtype=jnp.int32)
    return Transition(uid[:, None].astype(jnp.float32) * jnp.ones(3), uid % 5, uid)


add_jit = jax.jit(replay.add)
sample_jit = jax.jit(replay.sample, static_argnames="batch_size")
update_jit = jax.jit(replay.update_priorities)


def leaf_priorities(state: replay.ReplayState) -> np.ndarray:
    return np.asarray(sum_tree.get(state.tree, jnp.arange(replay.capacity_of(state))))


@pytest.mark.parametrize(
    "field, value",
    [
        ("capacity", 0),
        ("capacity", 2.0),
        ("batch_size", 0),
        ("batch_size", 101),
        ("prioritized", 1),
        ("alpha", -0.1),
        ("alpha", 1.5),
        ("priority_eps", 0.0),
        ("priority_eps", float("nan")),
        ("priority_eps", float("inf")),
    ],
)
def test_config_rejects_bad_values(field, value):
    with pytest.raises(ValueError, match=field):
        dataclasses.replace(ReplayConfig(capacity=100, batch_size=10), **{field: value})


def test_init_accepts_config_or_capacity_and_nothing_else():
    state = replay.init(7, EXAMPLE)
    assert replay.capacity_of(state) == 7 and state.tree is not None
    assert state.storage.obs.shape == (7, 3) and state.storage.action.dtype == jnp.int32
    assert float(state.max_priority) == 1.0 and int(state.size) == 0
    assert (
        replay.init(ReplayConfig(capacity=9, prioritized=False, batch_size=4), EXAMPLE).tree is None
    )
    with pytest.raises(ValueError, match="ReplayConfig"):
        replay.init("big", EXAMPLE)


def test_add_validates_shapes_statically():
    state = replay.init(ReplayConfig(capacity=4, batch_size=2, prioritized=False), EXAMPLE)
    good = make_batch(0, 2)
    with pytest.raises(ValueError, match="structure"):
        replay.add(state, {"obs": good.obs})
    with pytest.raises(ValueError, match="obs"):
        replay.add(state, good._replace(obs=jnp.zeros((2, 4))))
    with pytest.raises(ValueError, match="dtype"):
        replay.add(state, good._replace(action=good.action.astype(jnp.float32)))
    with pytest.raises(ValueError, match="leading axis"):
        replay.add(state, good._replace(uid=jnp.zeros(3, jnp.int32)))
    with pytest.raises(ValueError, match="capacity"):
        replay.add(state, make_batch(0, 5))


@pytest.mark.parametrize("prioritized", [False, True])
def test_ring_buffer_wraps_and_overwrites_the_oldest(prioritized):
    capacity, num_envs = 5, 3  # 3 does not divide 5: writes straddle the wrap
    state = replay.init(ReplayConfig(capacity, 2, prioritized=prioritized), EXAMPLE)
    reference_uid = np.full(capacity, -1)
    for step in range(5):
        state = add_jit(state, make_batch(step * num_envs, num_envs))
        for uid in range(step * num_envs, (step + 1) * num_envs):
            reference_uid[uid % capacity] = uid  # slot = arrival order modulo N
        added = (step + 1) * num_envs
        assert int(state.size) == min(added, capacity)
        assert int(state.position) == added % capacity
        written = reference_uid >= 0
        np.testing.assert_array_equal(
            np.asarray(state.storage.uid)[written], reference_uid[written]
        )
    # After 15 additions the buffer holds exactly the newest 5 (uids 10..14).
    assert sorted(np.asarray(state.storage.uid).tolist()) == list(range(10, 15))
    np.testing.assert_array_equal(
        np.asarray(state.storage.obs), np.asarray(state.storage.uid)[:, None] * np.ones(3)
    )


@pytest.mark.parametrize("prioritized", [False, True])
def test_sampling_while_filling_returns_only_written_slots(prioritized):
    capacity, num_envs, batch_size = 50, 4, 256
    state = replay.init(ReplayConfig(capacity, 32, prioritized=prioritized), EXAMPLE)
    key = jax.random.key(0)
    for step in range(6):  # fills 24 of 50 slots
        state = add_jit(state, make_batch(step * num_envs, num_envs))
        size = int(state.size)
        seen = set()
        for round_key in jax.random.split(jax.random.fold_in(key, step), 4):
            batch, indices, weights = sample_jit(state, round_key, batch_size, 1.0)
            indices = np.asarray(indices)
            assert np.all((indices >= 0) & (indices < size))
            # The batch is the stored transitions at those slots.
            np.testing.assert_array_equal(np.asarray(batch.uid), indices)
            np.testing.assert_array_equal(np.asarray(weights), np.ones(batch_size))
            seen.update(indices.tolist())
        assert seen == set(range(size))  # every written slot gets drawn


def test_uniform_update_priorities_is_a_no_op():
    state = replay.init(ReplayConfig(8, 2, prioritized=False), EXAMPLE)
    state = replay.add(state, make_batch(0, 4))
    after = replay.update_priorities(state, jnp.array([0, 1]), jnp.array([5.0, jnp.nan]))
    assert after is state


def test_new_items_get_the_running_max_priority_untruncated():
    config = ReplayConfig(capacity=8, batch_size=2, alpha=1.0, priority_eps=1e-6)
    state = replay.init(config, EXAMPLE)
    state = add_jit(state, make_batch(0, 3))
    np.testing.assert_array_equal(leaf_priorities(state)[:3], [1.0, 1.0, 1.0])
    state = update_jit(state, jnp.array([0, 1, 2]), jnp.array([0.5, -2.7, 1.3], jnp.float32))
    expected_max = np.float32(np.float32(2.7) + np.float32(1e-6))  # alpha = 1: p = |d| + eps
    assert float(state.max_priority) == pytest.approx(float(expected_max), rel=1e-7)
    assert float(state.max_priority) > 2.0  # not truncated to an integer (flashbax #58)
    state = add_jit(state, make_batch(3, 2))
    np.testing.assert_array_equal(leaf_priorities(state)[3:5], [state.max_priority] * 2)
    # The max never goes down when later priorities are smaller.
    state = update_jit(state, jnp.array([1]), jnp.array([0.1], jnp.float32))
    assert float(state.max_priority) == float(expected_max)


def test_priorities_follow_the_formula_and_last_duplicate_wins():
    config = ReplayConfig(capacity=16, batch_size=4, alpha=0.6, priority_eps=1e-3)
    state = add_jit(replay.init(config, EXAMPLE), make_batch(0, 10))
    td = np.array([0.3, -1.2, 0.0, 4.0, 2.0], np.float32)
    indices = np.array([2, 5, 7, 5, 9], np.int32)  # 5 twice: 4.0 must win over -1.2
    state = update_jit(state, jnp.asarray(indices), jnp.asarray(td))
    expected = (np.abs(td.astype(np.float64)) + 1e-3) ** 0.6
    got = leaf_priorities(state)
    np.testing.assert_allclose(got[[2, 7, 9]], expected[[0, 2, 4]], rtol=1e-6)
    np.testing.assert_allclose(got[5], expected[3], rtol=1e-6)
    assert float(state.max_priority) == pytest.approx(expected.max(), rel=1e-6)


def test_non_finite_td_errors_never_reach_the_tree():
    state = add_jit(replay.init(ReplayConfig(capacity=8, batch_size=2), EXAMPLE), make_batch(0, 6))
    state = update_jit(state, jnp.array([0, 1]), jnp.array([3.0, 0.5], jnp.float32))
    max_before = float(state.max_priority)
    bad = jnp.array([jnp.nan, jnp.inf, -jnp.inf, 0.2], jnp.float32)
    state = update_jit(state, jnp.array([2, 3, 4, 5]), bad)
    nodes = np.asarray(state.tree.nodes)
    assert np.all(np.isfinite(nodes))
    np.testing.assert_array_equal(leaf_priorities(state)[2:5], [max_before] * 3)
    assert float(state.max_priority) == max_before
    assert np.isfinite(float(sum_tree.total(state.tree)))


def test_update_priorities_ignores_unwritten_and_negative_slots():
    state = add_jit(replay.init(ReplayConfig(capacity=8, batch_size=2), EXAMPLE), make_batch(0, 3))
    before = leaf_priorities(state)
    state = update_jit(state, jnp.array([3, 7, -1, 8]), jnp.full(4, 100.0, jnp.float32))
    np.testing.assert_array_equal(leaf_priorities(state), before)
    assert float(state.max_priority) == 1.0
    _, indices, _ = sample_jit(state, jax.random.key(0), 64, 0.5)
    assert np.all(np.asarray(indices) < 3)


@pytest.mark.parametrize("beta", [0.0, 0.4, 1.0])
def test_importance_weights_match_numpy_reference(beta):
    capacity, size, batch = 64, 40, 32
    config = ReplayConfig(capacity=capacity, batch_size=batch, alpha=0.6)
    state = add_jit(replay.init(config, EXAMPLE), make_batch(0, size))
    rng = np.random.default_rng(1)
    td = (rng.standard_normal(size) * np.exp(rng.uniform(-3, 3, size))).astype(np.float32)
    state = update_jit(state, jnp.arange(size), jnp.asarray(td))
    for key in jax.random.split(jax.random.key(2), 5):
        _, indices, weights = sample_jit(state, key, batch, beta)
        indices, weights = np.asarray(indices), np.asarray(weights)
        assert np.all((weights > 0) & (weights <= 1))
        assert weights.max() == 1.0  # exactly
        p = (np.abs(td.astype(np.float64)) + 1e-6) ** 0.6
        probability = p / p.sum()
        w = (size * probability[indices]) ** -beta
        np.testing.assert_allclose(weights, w / w.max(), rtol=2e-5)


@pytest.mark.parametrize("prioritized", [False, True])
def test_hot_functions_trace_once(prioritized, trace_counter):
    add, add_count = trace_counter(replay.add)
    sample, sample_count = trace_counter(replay.sample, static_argnames="batch_size")
    update, update_count = trace_counter(replay.update_priorities)
    state = replay.init(ReplayConfig(capacity=16, batch_size=4, prioritized=prioritized), EXAMPLE)
    for step in range(5):
        state = add(state, make_batch(3 * step, 3))
        _, indices, weights = sample(
            state, jax.random.key(step), batch_size=4, beta=0.5 + step / 10
        )
        state = update(state, indices, weights * step)
    assert (add_count.count, sample_count.count, update_count.count) == (1, 1, 1)


def test_seeds_vmap_like_separate_buffers():
    """Two seeds' buffers stacked and driven by vmap behave like two separate buffers."""
    state = replay.init(ReplayConfig(capacity=12, batch_size=4), EXAMPLE)
    state = add_jit(state, make_batch(0, 7))
    state = update_jit(state, jnp.arange(7), jnp.linspace(0.1, 3.0, 7))
    stacked = jax.tree.map(lambda x: jnp.stack([x, x]), state)
    batches = jax.tree.map(lambda x: jnp.stack([x, x + 1]), make_batch(7, 2))
    stacked = jax.jit(jax.vmap(replay.add))(stacked, batches)
    single = add_jit(state, jax.tree.map(lambda x: x + 1, make_batch(7, 2)))
    for a, b in zip(jax.tree.leaves(stacked), jax.tree.leaves(single), strict=True):
        np.testing.assert_array_equal(np.asarray(a[1]), np.asarray(b))
    keys = jax.random.split(jax.random.key(4), 2)
    vmapped = jax.jit(jax.vmap(lambda s, k: replay.sample(s, k, 6, 0.7)))(stacked, keys)
    separate = sample_jit(single, keys[1], 6, 0.7)
    for a, b in zip(jax.tree.leaves(vmapped), jax.tree.leaves(separate), strict=True):
        np.testing.assert_array_equal(np.asarray(a[1]), np.asarray(b))
