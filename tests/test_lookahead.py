"""The privileged look-ahead planner (`envs.lookahead`) and the scene distance field.

The field is checked against the straight line around one box, computed by hand; the
planner on E1's tour (solvable: the lattice planner certifies it) and on a mover
placed head-on in its way.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import lookahead, planning
from envs.grid_geometry import field_lookup
from envs.layouts import SceneLayout
from nddqn_jax.evaluate import make_evaluate


def test_scene_field_goes_around_a_box():
    # A 2 x 2 m box centred at (5, 5) of a 10 m arena; target at (8, 5), start at (2, 5).
    layout = SceneLayout(name="one-box", arena_size=10.0, boxes=((5.0, 5.0, 2.0, 2.0),),
                         start=(2.0, 5.0), waypoints=((8.0, 5.0),))  # fmt: skip
    field = planning.scene_distance_field(layout, np.asarray([8.0, 5.0]), radius=0.2)
    lookup = lambda xy: float(field_lookup(jnp.asarray(field), jnp.asarray(xy, jnp.float32), 0.1))
    # Around the box's corner inflated by the robot radius: two tangents and an arc;
    # bounded below by the path through the corners (4, 6.2) and (6, 6.2).
    corners = math.hypot(2.0, 1.2) + 2.0 + math.hypot(2.0, 1.2)
    assert corners - 0.05 <= lookup([2.0, 5.0]) <= corners / math.cos(math.pi / 8) + 0.05
    assert lookup([8.0, 7.0]) == pytest.approx(2.0, abs=0.05)  # open line of sight


def test_scene_fields_of_several_targets_are_each_targets_own():
    # One graph for three targets: each field is zero at its own target, reads the
    # straight line across open floor, and is the one-target field to the bit.
    layout = SceneLayout(name="one-box", arena_size=10.0, boxes=((5.0, 5.0, 2.0, 2.0),),
                         start=(2.0, 5.0), waypoints=((8.0, 5.0),))  # fmt: skip
    targets = np.asarray([[8.0, 5.0], [2.0, 2.0], [5.0, 8.5]])
    fields = planning.scene_distance_fields(layout, targets, radius=0.2)
    assert fields.shape == (3, 100, 100) and fields.dtype == np.float32
    for target, field in zip(targets, fields, strict=True):
        lookup = lambda xy, f=field: float(
            field_lookup(jnp.asarray(f), jnp.asarray(xy, jnp.float32), 0.1)
        )
        assert lookup(target) == pytest.approx(0.0, abs=0.08)  # nodes 0.05 m off
        assert lookup(target + [0.0, 1.0]) == pytest.approx(1.0, abs=0.05)  # open floor
        np.testing.assert_array_equal(
            field, planning.scene_distance_field(layout, target, radius=0.2)
        )
    assert not np.array_equal(fields[0], fields[1])


def test_the_planner_refuses_tasks_it_cannot_plan():
    with pytest.raises(ValueError, match="tour task"):
        lookahead.make_lookahead(envs.make("e1", task="random-goals"))
    robot = envs.make("e1").config.robot
    import dataclasses

    noisy = envs.make("e1", robot=dataclasses.replace(robot, range_noise_std=0.05))
    with pytest.raises(ValueError, match="deterministic"):
        lookahead.make_lookahead(noisy)


def test_the_planner_completes_the_e1_tour():
    env = envs.make("e1")
    act = lookahead.make_lookahead(env, horizon=3)  # 2 is too short to turn away in time
    policy = lambda params, states: jax.vmap(act)(states)  # noqa: E731
    evaluate = make_evaluate(
        env, policy, 1, env.config.robot.max_episode_steps + 1, sees_state=True
    )
    result = jax.device_get(jax.jit(evaluate)(None, jax.random.PRNGKey(0)))
    assert int(result.outcome[0]) == 0  # success
    assert int(result.legs_reached[0]) == len(env.config.layout.tour)
