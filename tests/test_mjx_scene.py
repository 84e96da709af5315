"""Tests for envs/mjx/, envs/layouts.py and the E1/E2 drawing in envs/render.py: the
E1/E2 MJX scenes.

References are independent of the code under test: MuJoCo's C ``mj_ray`` and
``mj_geomDistance`` on the same ``MjModel``, closed-form circle arcs, and a host-side
scripted driver that plans on the layout table. Compiles are shared: every stepping
test runs through one ``jit(vmap(step))`` per mode over ``BATCH`` E2 envs.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs import robot as rb
from envs.layouts import E1, E2, SceneLayout, check_layout
from envs.mjx.config import default_config
from envs.mjx.env import MjxSceneEnv
from envs.mjx.geometry import MoverState
from envs.mjx.mjcf import GROUP_MOVER, GROUP_OBSTACLE, RAY_GEOMGROUP
from envs.render import render_scene, rollout_html

BATCH = 256
# Where parked (zero-velocity) movers stand in E2 tests: far from the tour's route.
PARKED = np.asarray([(1.0, 4.4), (7.6, 4.4)], np.float32)
FORWARD, LEFT, RIGHT, QUICK_LEFT, QUICK_RIGHT = range(5)
# Ten actions from S (heading +x) that keep >= 0.6 m of surface clearance in E1/E2.
FREE_RUN = [
    LEFT,
    RIGHT,
    FORWARD,
    FORWARD,
    RIGHT,
    FORWARD,
    QUICK_LEFT,
    LEFT,
    QUICK_RIGHT,
    QUICK_RIGHT,
]


# ---------------------------------------------------------------------------
# Shared, compiled envs
# ---------------------------------------------------------------------------


class _Counted:
    """A function that counts its traces (Python side effects run only when tracing)."""

    def __init__(self, fn):
        self.fn, self.count = fn, 0

    def __call__(self, *args):
        self.count += 1
        return self.fn(*args)


class Compiled:
    """An env with its batched, jitted ``reset_at`` and ``step``."""

    def __init__(self, env):
        self.env = env
        self.counted_step = _Counted(jax.vmap(env.step))
        self.step = jax.jit(self.counted_step)
        self.reset_at = jax.jit(jax.vmap(env.reset_at))
        self.reset = jax.jit(jax.vmap(env.reset))

    def start(self, poses, mover_pos=None, mover_vel=None, seed=0):
        """``BATCH`` envs at ``poses [n <= BATCH, 3]`` (padded by repeating the last)."""
        poses = _pad(np.asarray(poses, np.float32))
        m = self.env.num_movers
        if mover_pos is None:
            mover_pos = np.broadcast_to(PARKED[:m], (len(poses), m, 2))
        if mover_vel is None:
            mover_vel = np.zeros_like(mover_pos)
        movers = MoverState(
            jnp.asarray(_pad(np.asarray(mover_pos, np.float32))),
            jnp.asarray(_pad(np.asarray(mover_vel, np.float32))),
        )
        keys = jax.random.split(jax.random.key(seed), BATCH)
        return self.reset_at(keys, jnp.asarray(poses), movers)

    def act(self, state, actions):
        actions = _pad(np.asarray(actions, np.int32).reshape(-1))
        return self.step(state, jnp.asarray(actions))


def _pad(rows: np.ndarray) -> np.ndarray:
    if len(rows) > BATCH:
        raise ValueError("too many rows for one batch")
    if len(rows) == BATCH:
        return rows
    return np.concatenate([rows, np.repeat(rows[-1:], BATCH - len(rows), axis=0)])


@pytest.fixture(scope="module")
def e1():
    return MjxSceneEnv(default_config("e1"))


@pytest.fixture(scope="module")
def kinematic():
    return Compiled(MjxSceneEnv(default_config("e2")))


@pytest.fixture(scope="module")
def dynamic():
    return Compiled(MjxSceneEnv(dataclasses.replace(default_config("e2"), mode="dynamic")))


@pytest.fixture(scope="module", params=["kinematic", "dynamic"])
def compiled(request, kinematic, dynamic):
    return kinematic if request.param == "kinematic" else dynamic


# ---------------------------------------------------------------------------
# Independent references
# ---------------------------------------------------------------------------


def c_ranges(env, poses, mover_xy=None):
    """MuJoCo C ``mj_ray`` ranges ``[P, S]`` for poses ``[P, 3]``; movers ``[P, M, 2]``."""
    model = env.mj_model
    data = mujoco.MjData(model)
    group = np.asarray(RAY_GEOMGROUP, np.uint8)
    robot = model.body("robot").id
    max_range = env.config.robot.max_range
    geomid = np.zeros(1, np.int32)
    out = np.zeros((len(poses), len(env.config.robot.sensor_angles)))
    for k, (x, y, theta) in enumerate(np.asarray(poses, np.float64)):
        data.qpos[:3] = (x, y, theta)
        if mover_xy is not None and env.num_movers:
            data.mocap_pos[env.mover_mocap, :2] = mover_xy[k]
        mujoco.mj_kinematics(model, data)
        origin = np.array([x, y, data.xpos[robot, 2]])
        for j, offset in enumerate(env.config.robot.sensor_angles):
            vec = np.array([math.cos(theta + offset), math.sin(theta + offset), 0.0])
            dist = mujoco.mj_ray(model, data, origin, vec, group, 1, robot, geomid)
            out[k, j] = max_range if dist < 0 or dist > max_range else dist
    return out


def c_clearance(env, xy, mover_xy=None):
    """Smallest ``mj_geomDistance`` from the robot geom to any obstacle geom, ``[P]``."""
    model = env.mj_model
    data = mujoco.MjData(model)
    robot_geom = model.geom("robot").id
    obstacles = [g for g in range(model.ngeom) if model.geom_contype[g] == 2]
    out = np.zeros(len(xy))
    for k, (x, y) in enumerate(np.asarray(xy, np.float64)):
        data.qpos[:3] = (x, y, 0.0)
        if mover_xy is not None and env.num_movers:
            data.mocap_pos[env.mover_mocap, :2] = mover_xy[k]
        mujoco.mj_kinematics(model, data)
        out[k] = min(
            mujoco.mj_geomDistance(model, data, robot_geom, g, 50.0, None) for g in obstacles
        )
    return out


def closed_form_pose(pose, v, omega, t):
    """Circle of radius v/ω (straight line when ω = 0), the exact arc of a held action."""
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


def wrap(angle):
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def random_free_poses(layout: SceneLayout, num: int, clearance: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    points = []
    while len(points) < num:
        xy = rng.uniform(0, layout.arena_size, (4 * num, 2))
        points.extend(xy[layout.clearance(xy) >= clearance])
    xy = np.asarray(points[:num])
    return np.concatenate([xy, rng.uniform(-np.pi, np.pi, (num, 1))], axis=1).astype(np.float32)


# ---------------------------------------------------------------------------
# A scripted driver: geodesic distance field on the layout + two-step lookahead
# ---------------------------------------------------------------------------

_CELL = 0.1


def distance_field(layout: SceneLayout, target, inflate: float = 0.45) -> np.ndarray:
    """8-connected geodesic distance to ``target`` over cells ``inflate`` clear, [n, n]."""
    n = int(round(layout.arena_size / _CELL))
    centres = (np.arange(n) + 0.5) * _CELL
    grid = np.stack(np.meshgrid(centres, centres, indexing="xy"), axis=-1)
    free = layout.clearance(grid) >= inflate
    dist = np.full((n, n), np.inf)
    tj, ti = int(target[1] / _CELL), int(target[0] / _CELL)
    dist[tj, ti] = 0.0
    padded = np.full((n + 2, n + 2), np.inf)
    while True:
        padded[1:-1, 1:-1] = dist
        new = dist.copy()
        for dj in (-1, 0, 1):
            for di in (-1, 0, 1):
                if dj or di:
                    shifted = padded[1 + dj : n + 1 + dj, 1 + di : n + 1 + di]
                    new = np.minimum(new, shifted + _CELL * math.hypot(dj, di))
        new = np.where(free, new, np.inf)
        new[tj, ti] = 0.0
        if np.array_equal(new, dist):
            return dist
        dist = new


def scripted_action(layout: SceneLayout, field: np.ndarray, pose, margin: float = 0.3) -> int:
    """Best first action of the 25 two-action plans that keep ``margin`` clearance."""
    n = field.shape[0]
    omegas = (0.0, 0.5, -0.5, 1.0, -1.0)
    times = np.linspace(0.125, 1.0, 8)

    def cost(p):
        i = min(max(int(p[0] / _CELL), 0), n - 1)
        j = min(max(int(p[1] / _CELL), 0), n - 1)
        return field[j, i]

    best, best_action = np.inf, FORWARD
    for action, w1 in enumerate(omegas):
        first = [closed_form_pose(pose, 0.8, w1, t) for t in times]
        if layout.clearance(np.asarray(first)[:, :2]).min() < margin:
            continue
        for w2 in omegas:
            second = [closed_form_pose(first[-1], 0.8, w2, t) for t in times]
            if layout.clearance(np.asarray(second)[:, :2]).min() < margin:
                continue
            score = min(cost(p) for p in first + second) + 0.01 * cost(second[-1])
            if score < best:
                best, best_action = score, action
    return best_action


# ---------------------------------------------------------------------------
# Layout and scene
# ---------------------------------------------------------------------------


def test_layouts_meet_spec_constraints():
    assert check_layout(E1) == []
    assert check_layout(E2) == []
    assert len(E1.boxes) == 13 and len(E1.waypoints) == 6 and E2.num_movers == 2
    assert E1.tour[-1] == E1.start
    # The checker itself flags a narrow slot, a small box and a crowded waypoint.
    bad = dataclasses.replace(
        E1, boxes=E1.boxes[:-1] + ((4.4, 3.0, 0.4, 0.4),), waypoints=((2.9, 4.0), *E1.waypoints[1:])
    )
    problems = " ".join(check_layout(bad))
    assert "apart" in problems and "outside" in problems and "P1" in problems


def test_passages_by_mujoco_geom_distance(e1):
    """Every two static boxes (walls included) touch or leave >= 1.8 m: by MuJoCo's C."""
    model = e1.mj_model
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    boxes = [
        g
        for g in range(model.ngeom)
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX and model.geom_contype[g] == 2
    ]
    assert len(boxes) == 13 + 4
    for a in range(len(boxes)):
        for b in range(a + 1, len(boxes)):
            gap = mujoco.mj_geomDistance(model, data, boxes[a], boxes[b], 10.0, None)
            assert gap <= 1e-6 or gap >= 1.8 - 1e-6, (a, b, gap)


def test_scenes_load_and_compile(e1, kinematic):
    for env, layout in ((e1, E1), (kinematic.env, E2)):
        model = env.mj_model
        assert model.nmat >= 1  # mjx.ray needs a material
        assert model.nmocap == layout.num_movers
        for k, point in enumerate(layout.waypoints):
            np.testing.assert_allclose(model.site(f"P{k + 1}").pos[:2], point, atol=1e-6)
        np.testing.assert_allclose(model.site("S").pos[:2], layout.start, atol=1e-6)
        groups = (GROUP_OBSTACLE, GROUP_MOVER)
        sensed = [g for g in range(model.ngeom) if model.geom_group[g] in groups]
        assert len(sensed) == 4 + 13 + layout.num_movers
        assert all(model.geom_contype[g] == 2 for g in sensed)
        rgba = np.where(
            model.geom_matid[sensed, None] >= 0,
            model.mat_rgba[model.geom_matid[sensed]],
            model.geom_rgba[sensed],
        )
        assert np.all(rgba[:, 3] > 0)  # mjx.ray skips alpha-0 geoms
        # Capsules, not cylinders: mjx.ray ignores cylinders.
        movers = [g for g in sensed if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE]
        assert len(movers) == layout.num_movers
        assert env.mjx_model.ngeom == model.ngeom
    assert kinematic.env.observation_size == rb.RobotConfig().observation_size
    assert kinematic.env.action_size == 5


def test_config_validation():
    with pytest.raises(ValueError, match="mode must be one of"):
        dataclasses.replace(default_config("e1"), mode="fast")
    with pytest.raises(ValueError, match="task must be one of"):
        dataclasses.replace(default_config("e1"), task="maze")
    with pytest.raises(ValueError, match="physics_substeps"):
        dataclasses.replace(default_config("e1"), physics_substeps=0)
    with pytest.raises(ValueError, match="mover_starts"):
        dataclasses.replace(E1, num_movers=1)
    with pytest.raises(ValueError, match="unknown layout"):
        default_config("e3")


def test_registry_make():
    import envs

    if "e1" not in envs.list_envs():  # until envs/__init__.py registers the scenes
        for name in ("e1", "e2"):
            envs.register(name, "envs.mjx.env:make_env", f"envs.mjx.config:default_{name}_config")
    env = envs.make("e2", mode="dynamic", task="random-goals", mover_speed=0.3)
    assert isinstance(env, MjxSceneEnv)
    assert env.config.mode == "dynamic" and env.config.task == "random-goals"
    assert env.layout.mover_speed == 0.3 and env.layout.num_movers == 2
    assert envs.default_config("e1").layout == E1


# ---------------------------------------------------------------------------
# Sensors and collisions against MuJoCo's C library
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("scene", ["e1", "e2"])
def test_ranges_at_matches_mj_ray(scene, e1, kinematic):
    env = e1 if scene == "e1" else kinematic.env
    poses = random_free_poses(env.layout, 256, clearance=0.25, seed=1)
    if scene == "e2":  # keep the poses clear of the movers at their MJCF positions
        gap = np.linalg.norm(poses[:, None, :2] - env.nominal_movers[None], axis=-1)
        poses = poses[np.all(gap > 0.5, axis=1)]
    assert len(poses) >= 200
    got = np.asarray(env.ranges_at(poses))
    want = c_ranges(
        env, poses, np.broadcast_to(env.nominal_movers, (len(poses), env.num_movers, 2))
    )
    np.testing.assert_allclose(got, want, atol=1e-3)
    assert np.mean(want < env.config.robot.max_range) > 0.3  # the test sees obstacles


def test_ranges_see_moved_movers(kinematic):
    env = kinematic.env
    poses = random_free_poses(E2, 64, clearance=0.8, seed=2)
    rng = np.random.default_rng(3)
    free = E2.free_points(0.6)
    movers = free[rng.integers(len(free), size=(64, 2))]
    # Point every robot straight at its first mover so the capsule is in view.
    delta = movers[:, 0] - poses[:, :2]
    poses[:, 2] = np.arctan2(delta[:, 1], delta[:, 0])
    gap = np.linalg.norm(poses[:, None, :2] - movers, axis=-1)
    keep = np.all(gap > 0.5, axis=1)
    poses, movers = poses[keep], movers[keep]
    got = np.asarray(env.ranges_at(poses, movers))
    np.testing.assert_allclose(got, c_ranges(env, poses, movers), atol=1e-3)
    # Where no static obstacle is closer, the centre ray reads distance minus radius.
    dist = np.linalg.norm(delta[keep], axis=-1) - E2.mover_radius
    static_only = np.asarray(env.ranges_at(poses, np.full_like(movers, -50.0)))[:, 2]
    seen = dist < static_only - 0.05
    assert seen.sum() > 10
    np.testing.assert_allclose(got[seen, 2], np.minimum(dist[seen], 4.0), atol=1e-3)
    assert np.all(got[:, 2] <= static_only + 1e-6)


def test_clearance_matches_mj_geom_distance(kinematic):
    env = kinematic.env
    rng = np.random.default_rng(4)
    xy = rng.uniform(-0.1, 12.1, (300, 2)).astype(np.float32)
    movers = np.broadcast_to(env.nominal_movers, (300, 2, 2))
    near = E2.clearance(xy) < 1.0
    assert near.sum() > 50  # many samples close to or inside obstacles
    got = np.asarray(env.clearance_at(xy, movers))
    want = c_clearance(env, xy, movers)
    outside = want > 0
    np.testing.assert_allclose(got[outside], want[outside], atol=1e-4)
    # MuJoCo reports penetration depth differently inside boxes; the sign must agree.
    np.testing.assert_array_equal(got < 0, want < 0)


# ---------------------------------------------------------------------------
# Motion
# ---------------------------------------------------------------------------


def test_kinematic_motion_matches_closed_form(kinematic):
    actions = FREE_RUN
    start = np.array([1.2, 1.2, 0.0])
    state = kinematic.start(start[None])
    pose = start.copy()
    for action in actions:
        state = kinematic.act(state, [action])
        pose = closed_form_pose(pose, 0.8, (0.0, 0.5, -0.5, 1.0, -1.0)[action], 1.0)
        got = np.asarray(state.info["robot"].pose[0])
        np.testing.assert_allclose(got[:2], pose[:2], atol=1e-4)
        assert abs(wrap(got[2] - pose[2])) < 1e-4
        assert float(state.done[0]) == 0


def test_kinematic_and_dynamic_agree_in_free_space(kinematic, dynamic):
    actions = FREE_RUN
    start = np.array([[1.2, 1.2, 0.0]])
    kin, dyn = kinematic.start(start), dynamic.start(start)
    worst = 0.0
    for action in actions:
        kin, dyn = kinematic.act(kin, [action]), dynamic.act(dyn, [action])
        assert float(kin.done[0]) == 0 and float(dyn.done[0]) == 0
        a, b = np.asarray(kin.info["robot"].pose[0]), np.asarray(dyn.info["robot"].pose[0])
        worst = max(worst, float(np.linalg.norm(a[:2] - b[:2])))
        assert abs(wrap(a[2] - b[2])) < 0.02
    assert worst < 0.03, worst  # "within a few cm over ten actions"


def _collision_cases():
    """(pose, mover0 pos, mover0 vel, action, collides): hand-placed poses in E2."""
    cases = [
        # Box 4 (x 5.45..6.75): 0.3 m of surface gap, then 0.8 m forward.
        ((4.95, 6.0, 0.0), None, None, FORWARD, True),
        ((4.95, 6.0, math.pi), None, None, FORWARD, False),
        # The south wall, head on and from 0.3 m.
        ((6.0, 0.5, -math.pi / 2), None, None, FORWARD, True),
        ((6.0, 0.5, math.pi / 2), None, None, FORWARD, False),
        # The west wall while turning into it.
        ((0.8, 2.0, math.pi), None, None, QUICK_LEFT, True),
        # A capsule 1.4 m ahead: it collides only because it moves towards the robot.
        ((7.6, 7.7, 0.0), (9.0, 7.7), (-0.4, 0.0), FORWARD, True),
        ((7.6, 7.7, 0.0), (9.0, 7.7), (0.0, 0.0), FORWARD, False),
        ((7.6, 7.7, 0.0), (9.0, 7.7), (0.4, 0.0), FORWARD, False),
        # ... and one crossing the robot's path from the side.
        ((7.6, 7.7, 0.0), (8.3, 8.4), (0.0, -0.4), FORWARD, True),
        ((7.6, 7.7, 0.0), (8.3, 8.4), (0.0, 0.0), FORWARD, False),
    ]
    # Tunnelling sweep at full speed towards box 7 (0.6 m thick, x 5.7..6.3, y ~9.3):
    # the robot collides exactly when it starts within 0.8 m of touching.
    for x in np.linspace(4.0, 5.45, 24):
        if abs(x - 4.7) > 0.02:
            cases.append(((float(x), 9.3, 0.0), None, None, FORWARD, bool(x > 4.7)))
    return cases


def test_collisions_at_hand_placed_poses(compiled):
    cases = _collision_cases()
    poses = np.asarray([c[0] for c in cases], np.float32)
    mover_pos = np.broadcast_to(PARKED, (len(cases), 2, 2)).copy()
    mover_vel = np.zeros_like(mover_pos)
    for k, (_, pos, vel, _, _) in enumerate(cases):
        if pos is not None:
            mover_pos[k, 0], mover_vel[k, 0] = pos, vel
    state = compiled.start(poses, mover_pos, mover_vel)
    assert np.all(np.asarray(compiled.env.clearance_at(poses, mover_pos)) > 0)
    out = compiled.act(state, [c[3] for c in cases])
    expected = np.asarray([c[4] for c in cases])
    collided = np.asarray(out.metrics["collision"][: len(cases)]) > 0
    np.testing.assert_array_equal(collided, expected)
    np.testing.assert_array_equal(np.asarray(out.done[: len(cases)]) > 0, expected)
    reward = np.asarray(out.metrics["reward_collision"][: len(cases)])
    np.testing.assert_allclose(reward, np.where(expected, -100.0, 0.0))
    outcome = np.asarray(out.info["path"].outcome[: len(cases)])
    np.testing.assert_array_equal(outcome[expected], rb.OUTCOME_COLLISION)
    # No tunnelling: where the robot survives it is still short of box 7.
    last = np.asarray(out.info["last_pose"][: len(cases)])
    sweep = poses[:, 1] == np.float32(9.3)
    assert np.all(last[sweep & ~expected, 0] < 5.5)


def test_no_tunnelling_through_thin_box_at_high_speed():
    """At 2 m/s one action spans the 0.6 m box; only the sub-step checks see it."""
    config = default_config("e1")
    config = dataclasses.replace(config, robot=dataclasses.replace(config.robot, speed=2.0))
    env = MjxSceneEnv(config)
    xs = np.linspace(4.55, 5.25, 16, dtype=np.float32)
    poses = np.stack([xs, np.full_like(xs, 9.3), np.zeros_like(xs)], axis=1)
    end = np.asarray([closed_form_pose(p, 2.0, 0.0, 1.0) for p in poses], np.float32)
    # The end poses alone are free: a test of only the end pose would miss every hit.
    assert np.all(np.asarray(env.clearance_at(end)) > 0)
    keys = jax.random.split(jax.random.key(0), len(xs))
    step = jax.jit(jax.vmap(env.step))
    state = jax.jit(jax.vmap(env.reset_at))(keys, jnp.asarray(poses))
    out = step(state, jnp.zeros(len(xs), jnp.int32))
    assert np.all(np.asarray(out.metrics["collision"]) == 1)
    assert np.all(np.asarray(out.info["last_pose"])[:, 0] < 5.5)


# ---------------------------------------------------------------------------
# E2's moving obstacles
# ---------------------------------------------------------------------------


def test_movers_move_stay_in_arena_and_are_seen(compiled):
    env = compiled.env
    state = compiled.reset(jax.random.split(jax.random.key(5), BATCH))
    rng = np.random.default_rng(6)
    positions, checked = [np.asarray(state.info["movers"].pos)], 0
    # The reset's ranges (static part precomputed, movers cast) against MuJoCo's C.
    poses = np.asarray(state.info["robot"].pose)[:32]
    want = c_ranges(env, poses, positions[0][:32])
    got = np.asarray(state.obs)[:32, :5] * env.config.robot.max_range
    np.testing.assert_allclose(got, want, atol=2e-3)
    for t in range(12):
        prev = state
        state = compiled.act(state, rng.integers(0, 5, BATCH))
        pos = np.asarray(state.info["movers"].pos)
        positions.append(pos)
        speed = np.linalg.norm(np.asarray(state.info["movers"].vel), axis=-1)
        np.testing.assert_allclose(speed, E2.mover_speed, rtol=1e-5)
        if t % 4 == 0 and env.config.mode == "kinematic":
            # Ranges in the observation see the movers where the state says they are.
            live = np.flatnonzero(np.asarray(state.done) == 0)[:24]
            poses = np.asarray(state.info["robot"].pose)[live]
            want = c_ranges(env, poses, pos[live])
            got = np.asarray(state.obs)[live, :5] * env.config.robot.max_range
            np.testing.assert_allclose(got, want, atol=2e-3)
            checked += len(live)
        del prev
    positions = np.stack(positions)  # [T, B, M, 2]
    r = E2.mover_radius
    assert np.all(positions >= r - 1e-5) and np.all(positions <= E2.arena_size - r + 1e-5)
    assert np.all(E2.clearance(positions.reshape(-1, 2)) >= r - 1e-4)  # never inside a box
    step_len = np.linalg.norm(np.diff(positions, axis=0), axis=-1)
    assert np.mean(step_len > 0.1) > 0.5  # they do move (bounces may pause a sub-step)
    if env.config.mode == "kinematic":
        assert checked > 40


# ---------------------------------------------------------------------------
# Tasks
# ---------------------------------------------------------------------------


def test_scripted_tour_completes_with_success(compiled):
    """Drive to each waypoint in turn (planning on the layout only): the tour succeeds."""
    fields = [distance_field(E2, p) for p in E2.tour]
    state = compiled.start(np.asarray([[*E2.start, E2.start_heading]], np.float32))
    waypoints = 0
    for _ in range(150):
        leg = int(state.info["task"].leg[0])
        np.testing.assert_allclose(np.asarray(state.info["task"].target[0]), E2.tour[leg])
        pose = np.asarray(state.info["robot"].pose[0], np.float64)
        state = compiled.act(state, [scripted_action(E2, fields[leg], pose)])
        waypoints += int(state.metrics["waypoint"][0])
        if float(state.done[0]):
            break
    assert float(state.done[0]) == 1
    assert float(state.metrics["success"][0]) == 1
    assert float(state.metrics["reward_goal"][0]) == 100
    assert float(state.info["truncation"][0]) == 0
    assert waypoints == len(E2.waypoints)
    path, legs = state.info["path"], state.info["legs"]
    assert int(path.outcome[0]) == rb.OUTCOME_SUCCESS
    assert bool(np.all(np.asarray(legs.reached[0])))
    assert int(np.sum(legs.steps[0])) == int(path.num_steps[0])
    np.testing.assert_allclose(float(np.sum(legs.length[0])), float(path.path_length[0]), rtol=1e-5)
    # Auto-reset: the next episode starts at S with P1 as its target.
    np.testing.assert_allclose(np.asarray(state.info["robot"].pose[0, :2]), E2.start, atol=1e-6)
    assert int(state.info["task"].leg[0]) == 0


def test_random_goals_task():
    config = dataclasses.replace(default_config("e1"), task="random-goals", num_goals=3)
    env = MjxSceneEnv(config)
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(7), 64))
    start = np.asarray(states.info["robot"].pose)
    target = np.asarray(states.info["task"].target)
    assert np.all(E1.clearance(start[:, :2]) >= config.goal_clearance - 1e-6)
    assert np.all(E1.clearance(target) >= config.goal_clearance - 1e-6)
    assert np.all(np.linalg.norm(target - start[:, :2], axis=-1) >= config.min_goal_distance)
    assert len(np.unique(start[:, :2].round(3), axis=0)) > 32  # random starts
    # Drive env 0 to three random goals in a row.
    step = jax.jit(env.step)
    state = jax.tree.map(lambda x: x[0], states)
    targets = []
    for _ in range(200):
        target = np.asarray(state.info["task"].target)
        if not targets or not np.array_equal(target, targets[-1]):
            targets.append(target)
            field = distance_field(E1, target)
        action = scripted_action(E1, field, np.asarray(state.info["robot"].pose, np.float64))
        state = step(state, jnp.int32(action))
        if float(state.metrics["waypoint"]):
            new = np.asarray(state.info["task"].target)
            pose = np.asarray(state.info["robot"].pose)
            assert np.linalg.norm(new - pose[:2]) >= config.min_goal_distance
        if float(state.done):
            break
    assert float(state.metrics["success"]) == 1
    assert len(targets) == 3 and int(np.sum(np.asarray(state.info["legs"].reached))) == 3


# ---------------------------------------------------------------------------
# Batching, pictures
# ---------------------------------------------------------------------------


def test_vmapped_step_no_nan_and_traces_once(compiled):
    state = compiled.reset(jax.random.split(jax.random.key(8), BATCH))
    rng = np.random.default_rng(9)
    dones = 0.0
    for _ in range(6):
        state = compiled.act(state, rng.integers(0, 5, BATCH))
        for leaf in jax.tree.leaves((state.obs, state.reward, state.metrics, state.info)):
            if jnp.issubdtype(leaf.dtype, jnp.floating):
                assert not np.any(np.isnan(np.asarray(leaf)))
        dones += float(np.sum(state.done))
    assert state.obs.shape == (BATCH, compiled.env.observation_size)
    assert state.reward.shape == (BATCH,) and state.obs.dtype == jnp.float32
    assert dones > 0  # random actions hit something: resets ran inside the batch
    assert compiled.counted_step.count == 1


def test_render_scene_and_html(tmp_path, kinematic):
    env = kinematic.env
    poses = np.asarray([[1.2 + 0.8 * t, 1.2, 0.0] for t in range(4)])
    movers = np.repeat(env.nominal_movers[None], 4, axis=0)
    png = render_scene(
        tmp_path / "e2.png", E2, trajectories={"scripted": poses}, mover_paths=movers
    )
    assert png.exists() and png.stat().st_size > 1000
    page = rollout_html(env, poses, movers)
    assert "<html" in page.lower()


def test_c_peer_benchmark_runs():
    from experiments.bench.mjx_peer import peer_steps_per_second

    for mode in ("kinematic", "dynamic"):
        result = peer_steps_per_second("e2", mode, 4, num_steps=2, repeats=1)
        assert result["env_steps_per_s"] > 0 and 0.0 <= result["collision_rate"] <= 1.0
        assert result["mode"] == mode and result["num_envs"] == 4
    with pytest.raises(ValueError, match="mode"):
        peer_steps_per_second("e1", "fast", 1)


def test_brax_wrappers_compose(e1):
    """brax's Vmap + Episode wrappers trace over the env (keys they add survive a step).

    ``eval_shape`` traces without compiling; a structure mismatch would raise here.
    """
    from brax.envs.wrappers import training

    wrapped = training.EpisodeWrapper(training.VmapWrapper(e1), episode_length=2, action_repeat=1)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    # brax's wrappers mix int32 and float32, which strict promotion rejects.
    with jax.numpy_dtype_promotion("standard"):
        state = jax.eval_shape(wrapped.reset, keys)
        after = jax.eval_shape(wrapped.step, state, jax.ShapeDtypeStruct((2,), jnp.int32))
    assert after.obs.shape == (2, e1.observation_size)
    assert {"steps", "episode_metrics", "robot", "task"} <= set(after.info)
