"""The grid maps' random start/goal pairs (`GridConfig.task = "random-pairs"`) and the
per-pair SPL of the evaluation, against independent references: the A* planner of
`envs.planning` for the pair lengths, the robot-disc collision test for the starts,
and hand-computed SPL cases."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import planning
from experiments.report import episode_metrics
from nddqn_jax.evaluate import EvalResult


@pytest.fixture(scope="module")
def env():
    return envs.make("grid10", task="random-pairs", auto_reset=False)


@pytest.fixture(scope="module")
def starts(env):
    return jax.device_get(jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(3), 64)))


def test_pairs_are_free_reachable_far_enough_and_their_lengths_match_a_star(env, starts):
    info = starts.info
    robot = env.config.robot
    assert not np.any(np.asarray(env.collides_at(jnp.asarray(info["start"]))))
    assert np.all(info["shortest"] >= env.config.min_pair_distance)
    targets = {tuple(t) for t in np.asarray(env.pairs.targets)}
    assert {tuple(t) for t in np.asarray(info["target"])} <= targets
    assert len({tuple(t) for t in np.asarray(info["target"])}) > 8  # varied
    assert np.ptp(np.asarray(info["start"])[:, 2]) > 4.0  # headings over the circle
    for k in range(8):  # A* on its own 0.2 m lattice: within its 8-connected error
        a_star = planning.shortest_path_length(
            env.occupancy, info["start"][k, :2], info["target"][k], radius=robot.radius
        )
        assert np.isfinite(a_star)
        assert info["shortest"][k] == pytest.approx(a_star, rel=0.06, abs=0.3)
    # The observation names the pair's target: distance and bearing from the start.
    delta = np.asarray(info["target"]) - np.asarray(info["start"])[:, :2]
    distance = np.hypot(delta[:, 0], delta[:, 1])
    np.testing.assert_allclose(
        starts.obs[:, robot.num_sensors], np.minimum(distance / robot.distance_scale, 1.0),
        rtol=1e-5, atol=1e-5,
    )  # fmt: skip


def test_reaching_the_pairs_target_ends_the_episode_with_success(env, starts):
    one = jax.tree_util.tree_map(lambda x: jnp.asarray(x[0]), starts)
    target = one.info["target"]
    pose = jnp.asarray([target[0] - 0.5, target[1], 0.0], jnp.float32)  # 0.5 m west, facing it
    if bool(env.collides_at(pose)):
        pytest.skip("the square west of this target is blocked")
    robot_state = one.info["robot"]._replace(pose=pose)
    state = one.replace(info={**one.info, "robot": robot_state})
    straight = env.config.robot.omegas.index(0.0)
    nxt = env.step(state, jnp.asarray(straight))
    assert float(nxt.metrics["success"]) == 1.0 and float(nxt.done) == 1.0


def test_an_episode_keeps_its_pair_and_a_reset_draws_a_new_one():
    env = envs.make("grid10", task="random-pairs")  # auto-reset on
    state = env.reset(jax.random.key(0))
    step = jax.jit(env.step)
    first = np.asarray(state.info["target"])
    changed = False
    for _ in range(60):
        nxt = step(state, jnp.asarray(3))
        if float(nxt.done) == 0:
            np.testing.assert_array_equal(np.asarray(nxt.info["target"]), first)
        else:
            changed = not np.array_equal(np.asarray(nxt.info["target"]), first) or not (
                np.array_equal(np.asarray(nxt.info["start"]), np.asarray(state.info["start"]))
            )
            break
        state = nxt
    assert changed


def test_random_pairs_is_refused_where_it_cannot_work():
    with pytest.raises(ValueError, match="task must be one of"):
        envs.make("grid10", task="random-goals")
    with pytest.raises(ValueError, match="held_out=True needs random_maps=True"):
        envs.make("grid10", held_out=True)


def test_a_pool_draws_its_layout_then_one_of_that_layouts_pairs():
    """Random pairs on a pool of 3 layouts (2 targets each): every episode's start, target
    and length belong to its own layout's table; a given layout is honoured."""
    env = envs.make("grid10-random", num_maps=3, map_seed=7, task="random-pairs",
                    num_pair_targets=2, auto_reset=False)  # fmt: skip
    assert env.pairs.targets.shape == (3, 2, 2) and env.pairs.fields.shape[:2] == (3, 2)
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(5), 48))
    layout, pair = np.asarray(states.info["map"]), np.asarray(states.info["pair"])
    assert set(layout) == {0, 1, 2}
    np.testing.assert_array_equal(states.info["target"], env.pairs.targets[layout, pair])
    starts = np.asarray(states.info["start"])
    for k in range(48):
        m = layout[k]
        row = np.nonzero(np.all(env.pairs.starts[m] == starts[k, :2], axis=1))[0]
        assert row.size and env.pairs.valid[m, pair[k], row[0]]
        assert states.info["shortest"][k] == env.pairs.shortest[m, pair[k], row[0]]
    assert not np.any(jax.jit(jax.vmap(env.collides_at))(starts, layout))
    # The reward's distance is the episode's own target's field on its own layout.
    one = jax.tree_util.tree_map(lambda x: x[0], states)
    np.testing.assert_allclose(
        one.obs[env.config.robot.num_sensors] * env.config.robot.distance_scale,
        np.hypot(*(np.asarray(one.info["target"]) - np.asarray(one.info["start"])[:2])),
        rtol=1e-5,
    )
    given = jax.jit(env.reset_at)(jax.random.key(0), 2)
    assert int(given.info["map"]) == 2


def _result(outcome, length, shortest):
    n = len(outcome)
    path = type("P", (), {})()
    path.num_steps = np.ones(n)
    path.path_length = np.asarray(length, float)
    path.num_turns = np.zeros(n)
    path.curvature_sum = np.zeros(n)
    return EvalResult(np.zeros(n), np.ones(n, int), np.asarray(outcome, np.int8), path,
                      None, None, None, np.asarray(shortest, float))  # fmt: skip


def test_spl_uses_each_episodes_own_shortest_path():
    # success 10 of 8 m: 0.8; success 4 of 5 m (shorter than the plan's length): 1.0;
    # a crash counts 0. Length ratio over the successes: (10/8 + 4/5) / 2.
    m = episode_metrics(_result([0, 0, 1], [10.0, 4.0, 1.0], [8.0, 5.0, 3.0]), 99.0)
    assert m["spl"] == pytest.approx((0.8 + 1.0 + 0.0) / 3)
    assert m["length_ratio"] == pytest.approx((10 / 8 + 4 / 5) / 2)


def test_random_starts_drive_to_the_maps_own_target():
    fixed = envs.make("grid10", auto_reset=False)
    env = envs.make("grid10", task="random-starts", auto_reset=False)
    states = jax.vmap(env.reset)(jax.random.split(jax.random.key(1), 16))
    np.testing.assert_array_equal(
        np.asarray(states.info["target"]), np.broadcast_to(fixed.target, (16, 2))
    )
    assert len({tuple(p) for p in np.asarray(states.info["start"])[:, :2]}) > 8
    # The pair's length is the fixed map's own geodesic distance from that start.
    np.testing.assert_allclose(
        states.info["shortest"], fixed.distance_at(states.info["start"]), rtol=1e-5, atol=1e-4
    )


def test_map_start_fraction_mixes_the_maps_own_start_into_random_starts():
    fixed = envs.make("grid10", auto_reset=False)
    keys = jax.random.split(jax.random.key(2), 400)
    always = envs.make("grid10", task="random-starts", map_start_fraction=1.0, auto_reset=False)
    states = jax.vmap(always.reset)(keys[:8])
    np.testing.assert_array_equal(
        np.asarray(states.info["start"]), np.broadcast_to(fixed.start_pose, (8, 3))
    )
    np.testing.assert_allclose(states.obs, np.broadcast_to(fixed.reset(keys[0]).obs, (8, 10)))
    np.testing.assert_allclose(
        states.info["shortest"], fixed.distance_at(fixed.start_pose[None]).repeat(8), rtol=1e-5
    )
    half = envs.make("grid10", task="random-starts", map_start_fraction=0.5, auto_reset=False)
    starts = np.asarray(jax.vmap(half.reset)(keys).info["start"])
    at_map_start = np.all(starts == np.asarray(fixed.start_pose, np.float32), axis=1)
    assert 160 <= at_map_start.sum() <= 240  # Binomial(400, 0.5): mean 200, sd 10
    for bad in ({"map_start_fraction": 1.5, "task": "random-starts"},
                {"map_start_fraction": 0.2}):  # fmt: skip
        with pytest.raises(ValueError, match="map_start_fraction"):
            envs.make("grid10", **bad)


def test_plan_start_fraction_starts_on_the_certified_plan_as_the_env_drives_it():
    # The reference: the map's plan driven by the env itself from the map's start.
    fixed = envs.make("grid10", auto_reset=False)
    plan = fixed.layouts_info[0].plan
    state, poses = fixed.reset(jax.random.key(0)), []
    step = jax.jit(fixed.step)
    for action in plan:
        poses.append(np.asarray(state.info["robot"].pose))
        state = step(state, jnp.asarray(action, jnp.int32))
    assert float(state.metrics["success"]) == 1.0  # the plan reaches the target
    driven = np.stack(poses)  # [P, 3]: the pose before each action
    always = envs.make("grid10", task="random-starts", plan_start_fraction=1.0, auto_reset=False)
    np.testing.assert_allclose(always.plan_poses, driven, atol=1e-5)
    keys = jax.random.split(jax.random.key(5), 400)
    states = jax.vmap(always.reset)(keys[:64])
    starts = np.asarray(states.info["start"])
    nearest = np.abs(starts[:, None, :] - driven[None]).max(axis=-1).min(axis=1)
    assert nearest.max() < 1e-5  # every start is a pose of the plan
    assert len(np.unique(starts.round(4), axis=0)) > len(plan) // 2  # spread along it
    np.testing.assert_allclose(
        states.info["shortest"], fixed.distance_at(starts), rtol=1e-4, atol=1e-4
    )
    # Mixed with the map's own start: the shares come from one draw.
    mixed = envs.make("grid10", task="random-starts", map_start_fraction=0.25,
                      plan_start_fraction=0.5, auto_reset=False)  # fmt: skip
    starts = np.asarray(jax.vmap(mixed.reset)(keys).info["start"])
    at_start = np.all(starts == np.asarray(fixed.start_pose, np.float32), axis=1)
    on_plan = np.abs(starts[:, None, :] - driven[None]).max(axis=-1).min(axis=1) < 1e-5
    assert 70 <= at_start.sum() <= 130  # Binomial(400, 0.25): mean 100, sd 8.7
    # The plan's first pose is the map's start: those count for both.
    assert 250 <= on_plan.sum() <= 350  # mean 300 + the first pose's share of the plan


@pytest.mark.parametrize(
    "bad, message",
    [
        ({"plan_start_fraction": 0.5}, "needs task='random-starts'"),
        ({"plan_start_fraction": 1.5, "task": "random-starts"}, "in \\[0, 1\\]"),
        (
            {"plan_start_fraction": 0.7, "map_start_fraction": 0.5, "task": "random-starts"},
            "must be <= 1",
        ),
        (
            {"plan_start_fraction": 0.5, "task": "random-starts", "random_maps": True},
            "one committed layout",
        ),
        (
            {"plan_start_fraction": 0.5, "task": "random-starts", "action_duration": 0.5},
            "default robot's motion",
        ),
    ],
)
def test_plan_start_fraction_is_refused_where_there_is_no_certified_plan(bad, message):
    with pytest.raises(ValueError, match=message):
        envs.make("grid10", **bad)
