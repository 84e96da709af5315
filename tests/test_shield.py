"""The sensor-only safety layer (nddqn_jax/shield.py) against a brute-force reference,
hand-made ray fans, and its numpy / JAX / ONNX forms against each other."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import robot as rb
from experiments.export import policy_metadata
from experiments.robot_options import sensor_angles
from nddqn_jax import shield
from nddqn_jax.export import Policy, to_onnx
from tests.shield_reference import brute_clearance, observation

ROBOT17 = rb.RobotConfig(sensor_angles=sensor_angles(17), distance_scale=12.0)


def test_config_refuses_bad_values():
    for bad in (
        {"horizon": 0},
        {"num_points": 0},
        {"margin": math.nan},
        {"obstacle_speed": -1},
        {"depth": 0},
    ):
        with pytest.raises(ValueError):
            shield.ShieldConfig(**bad)


def test_arc_points_follow_the_robots_arc():
    robot = rb.RobotConfig()
    times = np.asarray([0.25, 0.5, 1.0, 1.75])
    arc = shield.arc_points(robot.action_speeds, robot.omegas, times)
    for a, (v, w) in enumerate(zip(robot.action_speeds, robot.omegas, strict=True)):
        for k, t in enumerate(times):
            ref = rb.integrate_arc(jnp.zeros(3), jnp.float32(v), jnp.float32(w), float(t))
            np.testing.assert_allclose(arc[a, k], np.asarray(ref)[:2], atol=1e-5)


@pytest.mark.parametrize("seed", range(6))
def test_clearance_matches_brute_force_on_random_fans(seed):
    rng = np.random.default_rng(seed)
    robot = ROBOT17 if seed % 2 else rb.RobotConfig()  # 17 rays, and the paper's 5
    config = shield.ShieldConfig(
        horizon=float(rng.uniform(0.5, 2.0)),
        num_points=int(rng.integers(1, 6)),
        margin=0.05,
        obstacle_speed=float(rng.uniform(0.0, 0.6)),
        depth=1 + seed % 3,
    )
    pose = np.asarray([rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-math.pi, math.pi)])
    ranges = rng.uniform(0.3, robot.max_range, robot.num_sensors)
    ranges[rng.random(robot.num_sensors) < 0.3] = robot.max_range  # beams with no return
    world = [
        (pose[0] + r * math.cos(pose[2] + a), pose[1] + r * math.sin(pose[2] + a))
        for r, a in zip(ranges, robot.sensor_angles, strict=True)
        if r < robot.max_range
    ]
    tables = shield.make_tables(robot, config)
    got = shield.clearance(observation(robot, ranges)[None], tables)[0]
    np.testing.assert_allclose(got, brute_clearance(robot, config, pose, world), atol=2e-4)
    got_jax = shield.clearance(jnp.asarray(observation(robot, ranges))[None], tables, jnp)[0]
    np.testing.assert_allclose(np.asarray(got_jax), got, atol=1e-5)


def test_an_obstacle_ahead_masks_the_straight_and_gentle_actions():
    # One beam, straight ahead, sees a point 0.9 m away; no allowance for motion.
    robot = rb.RobotConfig()  # actions: straight, left, right, quick left, quick right
    ranges = [robot.max_range, robot.max_range, 0.9, robot.max_range, robot.max_range]
    config = shield.ShieldConfig(horizon=1.0, num_points=8, margin=0.05, obstacle_speed=0.0)
    tables = shield.make_tables(robot, config)
    obs = observation(robot, ranges)[None]
    clear = shield.clearance(obs, tables)[0]
    # Straight on ends 0.1 m from the point: 0.1 - 0.2 (radius) < 0.05.
    assert clear[0] == pytest.approx(0.1 - 0.2, abs=1e-5)
    # A gentle turn (radius 1.6 m) passes 0.237 m from it: 0.037 < 0.05; quick turns clear.
    assert clear[1] == pytest.approx(clear[2]) and clear[1] < 0.05
    assert clear[3] >= 0.05 and clear[4] >= 0.05
    q = np.asarray([[5.0, 4.0, 3.0, 1.0, 2.0]], np.float32)  # the network wants straight on
    action, overridden = shield.shielded_action(q, obs, tables)
    assert int(action[0]) == 4 and bool(overridden[0])  # the better of the quick turns


def test_every_action_masked_takes_the_most_clearance():
    q = np.asarray([[3.0, 2.0, 1.0]], np.float32)
    clear = np.asarray([[-0.3, -0.1, -0.2]], np.float32)
    action, overridden = shield.select(q, clear, margin=0.05)
    assert int(action[0]) == 1 and bool(overridden[0])


def test_ties_go_to_the_first_allowed_index():
    q = np.asarray([[1.0, 2.0, 2.0, 2.0]], np.float32)
    clear = np.asarray([[1.0, -1.0, 1.0, 1.0]], np.float32)
    action, _ = shield.select(q, clear, margin=0.05)
    assert int(action[0]) == 2


def test_no_return_leaves_the_policy_alone():
    tables = shield.make_tables(ROBOT17, shield.ShieldConfig())
    obs = observation(ROBOT17, [ROBOT17.max_range] * 17)[None]
    q = np.random.default_rng(0).normal(size=(1, 5)).astype(np.float32)
    action, overridden = shield.shielded_action(q, obs, tables)
    assert int(action[0]) == int(np.argmax(q[0])) and not bool(overridden[0])


def _policy(robot, config, seed=0):
    rng = np.random.default_rng(seed)
    sizes = [robot.observation_size, 32, 32, robot.num_actions]
    layers = [
        (rng.normal(0, 0.5, (i, o)).astype(np.float32), rng.normal(0, 0.1, o).astype(np.float32))
        for i, o in zip(sizes[:-1], sizes[1:], strict=True)
    ]
    meta = policy_metadata(robot, algo="nddqn")
    if config is not None:
        meta["shield"] = config.to_dict()
    return Policy(layers, "relu", meta)


def _random_observations(robot, count, seed=1):
    rng = np.random.default_rng(seed)
    ranges = rng.uniform(0.2, robot.max_range, (count, robot.num_sensors))
    ranges[rng.random(ranges.shape) < 0.4] = robot.max_range
    return np.stack([observation(robot, r) for r in ranges])


def test_numpy_jax_and_onnx_take_the_same_actions():
    ort = pytest.importorskip("onnxruntime")
    config = shield.ShieldConfig(horizon=1.0, num_points=4, margin=0.1, obstacle_speed=0.2, depth=2)
    policy = _policy(ROBOT17, config)
    obs = _random_observations(ROBOT17, 512)
    numpy_actions = policy.act(obs)
    plain = np.argmax(policy.q_values(obs), axis=-1)
    assert np.any(numpy_actions != plain)  # the layer does act on these fans
    tables = shield.make_tables(ROBOT17, config)
    jax_actions, _ = shield.shielded_action(
        jnp.asarray(policy.q_values(obs)), jnp.asarray(obs), tables, jnp
    )
    np.testing.assert_array_equal(np.asarray(jax_actions), numpy_actions)
    session = ort.InferenceSession(
        to_onnx(policy).SerializeToString(), providers=["CPUExecutionProvider"]
    )
    _, onnx_actions = session.run(None, {"obs": obs})
    np.testing.assert_array_equal(onnx_actions, numpy_actions)


def test_a_policy_without_a_shield_entry_is_the_plain_argmax():
    policy = _policy(ROBOT17, None)
    obs = _random_observations(ROBOT17, 64)
    np.testing.assert_array_equal(policy.act(obs), np.argmax(policy.q_values(obs), axis=-1))


def test_a_broken_shield_entry_is_refused():
    from nddqn_jax.export import PolicyError

    policy = _policy(ROBOT17, None)
    meta = dict(policy.metadata, shield={"margin": "wide"})
    with pytest.raises(PolicyError, match="shield"):
        Policy(policy.layers, "relu", meta)


def test_policy_fns_count_overrides():
    tables = shield.make_tables(ROBOT17, shield.ShieldConfig(margin=0.1))
    policy = _policy(ROBOT17, None)
    obs = jnp.asarray(_random_observations(ROBOT17, 128))
    values = lambda params, o: jnp.asarray(policy.q_values(np.asarray(o)))  # noqa: E731
    act, overridden = shield.make_policy_fns(values, tables)
    plain = np.argmax(policy.q_values(np.asarray(obs)), axis=-1)
    np.testing.assert_array_equal(
        np.asarray(overridden(None, obs)), np.asarray(act(None, obs)) != plain
    )
    assert jax.numpy.any(overridden(None, obs))


def test_export_shield_option_parses_fields():
    from experiments.export import shield_spec

    assert shield_spec(None) is None
    assert shield_spec("default") == shield.ShieldConfig().to_dict()
    spec = shield_spec("depth=2,margin=0.1")
    assert spec["depth"] == 2 and spec["margin"] == 0.1
    for bad, message in (("depth=x", "must be a number"), ("foo=1", "is not one of"),
                         ("depth=9", "depth must be")):  # fmt: skip
        with pytest.raises(ValueError, match=message):
            shield_spec(bad)
