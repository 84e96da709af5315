"""Standing clutter on the MJX scenes (SceneLayout.num_static_movers, --train-clutter):
placement at reset checked against the layout's own geometry, in hand-checkable terms."""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.layouts import E1, SceneLayout
from experiments import robot_options

NUM_ENVS = 256


def clutter_env(name: str, task: str, moving: int, standing: int):
    layout = envs.default_config(name).layout
    starts = tuple(tuple(map(float, p)) for p in layout.free_points(1.0)[: moving + standing])
    return envs.make(
        name,
        task=task,
        num_movers=moving + standing,
        mover_starts=starts,
        num_static_movers=standing,
    )


@pytest.fixture(scope="module")
def e1_goals():
    return clutter_env("e1", "random-goals", 0, 4)


def test_layout_refuses_more_standing_than_movers():
    with pytest.raises(ValueError, match="num_static_movers"):
        SceneLayout(name="x", num_movers=1, mover_starts=((1.0, 1.0),), num_static_movers=2)
    with pytest.raises(ValueError, match="num_static_movers"):
        SceneLayout(name="x", num_static_movers=-1)


def test_standing_clutter_is_placed_clear_at_reset(e1_goals):
    env = e1_goals
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(3), NUM_ENVS))
    movers = states.info["movers"]
    pos, vel = np.asarray(movers.pos), np.asarray(movers.vel)
    assert pos.shape == (NUM_ENVS, 4, 2)
    np.testing.assert_array_equal(vel, 0.0)  # clutter stands still
    radius = E1.mover_radius
    # Every capsule keeps the mover clearance from walls and boxes (layout geometry).
    box_clearance = E1.clearance(pos.reshape(-1, 2))
    assert np.all(box_clearance >= env.config.mover_clearance - 1e-4)
    assert np.all(box_clearance > radius)
    # The robot starts collision-free, and its first target is clear of every capsule.
    pose = np.asarray(states.info["robot"].pose)
    clear = np.asarray(env.clearance_at(jnp.asarray(pose), jnp.asarray(pos)))
    assert np.all(clear > 0)
    target = np.asarray(states.info["task"].target)
    gap = np.linalg.norm(pos - target[:, None, :], axis=-1)
    # Sixteen candidates per capsule: the draw falls back only when none keeps the gap.
    assert np.mean(gap >= env.clutter_gap - 1e-5) > 0.99
    # Clutter differs between episodes (drawn per episode, not the MJCF's places).
    assert np.unique(pos[:, 0].round(3), axis=0).shape[0] > NUM_ENVS // 2


def test_clutter_stands_still_and_later_targets_keep_clear(e1_goals):
    env = e1_goals
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(5), NUM_ENVS))
    step = jax.jit(jax.vmap(env.step))
    first = np.asarray(state.info["movers"].pos)
    targets, standing = [], []
    ever_done = np.zeros(NUM_ENVS, bool)
    for _ in range(4):
        state = step(state, jnp.zeros((NUM_ENVS,), jnp.int32))
        ever_done |= np.asarray(state.done) > 0
        targets.append(np.asarray(state.info["task"].target))
        standing.append(np.asarray(state.info["movers"].pos))
    # Without a reset the capsules are exactly where they started.
    assert np.any(~ever_done)
    np.testing.assert_array_equal(standing[-1][~ever_done], first[~ever_done])
    for target, pos in zip(targets, standing, strict=True):
        gap = np.linalg.norm(pos - target[:, None, :], axis=-1)
        assert np.mean(gap >= env.clutter_gap - 1e-5) > 0.99


def test_tour_clutter_keeps_clear_of_every_tour_point():
    env = clutter_env("e2", "tour", 2, 3)
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(7), 128))
    pos = np.asarray(states.info["movers"].pos)  # [N, 5, 2]
    vel = np.asarray(states.info["movers"].vel)
    speed = np.linalg.norm(vel, axis=-1)
    np.testing.assert_allclose(speed[:, :2], env.layout.mover_speed, rtol=1e-5)  # moving
    np.testing.assert_array_equal(speed[:, 2:], 0.0)  # standing
    tour = np.asarray(env.tour_points)
    gap = np.linalg.norm(pos[:, 2:, None, :] - tour[None, None], axis=-1)
    assert np.mean(gap >= env.clutter_gap - 1e-5) > 0.99


def test_train_clutter_option_gives_the_layout_overrides():
    args = argparse.Namespace(train_movers=6, train_clutter=4)
    out = robot_options.train_overrides(args, "e2")
    assert out["num_movers"] == 10 and out["num_static_movers"] == 4
    assert len(out["mover_starts"]) == 10
    e1 = robot_options.train_overrides(argparse.Namespace(train_movers=None, train_clutter=3), "e1")
    assert e1["num_movers"] == 3 and e1["num_static_movers"] == 3
    assert (
        robot_options.train_overrides(argparse.Namespace(train_movers=None, train_clutter=0), "e1")
        == {}
    )
    with pytest.raises(ValueError, match="--train-clutter"):
        robot_options.train_overrides(
            argparse.Namespace(train_movers=None, train_clutter=2), "grid10"
        )
    with pytest.raises(ValueError, match="--train-clutter must be >= 0"):
        robot_options.train_overrides(argparse.Namespace(train_movers=None, train_clutter=-1), "e2")
