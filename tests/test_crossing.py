"""Crossing starts on E2 (SceneConfig.crossing_share, --train-crossing): the first
bouncing mover starts on a course across the robot's straight line to its first target.

Each reset is checked against a numpy reconstruction from the outputs alone: where the
mover's course meets the robot's segment (a share `u` of the way along), the ideal start
`mover_speed * t` from there at right angles (`t` the robot's straight-line time at top
speed), the nearest free start point to it by brute force over the layout's own lattice,
and the mover's time to the crossing."""

from __future__ import annotations

import argparse

import jax
import numpy as np
import pytest

import envs
from experiments import robot_options

N = 256


def _resets(share: float, task: str = "random-goals", seed: int = 0, n: int = N):
    env = envs.make("e2", crossing_share=share, task=task)
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    state = jax.jit(jax.vmap(env.reset))(keys)
    movers = state.info["movers"]
    return (
        env,
        np.asarray(state.info["robot"].pose, np.float64)[:, :2],
        np.asarray(state.info["task"].target, np.float64),
        np.asarray(movers.pos, np.float64),
        np.asarray(movers.vel, np.float64),
    )


def _crosses(env, robot, target, start, vel) -> bool:
    """Whether one mover's start and velocity are a crossing start (module docstring)."""
    layout = env.layout
    speed, top = layout.mover_speed, env.config.robot.speed_scale
    line = target - robot
    matrix = np.stack([line, -vel], axis=1)
    if abs(np.linalg.det(matrix)) < 1e-9:
        return False
    u, time = np.linalg.solve(matrix, start - robot)
    if not (0.3 - 1e-4 <= u <= 1 + 1e-4 and time > 0):
        return False
    cross_at = robot + u * line
    length = np.linalg.norm(line)
    normal = np.array([-line[1], line[0]]) / length
    table = layout.free_points(env.config.mover_clearance).astype(np.float64)
    for side in (1.0, -1.0):
        ideal = cross_at + side * normal * (speed / top) * u * length
        nearest = table[np.argmin(np.linalg.norm(table - ideal, axis=1))]
        if np.allclose(nearest, start, atol=1e-4):
            # The mover reaches the crossing after its own distance at its speed.
            return bool(np.isclose(time, np.linalg.norm(cross_at - start) / speed, atol=1e-3))
    return False


def test_crossing_starts_match_the_numpy_reconstruction():
    env, robot, target, pos, vel = _resets(1.0)
    crossing = [_crosses(env, robot[i], target[i], pos[i, 0], vel[i, 0]) for i in range(N)]
    # Every start keeps its distance from the robot and the movers' speed.
    assert np.all(
        np.linalg.norm(pos[:, 0] - robot, axis=1) >= env.config.mover_start_distance - 1e-5
    )
    np.testing.assert_allclose(np.linalg.norm(vel, axis=-1), env.layout.mover_speed, rtol=1e-5)
    # A random start where the crossing one would be too near the robot (short legs).
    assert np.mean(crossing) > 0.9
    # The same keys without crossing starts: the reconstruction does not fit them.
    env0, robot0, target0, pos0, vel0 = _resets(0.0)
    plain = [_crosses(env0, robot0[i], target0[i], pos0[i, 0], vel0[i, 0]) for i in range(N)]
    assert np.mean(plain) < 0.05
    # Only the first mover moves onto the course; the others keep their random starts.
    np.testing.assert_array_equal(pos[:, 1:], pos0[:, 1:])
    np.testing.assert_array_equal(vel[:, 1:], vel0[:, 1:])
    np.testing.assert_array_equal(robot, robot0)


def test_the_share_of_crossing_starts_follows_the_option():
    env, robot, target, pos, vel = _resets(0.5, seed=3, n=512)
    share = np.mean([_crosses(env, robot[i], target[i], pos[i, 0], vel[i, 0]) for i in range(512)])
    assert 0.38 < share < 0.58  # about 0.5 less the short legs' random starts


def test_the_tour_crosses_on_its_first_leg():
    env, robot, target, pos, vel = _resets(1.0, task="tour", n=32)
    np.testing.assert_allclose(target, np.broadcast_to(env.layout.tour[0], target.shape))
    crossing = [_crosses(env, robot[i], target[i], pos[i, 0], vel[i, 0]) for i in range(32)]
    # S and P1 lie along the arena's edge: a start drawn outside it moves to the nearest
    # free point, and where that is too near the robot the mover starts at random.
    assert np.mean(crossing) > 0.75


def test_bad_shares_and_scenes_are_refused():
    for bad in (-0.1, 1.5):
        with pytest.raises(ValueError, match="crossing_share"):
            envs.make("e2", crossing_share=bad)
    with pytest.raises(ValueError, match="crossing_share needs a bouncing mover"):
        envs.make("e2-patrol", crossing_share=0.5)
    with pytest.raises(ValueError, match="crossing_share needs a bouncing mover"):
        envs.make("e1", crossing_share=0.5)  # no movers at all


def _options(**given):
    return argparse.Namespace(**{"train_movers": None, "train_clutter": None, **given})


def test_train_crossing_option_gives_the_training_scenes_share():
    assert robot_options.train_overrides(_options(train_crossing=0.5), "e2") == {
        "crossing_share": 0.5
    }
    both = robot_options.train_overrides(_options(train_crossing=1.0, train_movers=6), "e2")
    assert both["crossing_share"] == 1.0 and both["num_movers"] == 6
    assert "crossing_share" not in robot_options.train_overrides(_options(), "e2")
    for bad in ("-0.5", "2", "nan"):
        with pytest.raises(ValueError, match="--train-crossing must be a share"):
            robot_options.train_overrides(_options(train_crossing=float(bad)), "e2")
    for scene in ("e1", "e2-patrol", "grid10"):
        with pytest.raises(ValueError, match="--train-crossing needs e2"):
            robot_options.train_overrides(_options(train_crossing=0.5), scene)


def test_evaluations_keep_the_scenes_own_starts():
    from experiments import cli, common, config, pipeline
    from experiments.defaults import E2

    argv = ["--train-crossing", "0.5", "--quick"]
    args = config.from_args(E2, common.build_parser(E2, "test").parse_args(argv))
    spec = common.run_spec(E2, args)
    assert spec.train_only_overrides["crossing_share"] == 0.5
    assert spec.cli["train_crossing"] == 0.5  # recorded, so --resume reads it back
    assert "crossing_share" not in spec.env_overrides
    session = cli.Session("test")
    train_env = pipeline.training_env(session, spec)
    assert train_env.config.crossing_share == 0.5
    # The training task's greedy evaluation: the scene's own random starts.
    assert pipeline.training_task_env(session, spec, train_env).config.crossing_share == 0.0
