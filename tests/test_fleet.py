"""Tests for envs/mjx/fleet.py, fleet_config.py and fleet_geometry.py: K robots on E1.

References are independent of the code under test: MuJoCo's C ``mj_ray`` on an
``MjModel`` that has the other robots as sphere bodies at the same poses, the closed
form of two robots driving at each other, and the single-robot E1 env itself.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs
from envs.layouts import E1
from envs.mjx.config import default_config
from envs.mjx.env import MjxSceneEnv
from envs.mjx.fleet import FleetEnv
from envs.mjx.fleet_config import MAX_ROBOTS, FleetConfig
from envs.mjx.fleet_geometry import ray_disc_distance
from envs.mjx.mjcf import GROUP_OBSTACLE, RAY_GEOMGROUP, scene_xml
from envs.registry import apply_overrides

FORWARD, LEFT = 0, 1
SPEED = 0.8  # the default robot's forward speed, m/s


def _fleet(num_robots: int, **fields) -> FleetEnv:
    return FleetEnv(FleetConfig(layout=E1, num_robots=num_robots, **fields))


@pytest.fixture(scope="module")
def pair():
    """Two robots, jitted ``reset_at`` and ``step`` (one env, no batch)."""
    env = _fleet(2)
    return env, jax.jit(env.reset_at), jax.jit(env.step)


@pytest.fixture(scope="module")
def trio():
    env = _fleet(3)
    return env, jax.jit(env.reset_at), jax.jit(env.step)


# ---------------------------------------------------------------------------
# Config and registry
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [0, MAX_ROBOTS + 1, True, 2.0, "4"])
def test_num_robots_is_validated(bad):
    with pytest.raises(ValueError, match="num_robots must be an int from 1 to 16"):
        FleetConfig(num_robots=bad)
    with pytest.raises(ValueError, match="num_robots"):
        apply_overrides(envs.default_config("e1-fleet"), {"num_robots": bad})


def test_fleet_config_refuses_what_it_cannot_run():
    with pytest.raises(ValueError, match="kinematic mode only"):
        FleetConfig(mode="dynamic")
    with pytest.raises(ValueError, match="without movers"):
        FleetConfig(layout=envs.default_config("e2").layout)
    with pytest.raises(ValueError, match="start_gap"):
        FleetConfig(start_gap=0.3)
    with pytest.raises(ValueError, match="FleetConfig"):
        FleetEnv(default_config("e1"))


def test_registry_makes_the_fleet_with_overrides():
    assert "e1-fleet" in envs.list_envs()
    config = apply_overrides(envs.default_config("e1-fleet"), {"num_robots": 7, "max_range": 3.0})
    assert config.num_robots == 7 and config.robot.max_range == 3.0
    env = envs.make("e1-fleet", num_robots=2, task="random-goals")
    assert isinstance(env, FleetEnv) and env.num_robots == 2
    assert env.observation_size == 10 and env.action_size == 5


# ---------------------------------------------------------------------------
# Shapes, batching, certified starts
# ---------------------------------------------------------------------------


def test_shapes_under_jit_and_vmap_no_nan(trace_counter):
    env = _fleet(3, task="random-goals")
    num_envs, num = 4, 3
    step, counted = trace_counter(jax.vmap(env.step))
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), num_envs))
    rng = np.random.default_rng(1)
    dones = 0.0
    for _ in range(8):
        state = step(state, jnp.asarray(rng.integers(0, 5, (num_envs, num)), jnp.int32))
        for leaf in jax.tree.leaves((state.obs, state.reward, state.metrics, state.info)):
            if jnp.issubdtype(leaf.dtype, jnp.floating):
                assert not np.any(np.isnan(np.asarray(leaf)))
        dones += float(np.sum(state.done))
    assert state.obs.shape == (num_envs, num, env.observation_size)
    assert state.obs.dtype == jnp.float32
    assert state.reward.shape == state.done.shape == (num_envs, num)
    assert all(v.shape == (num_envs, num) for v in state.metrics.values())
    assert state.info["truncation"].shape == (num_envs, num)
    assert state.info["robot"].pose.shape == (num_envs, num, 3)
    assert state.info["task"].target.shape == (num_envs, num, 2)
    assert dones > 0  # random actions end episodes: per-robot resets ran
    assert counted.count == 1


def test_starts_are_certified_for_a_full_fleet():
    for task in ("tour", "random-goals"):
        env = _fleet(MAX_ROBOTS, task=task)
        state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(2), 16))
        xy = np.asarray(state.info["robot"].pose)[..., :2]  # [E, K, 2]
        gap = np.linalg.norm(xy[:, :, None] - xy[:, None, :], axis=-1)
        gap[:, np.arange(MAX_ROBOTS), np.arange(MAX_ROBOTS)] = np.inf
        assert gap.min() >= env.config.start_gap - 1e-5
        # Centre clearance from the boxes and walls (the free-point tables' rule).
        assert E1.clearance(xy.reshape(-1, 2)).min() >= env.config.goal_clearance - 1e-5
    # The tour: the first robots start at the tour's points, facing their targets.
    env = _fleet(3)
    state = jax.jit(env.reset)(jax.random.key(3))
    pose = np.asarray(state.info["robot"].pose)
    points = np.asarray(E1.tour)
    np.testing.assert_allclose(pose[:, :2], points[[-1, 0, 1]], atol=1e-6)
    np.testing.assert_allclose(np.asarray(state.info["task"].target), points[[0, 1, 2]])
    np.testing.assert_allclose(env.robot_tours[1], np.roll(points, -1, axis=0))
    delta = points[[0, 1, 2]] - pose[:, :2]
    np.testing.assert_allclose(pose[:, 2], np.arctan2(delta[:, 1], delta[:, 0]), atol=1e-6)


# ---------------------------------------------------------------------------
# Rays between robots against MuJoCo's C mj_ray
# ---------------------------------------------------------------------------


def _peer_model(config, centres) -> mujoco.MjModel:
    """The scene's model plus one sphere body per robot at ``centres [K, 2]``, seen
    by the rays (obstacle group), touching nothing."""
    radius = config.robot.radius
    peers = "".join(
        f'<body name="peer{j}" pos="{x:.9g} {y:.9g} {radius:.9g}"><geom name="peer{j}" '
        f'type="sphere" size="{radius:.9g}" group="{GROUP_OBSTACLE}" material="robot" '
        'contype="0" conaffinity="0"/></body>'
        for j, (x, y) in enumerate(np.asarray(centres, np.float64))
    )
    xml = scene_xml(config).replace("</worldbody>", peers + "</worldbody>")
    return mujoco.MjModel.from_xml_string(xml)


def c_fleet_ranges(config, poses):
    """``mj_ray`` ranges ``[K, S]`` of K robots at ``poses [K, 3]``, each ray leaving
    its own sphere out; also ``[K, S]`` bool, whether the ray's hit is another robot."""
    model = _peer_model(config, poses[:, :2])
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    group = np.asarray(RAY_GEOMGROUP, np.uint8)
    geomid = np.zeros(1, np.int32)
    max_range = config.robot.max_range
    peer_geoms = {model.geom(f"peer{j}").id for j in range(len(poses))}
    num_sensors = len(config.robot.sensor_angles)
    out = np.zeros((len(poses), num_sensors))
    seen_robot = np.zeros((len(poses), num_sensors), bool)
    for i, (x, y, theta) in enumerate(np.asarray(poses, np.float64)):
        origin = np.array([x, y, config.robot.radius])
        own = model.body(f"peer{i}").id
        for j, offset in enumerate(config.robot.sensor_angles):
            vec = np.array([math.cos(theta + offset), math.sin(theta + offset), 0.0])
            dist = mujoco.mj_ray(model, data, origin, vec, group, 1, own, geomid)
            out[i, j] = max_range if dist < 0 or dist > max_range else dist
            seen_robot[i, j] = int(geomid[0]) in peer_geoms and out[i, j] < max_range
    return out, seen_robot


def _spread_poses(rng, num_sets: int, num: int) -> np.ndarray:
    """``[P, K, 3]`` free poses, robots 0.5-2.5 m apart in clusters so that many rays
    meet another robot; each robot faces a random other robot, roughly."""
    free = E1.free_points(0.3)
    sets = []
    while len(sets) < num_sets:
        centre = free[rng.integers(len(free))]
        near = free[np.linalg.norm(free - centre, axis=-1) < 2.5]
        if len(near) < num:
            continue
        xy = near[rng.choice(len(near), num, replace=False)]
        gap = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + 10 * np.eye(num)
        if gap.min() < 0.5:
            continue
        other = (np.arange(num) + rng.integers(1, num, num)) % num
        delta = xy[other] - xy
        heading = np.arctan2(delta[:, 1], delta[:, 0]) + rng.uniform(-0.4, 0.4, num)
        sets.append(np.concatenate([xy, heading[:, None]], axis=-1))
    return np.asarray(sets, np.float32)


def test_rays_between_robots_match_mj_ray():
    num = 5
    env = _fleet(num)
    poses = _spread_poses(np.random.default_rng(4), 24, num)
    got = np.asarray(env.fleet_ranges_at(poses))
    assert got.shape == (24, num, env.config.robot.num_sensors)
    seen = 0
    for k in range(len(poses)):
        want, robot_hit = c_fleet_ranges(env.config, poses[k])
        np.testing.assert_allclose(got[k], want, atol=1e-3)
        seen += int(robot_hit.sum())
    assert seen > 100  # many rays end on another robot, not only on the scene


def test_ray_disc_distance_from_inside_and_behind():
    direction = jnp.asarray([1.0, 0.0])
    centre = jnp.asarray([2.0, 0.0])
    assert float(ray_disc_distance(jnp.zeros(2), direction, centre, 0.5)) == pytest.approx(1.5)
    inside = ray_disc_distance(jnp.asarray([2.1, 0.0]), direction, centre, 0.5)
    assert float(inside) == pytest.approx(0.4)  # the exit point, as mj_ray reads it
    assert np.isinf(float(ray_disc_distance(jnp.asarray([3.0, 0.0]), direction, centre, 0.5)))
    beside = jnp.asarray([2.0, 0.6])  # the ray passes 0.1 m outside the disc
    assert np.isinf(float(ray_disc_distance(jnp.zeros(2), direction, beside, 0.5)))


# ---------------------------------------------------------------------------
# Robot-robot contact, per-robot resets
# ---------------------------------------------------------------------------


def _first_contact(gap0: float, lateral: float, radius: float, num_sub: int, limit: int):
    """Closed form for two robots driving at each other at ``SPEED`` along parallel
    lanes ``lateral`` apart, ``gap0`` apart along them: ``(step, substep)`` (1-based)
    of the first sub-step with centres closer than ``2 r``, or None within ``limit``."""
    for n in range(1, limit * num_sub + 1):
        t = n / num_sub
        if math.hypot(gap0 - 2 * SPEED * t, lateral) < 2 * radius:
            return (n - 1) // num_sub + 1, (n - 1) % num_sub + 1
    return None


@pytest.mark.parametrize("lateral", [0.0, 0.3, 0.41])
def test_head_on_contact_at_the_closed_form_substep(pair, lateral):
    env, reset_at, step = pair
    robot = env.config.robot
    x_a, x_b, y = 2.0, 4.5, 1.2
    poses = jnp.asarray([[x_a, y, 0.0], [x_b, y + lateral, math.pi]], jnp.float32)
    state = reset_at(jax.random.key(5), poses)
    # Robot 0's centre ray sees robot 1 before anything moves (same lane only).
    if lateral == 0.0:
        assert float(state.obs[0, 2]) * robot.max_range == pytest.approx(
            x_b - x_a - robot.radius, abs=1e-4
        )
    expect = _first_contact(x_b - x_a, lateral, robot.radius, robot.num_substeps, limit=4)
    for n in range(1, 5):
        forward = jnp.asarray([FORWARD, FORWARD], jnp.int32)
        contact = np.asarray(env.robot_contacts(state, forward))
        state = step(state, forward)
        collided = np.asarray(state.metrics["collision"])
        if expect is None or n < expect[0]:
            assert not collided.any() and not contact.any(), n
            continue
        assert n == expect[0] and collided.tolist() == [1.0, 1.0]  # a collision for both
        assert contact.tolist() == [True, True]  # and it is the other robot, not the scene
        assert np.asarray(state.done).tolist() == [1.0, 1.0]
        # Both stop at the last free sub-step: t = (n - 1) + (substep - 1) / K seconds.
        t = (n - 1) + (expect[1] - 1) / robot.num_substeps
        last = np.asarray(state.info["last_pose"])
        np.testing.assert_allclose(last[:, 0], [x_a + SPEED * t, x_b - SPEED * t], atol=1e-4)
        break
    else:
        assert expect is None
    if expect is None:
        assert lateral == 0.41  # the lanes keep the robots 1 cm clear of a touch


def test_collided_robot_resets_alone(trio):
    env, reset_at, step = trio
    poses = jnp.asarray([[0.65, 1.2, math.pi], [7.6, 4.6, 0.0], [4.4, 7.6, 0.5]], jnp.float32)
    state = reset_at(jax.random.key(6), poses)
    before = state.info
    action = jnp.asarray([FORWARD, FORWARD, LEFT], jnp.int32)
    # Robot 0 runs into the west wall: a collision, but no robot contact.
    assert np.asarray(env.robot_contacts(state, action)).tolist() == [False] * 3
    state = step(state, action)
    assert np.asarray(state.metrics["collision"]).tolist() == [1.0, 0.0, 0.0]
    assert np.asarray(state.done).tolist() == [1.0, 0.0, 0.0]
    robot = state.info["robot"]
    steps = np.asarray(robot.metrics.num_steps)
    assert steps.tolist() == [0, 1, 1]
    # Robot 0 starts afresh at its tour start (S), facing its first target.
    np.testing.assert_allclose(np.asarray(robot.pose[0]), [*E1.start, 0.0], atol=1e-6)
    # The others carry on along their own arcs, targets and legs unchanged.
    pose = np.asarray(robot.pose)
    np.testing.assert_allclose(pose[1], [7.6 + SPEED, 4.6, 0.0], atol=1e-5)
    turn = 0.5  # LEFT's ω; the arc of radius v/ω
    x, y, th = 4.4, 7.6, 0.5
    want = [
        x + SPEED / turn * (math.sin(th + turn) - math.sin(th)),
        y - SPEED / turn * (math.cos(th + turn) - math.cos(th)),
        th + turn,
    ]
    np.testing.assert_allclose(pose[2], want, atol=1e-5)
    np.testing.assert_array_equal(
        np.asarray(state.info["task"].target[1:]), np.asarray(before["task"].target[1:])
    )
    np.testing.assert_allclose(np.asarray(robot.metrics.path_length[1:]), [SPEED, SPEED])
    # The collided robot's finished episode is in last_pose / path.
    assert int(np.asarray(state.info["path"].num_steps)[0]) == 1
    # It stopped at its last free sub-step, 0.05 m short of touching the west wall.
    assert float(np.asarray(state.info["last_pose"])[0, 0]) == pytest.approx(0.25, abs=1e-5)


def test_one_robot_matches_the_single_robot_env():
    single = MjxSceneEnv(default_config("e1"))
    fleet = _fleet(1)
    key = jax.random.key(7)
    s1, sk = jax.jit(single.reset)(key), jax.jit(fleet.reset)(key)
    step1, stepk = jax.jit(single.step), jax.jit(fleet.step)
    np.testing.assert_allclose(np.asarray(sk.obs[0]), np.asarray(s1.obs), atol=1e-5)
    rng = np.random.default_rng(8)
    dones = 0
    for _ in range(40):
        action = int(rng.integers(0, 5))
        s1 = step1(s1, jnp.asarray(action, jnp.int32))
        sk = stepk(sk, jnp.asarray([action], jnp.int32))
        np.testing.assert_allclose(np.asarray(sk.obs[0]), np.asarray(s1.obs), atol=1e-5)
        assert float(sk.reward[0]) == pytest.approx(float(s1.reward), abs=1e-5)
        assert float(sk.done[0]) == float(s1.done)
        for name, value in s1.metrics.items():
            assert float(sk.metrics[name][0]) == pytest.approx(float(value), abs=1e-5), name
        dones += int(float(s1.done))
    assert dones >= 2  # the comparison ran through auto-resets


# ---------------------------------------------------------------------------
# The bench's fleet row
# ---------------------------------------------------------------------------


def test_bench_env_reports_the_fleet_in_robot_steps():
    import argparse

    from experiments.bench import env as bench_env

    parser = argparse.ArgumentParser()
    bench_env.add_arguments(parser)
    args = parser.parse_args(
        [
            "--env",
            "e1,e1-fleet",
            "--num-robots",
            "2",
            "--num-envs",
            "2",
            "--mode",
            "kinematic",
            "--steps",
            "3",
            "--repeats",
            "1",
            "--gym-steps",
            "0",
            "--no-peer",
        ]  # fmt: skip
    )
    out = bench_env.run(args)
    single, fleet = (entry["results"][0] for entry in out["envs"])
    assert single["robots"] == 1 and fleet["robots"] == 2
    assert single["robot_steps_per_s"] == pytest.approx(single["env_steps_per_s"])
    assert fleet["robot_steps_per_s"] == pytest.approx(2 * fleet["env_steps_per_s"])
    assert fleet["peer"] is None
    ratio = out["ratios"][0]
    assert ratio["env"] == "e1-fleet" and ratio["robot_steps_per_s"] > 0
    assert fleet["robot_steps_per_cpu_s"] == pytest.approx(2 * fleet["env_steps_per_cpu_s"])


def test_experiments_refuse_to_train_a_fleet(capsys):
    from experiments import grid

    try:
        code = grid.cli(["--devices", str(jax.local_device_count()), "--env", "e1-fleet"])
    except SystemExit as exit_:
        code = exit_.code
    err = capsys.readouterr().err
    assert code not in (0, None) and "python -m experiments.fleet" in err
