"""The MJX scene's time-out: truncation, and the true last observation before the reset.

`envs.make("e1", max_episode_steps=3)` times out on the third step of a free run from
S. The agents bootstrap a time-out from `info["last_obs"]` (tests/test_agent_wiring.py
checks that wiring on a scripted env), so here the env must supply it: the
observation at the pose where the episode ended, computed from a closed-form arc
(docs/robot.md), MuJoCo's C `mj_ray` and the target, while `obs` is already the next
episode's first observation. One small compiled function: a scan of three steps.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

import envs
from envs import robot as rb
from envs.layouts import E1
from envs.mjx.mjcf import RAY_GEOMGROUP

LIMIT = 3
# LEFT, RIGHT, FORWARD: the start of tests/test_mjx_scene.py's FREE_RUN, which keeps
# >= 0.6 m of clearance from S, so the episode can only end by the time-out.
ACTIONS = (1, 2, 0)


def arc(pose, v, omega, t=1.0):
    """Closed-form pose after holding (v, omega) for t seconds (docs/robot.md)."""
    x, y, theta = pose
    if omega == 0:
        return np.array([x + v * t * math.cos(theta), y + v * t * math.sin(theta), theta])
    radius = v / omega
    return np.array(
        [
            x + radius * (math.sin(theta + omega * t) - math.sin(theta)),
            y - radius * (math.cos(theta + omega * t) - math.cos(theta)),
            theta + omega * t,
        ]
    )


def c_ranges(env, pose):
    """MuJoCo C `mj_ray` ranges [S] from `pose` (x, y, theta); E1 has no movers."""
    model = env.mj_model
    data = mujoco.MjData(model)
    group = np.asarray(RAY_GEOMGROUP, np.uint8)
    robot = model.body("robot").id
    max_range = env.config.robot.max_range
    geomid = np.zeros(1, np.int32)
    x, y, theta = np.asarray(pose, np.float64)
    data.qpos[:3] = (x, y, theta)
    mujoco.mj_kinematics(model, data)
    origin = np.array([x, y, data.xpos[robot, 2]])
    out = []
    for offset in env.config.robot.sensor_angles:
        vec = np.array([math.cos(theta + offset), math.sin(theta + offset), 0.0])
        dist = mujoco.mj_ray(model, data, origin, vec, group, 1, robot, geomid)
        out.append(max_range if dist < 0 or dist > max_range else dist)
    return np.asarray(out)


def expected_obs(config: rb.RobotConfig, pose, target, ranges, v, omega):
    """The observation layout of envs/robot.py, by hand."""
    dx, dy = np.asarray(target) - pose[:2]
    bearing = math.atan2(dy, dx) - pose[2]
    return np.concatenate(
        [
            np.clip(ranges / config.max_range, 0.0, 1.0),
            [math.hypot(dx, dy) / config.distance_scale, math.sin(bearing), math.cos(bearing)],
            [v / config.speed, omega / config.max_abs_omega],
        ]
    )


def test_mjx_timeout_truncates_and_reports_the_true_last_obs():
    env = envs.make("e1", max_episode_steps=LIMIT)
    robot = env.config.robot
    assert robot.max_episode_steps == LIMIT and robot.range_noise_std == 0.0

    @jax.jit
    def rollout(key):
        state = env.reset(key)

        def body(s, action):
            s = env.step(s, action)
            info, metrics = s.info, s.metrics
            return s, dict(
                obs=s.obs,
                done=s.done,
                truncation=info["truncation"],
                last_obs=info["last_obs"],
                last_pose=info["last_pose"],
                pose=info["robot"].pose,
                path_steps=info["path"].num_steps,
                path_outcome=info["path"].outcome,
                **{name: metrics[name] for name in ("timeout", "collision", "success")},
            )

        _, out = jax.lax.scan(body, state, jnp.asarray(ACTIONS, jnp.int32))
        return state.obs, out

    first_obs, out = jax.device_get(rollout(jax.random.key(0)))
    np.testing.assert_array_equal(out["done"], [0, 0, 1])
    np.testing.assert_array_equal(out["truncation"], [0, 0, 1])
    np.testing.assert_array_equal(out["timeout"], [0, 0, 1])
    assert not out["collision"].any() and not out["success"].any()
    np.testing.assert_array_equal(out["path_steps"], [1, 2, 3])
    assert int(out["path_outcome"][-1]) == rb.OUTCOME_TIMEOUT

    # The poses by closed form, and the observation at each of them by hand.
    pose = np.array([*E1.start, E1.start_heading])
    target = E1.tour[0]  # P1; three steps from S do not reach it
    for t, action in enumerate(ACTIONS):
        omega = robot.omegas[action]
        pose = arc(pose, robot.speed, omega)
        np.testing.assert_allclose(out["last_pose"][t, :2], pose[:2], atol=1e-4)
        np.testing.assert_allclose(math.cos(out["last_pose"][t, 2] - pose[2]), 1.0, atol=1e-8)
        want = expected_obs(robot, pose, target, c_ranges(env, pose), robot.speed, omega)
        np.testing.assert_allclose(out["last_obs"][t], want, atol=2e-4, err_msg=f"step {t + 1}")
        if t < LIMIT - 1:  # inside the episode obs is the true observation
            np.testing.assert_array_equal(out["obs"][t], out["last_obs"][t])
    # After the time-out the env has reset: the robot is back at S and obs is the
    # first observation of a fresh episode, not the one the episode ended in.
    np.testing.assert_allclose(out["pose"][-1, :2], E1.start, atol=1e-6)
    np.testing.assert_allclose(out["obs"][-1], first_obs, atol=1e-6)
    assert np.abs(out["last_obs"][-1] - out["obs"][-1]).max() > 0.05
