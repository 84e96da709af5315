"""envs/drivable_length.py: the robot's own shortest drivable length, against references
that do not use the lattice search: closed forms on open maps, an exhaustive search of
every action sequence in the env itself, the A* length where the turning radius forces
a longer path; the refinement, the layout header and the SPL against it."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import drivable_length as drivable
from envs import grid_geometry, map_files, maps, planning
from envs import robot as rb
from envs.reward import RewardConfig
from envs.robot import PathMetrics
from experiments.report import _section_row, aggregate, episode_metrics, pooled
from nddqn_jax.evaluate import EvalResult

ROBOT = maps.motion_robot(rb.RobotConfig())
STEP = ROBOT.speed * ROBOT.action_duration  # metres of one full step


def walled(width: int, height: int) -> np.ndarray:
    """``[height, width]`` bool: border walls around free cells."""
    occ = np.zeros((height, width), bool)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    return occ


def replay(env, actions) -> tuple[bool, float, int]:
    """``(success, path length, steps)`` of ``actions`` from the env's start."""
    state = env.reset(jax.random.key(0))
    step = jax.jit(env.step)
    for k, action in enumerate(actions):
        state = step(state, jnp.int32(action))
        if bool(state.done):
            path = state.info["path"]
            return bool(state.metrics["success"]), float(path.path_length), k + 1
    return False, math.nan, len(actions)


def exhaustive(env, max_depth: int) -> dict[int, float]:
    """``{steps: shortest path length of the successes at that many steps}`` over every
    action sequence of up to ``max_depth`` steps, stepped in ``env`` itself (no pruning,
    no lattice); a sequence stops at its episode's end."""
    num_actions = env.action_size
    states = jax.tree.map(lambda x: x[None], env.reset(jax.random.key(0)))
    step = jax.vmap(env.step)
    found: dict[int, float] = {}
    for depth in range(1, max_depth + 1):
        count = states.obs.shape[0]
        states = jax.tree.map(lambda x: jnp.repeat(x, num_actions, axis=0), states)
        actions = jnp.tile(jnp.arange(num_actions, dtype=jnp.int32), count)
        states = jax.jit(step)(states, actions)
        success = np.asarray(states.metrics["success"]) > 0
        if success.any():
            found[depth] = float(np.min(np.asarray(states.info["path"].path_length)[success]))
        running = np.nonzero(np.asarray(states.done) == 0)[0]
        states = jax.tree.map(lambda x, keep=running: x[keep], states)
    return found


# ---------------------------------------------------------------------------
# Closed forms and independent searches


@pytest.mark.parametrize("distance", [5, 8])
def test_straight_ahead_is_whole_steps_until_within_the_goal_radius(distance):
    # Target straight ahead on an open map: the robot drives straight, each step a
    # full 0.8 m, until it comes within the goal radius. Nothing shorter exists (a
    # step moves the robot at most 0.8 m), and the walls are too far for the last step
    # to end in a collision, so the length is whole steps.
    occ = walled(distance + 5, 7)
    start = np.asarray([1.5, 3.5, 0.0], np.float32)
    target = np.asarray([1.5 + distance, 3.5], np.float32)
    steps = math.ceil((distance - ROBOT.goal_radius) / STEP)
    result = drivable.drivable_length(occ, start, target, ROBOT)
    assert result.fewest_steps == steps == len(result.actions)
    assert result.length == pytest.approx(steps * STEP, abs=1e-5)
    astar = planning.shortest_path_length(occ, start[:2], target, radius=ROBOT.radius)
    assert astar == pytest.approx(distance, abs=1e-9)  # A* runs to the target's centre


def test_a_collision_after_the_target_shortens_the_last_step():
    # A corridor ending in a wall, a goal radius of 0.3 m: the target counts as reached
    # 0.3 m before its centre and the wall stops the disc 0.3 m after it, 0.6 m apart,
    # so the last step reaches the target and then collides; the env counts it up to
    # its last free sub-step (every 0.1 m). From x = 1.55 the target at x = 7.5 is
    # reached after ceil((7.2 - 1.55) / 0.8) = 8 steps; the eighth starts at 7.15 and
    # is free up to 7.75 (7.85 puts the disc 0.05 m into the wall at x = 8).
    robot = rb.RobotConfig(goal_radius=0.3)
    occ = walled(9, 3)
    start = np.asarray([1.55, 1.5, 0.0], np.float32)
    target = np.asarray([7.5, 1.5], np.float32)
    result = drivable.drivable_length(occ, start, target, robot)
    assert result.fewest_steps == 8
    assert result.length == pytest.approx(7 * STEP + 0.6, abs=1e-5)


# A room where the start faces away from its target's corner (drawn as the file reads).
ROOM = """\
XXXXXX
X...TX
X....X
XS...X
XXXXXX
"""


def test_equals_an_exhaustive_search_in_the_env(tmp_path):
    path = tmp_path / "room.txt"
    path.write_text(ROOM)
    layout = map_files.load_map(path)
    env = envs.make("grid-file", map_path=str(path))
    assert env.drivable_length == layout.drivable_length
    found = exhaustive(env, layout.fewest_steps + 1)
    fewest = min(found)
    assert layout.fewest_steps == fewest
    assert layout.drivable_length == pytest.approx(found[fewest], abs=1e-4)
    # One more step never drives a shorter path (every step but the last is a full one).
    assert all(length >= found[fewest] - 1e-6 for length in found.values())
    # The stored plan is the certificate's; the drivable one replays to its length.
    result = drivable.drivable_length(
        layout.occupancy,
        map_files.start_pose(layout.start, layout.target),
        map_files.cell_centre(layout.target),
        ROBOT,
    )
    success, length, steps = replay(env, result.actions)
    assert success and steps == result.fewest_steps
    assert length == pytest.approx(result.length, abs=1e-5)


def test_the_turning_radius_makes_the_drivable_length_longer_than_astar():
    # The start faces away from a target 3 m behind it. A* ignores the heading and the
    # turning radius: 3 m. The robot must first turn round on arcs of radius at least
    # 0.8 m: half a circle of that radius alone is 0.8 π ≈ 2.5 m, after which the
    # target is still more than 3 m away, less the 0.5 m goal radius.
    occ = walled(10, 7)
    start = np.asarray([3.5, 2.5, math.pi], np.float32)
    target = np.asarray([6.5, 2.5], np.float32)
    astar = planning.shortest_path_length(occ, start[:2], target, radius=ROBOT.radius)
    assert astar == pytest.approx(3.0, abs=1e-9)
    result = drivable.drivable_length(occ, start, target, ROBOT)
    assert result.length > astar + 0.8 * math.pi


def test_refinement_levels_halve_the_lattice_and_keep_the_best():
    occ = walled(10, 7)
    start = np.asarray([3.5, 2.5, math.pi], np.float32)
    target = np.asarray([6.5, 2.5], np.float32)
    refine = drivable.RefineConfig(min_levels=3, max_levels=3, tolerance=0.5)
    result = drivable.drivable_length(occ, start, target, ROBOT, refine=refine)
    levels = result.levels
    assert [lv.cell for lv in levels] == [0.25, 0.125, 0.0625]
    assert [lv.num_headings for lv in levels] == [24, 48, 96]
    assert result.length == min(lv.length for lv in levels)
    best = np.minimum.accumulate([lv.length for lv in levels])
    assert np.all(np.diff(best) <= 0)
    # Every level's plan is drivable: stepping it with the robot reaches the target, and
    # its path length is the level's (so each level is a true upper bound).
    for level in levels:
        state = _robot_replay(occ, start, target, level.actions)
        assert state[0] and state[1] == pytest.approx(level.length, abs=1e-5)


def _robot_replay(occ, start, target, actions) -> tuple[bool, float]:
    """``(reached on the last action, path length)`` of ``actions`` by ``robot_step``
    on ``occ``, every earlier action collision-free."""
    occ_j = jnp.asarray(occ)
    reward = RewardConfig.paper()

    def one(state, action):
        return rb.robot_step(
            ROBOT,
            reward,
            state,
            action,
            jnp.asarray(target),
            jax.random.key(0),
            lambda p: grid_geometry.pose_ranges(occ_j, ROBOT, p),
            lambda ps: grid_geometry.disc_collides(occ_j, ps[:, :2], ROBOT.radius),
        )

    step = jax.jit(one)
    state = rb.RobotState(
        pose=jnp.asarray(start),
        velocity=jnp.zeros((2,), jnp.float32),
        distance=jnp.zeros((), jnp.float32),
        safe=jnp.ones((), bool),
        metrics=rb.PathMetrics.zeros(),
        frames=None,
    )
    for k, action in enumerate(actions):
        out = step(state, jnp.int32(action))
        last = k == len(actions) - 1
        if bool(out.reached) != last or (not last and bool(out.collided)):
            return False, math.nan
        state = out.state
    return True, float(state.metrics.path_length)


def test_refine_config_and_robot_checks():
    with pytest.raises(ValueError, match="tolerance"):
        drivable.RefineConfig(tolerance=0.0)
    with pytest.raises(ValueError, match="min_levels"):
        drivable.RefineConfig(min_levels=1)
    with pytest.raises(ValueError, match="max_levels"):
        drivable.RefineConfig(min_levels=3, max_levels=2)
    with pytest.raises(ValueError, match="cell"):
        drivable.RefineConfig(cell=-1.0)
    occ = walled(8, 5)
    start, target = np.asarray([1.5, 2.5, 0.0], np.float32), np.asarray([6.5, 2.5], np.float32)
    with pytest.raises(ValueError, match="max_expanded"):
        drivable.drivable_length(
            occ, start, target, ROBOT, refine=drivable.RefineConfig(max_expanded=3)
        )
    mixed = rb.RobotConfig(omegas=(0.0, 0.5), speeds=(0.8, 0.4))
    with pytest.raises(ValueError, match="one forward speed"):
        drivable.drivable_length(occ, start, target, mixed)
    spin = rb.RobotConfig(omegas=(0.0, 1.0), speeds=(0.8, 0.0))
    with pytest.raises(ValueError, match="stop"):
        drivable.drivable_length(occ, start, target, spin)
    blocked = occ.copy()
    blocked[:, 4] = True
    with pytest.raises(ValueError, match="no drivable plan"):
        drivable.drivable_length(blocked, start, target, ROBOT)


# ---------------------------------------------------------------------------
# Layout headers


def test_header_round_trip_and_old_headers():
    layout = maps.load_layout("grid10")
    assert layout.drivable_length is not None
    text = maps.format_layout(layout)
    assert text == (maps.MAPS_DIR / "grid10.txt").read_text()
    assert maps.parse_layout(text).drivable_length == layout.drivable_length
    # A header written before the field existed reads as None and writes no line.
    old = "".join(line for line in text.splitlines(True) if "drivable_length" not in line)
    parsed = maps.parse_layout(old)
    assert parsed.drivable_length is None
    assert maps.format_layout(parsed) == old


def test_committed_grid10_header_is_its_drivable_length():
    layout = maps.load_layout("grid10")
    recomputed = maps.with_drivable_length(layout, rb.RobotConfig())
    assert layout.drivable_length == recomputed.drivable_length
    assert layout.drivable_length <= layout.fewest_steps * STEP + 1e-4


def test_grid_env_exposes_it_only_where_it_holds():
    env = envs.make("grid10")
    assert env.drivable_length == maps.load_layout("grid10").drivable_length
    assert envs.make("grid10", task="random-pairs").drivable_length is None
    slower = envs.make("grid10", speed=0.5)
    assert slower.drivable_length is None  # the header holds for the default motion


# ---------------------------------------------------------------------------
# SPL against it


def _result(outcome, path_length):
    n = len(outcome)
    path = PathMetrics(
        num_steps=np.full(n, 10, np.int32),
        path_length=np.asarray(path_length, np.float32),
        num_turns=np.zeros(n, np.int32),
        curvature_sum=np.zeros(n, np.float32),
        outcome=np.zeros(n, np.int32),
    )
    return EvalResult(
        np.zeros(n, np.float32),
        np.full(n, 10, np.int32),
        np.asarray(outcome, np.int8),
        path,
        np.zeros((1, n, 3), np.float32),
    )


def test_spl_against_both_references():
    # A* 10 m, drivable 8 m. Successes at 12 m and 9 m, one collision.
    result = _result([0, 0, 1], [12.0, 9.0, 3.0])
    metrics = episode_metrics(result, 10.0, drivable_length=8.0)
    assert metrics["spl"] == pytest.approx((10 / 12 + 1.0 + 0.0) / 3)
    assert metrics["spl_drivable"] == pytest.approx((8 / 12 + 8 / 9 + 0.0) / 3)
    assert metrics["length_ratio_drivable"] == pytest.approx((12 / 8 + 9 / 8) / 2)
    assert "spl_drivable" not in episode_metrics(result, 10.0)
    # Per-episode references (random pairs) never get the map's drivable length.
    pairs = result._replace(shortest=np.asarray([10.0, 10.0, 10.0]))
    assert "spl_drivable" not in episode_metrics(pairs, None, drivable_length=8.0)
    batched = jax.tree.map(lambda x: np.asarray(x)[None], result)
    row = _section_row("main", {"aggregate": aggregate([metrics]), "pooled": pooled(batched)})
    cells = [cell.strip() for cell in row.strip("|").split("|")]
    assert cells[-2:] == [f"{metrics['spl']:.3f}", f"{metrics['spl_drivable']:.3f}"]
