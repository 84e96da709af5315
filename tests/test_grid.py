"""envs/grid.py, envs/grid_geometry.py, envs/planning.py, envs/lattice_search.py, envs/maps:
geometry vs brute force, maps, env contract."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import networkx as nx
import numpy as np
import pytest

import envs
from envs import grid, grid_geometry, lattice_search, maps, planning
from envs import robot as rb
from envs.reward import RewardConfig

COMMITTED = ("grid10", "grid20", "grid30")
CFG = rb.RobotConfig()


@pytest.fixture(scope="module")
def grid_envs():
    return {name: envs.make(name) for name in COMMITTED}


def walled(height: int, width: int) -> np.ndarray:
    occ = np.zeros((height, width), dtype=bool)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    return occ


# ---------------------------------------------------------------------------
# Independent references (numpy only)
# ---------------------------------------------------------------------------


def dense_ray_ranges(occ: np.ndarray, pose: np.ndarray, max_range: float, step: float = 1e-3):
    """First occupied sample along each ray, sampling every `step` metres."""
    height, width = occ.shape
    t = np.arange(0.0, max_range + step, step)
    out = []
    for offset in CFG.sensor_angles:
        angle = pose[2] + offset
        xs = pose[0] + t * math.cos(angle)
        ys = pose[1] + t * math.sin(angle)
        i, j = np.floor(xs).astype(int), np.floor(ys).astype(int)
        inside = (i >= 0) & (i < width) & (j >= 0) & (j < height)
        hit = ~inside
        hit[inside] = occ[j[inside], i[inside]]
        first = np.argmax(hit) if hit.any() else None
        out.append(min(t[first], max_range) if first is not None else max_range)
    return np.asarray(out)


def brute_clearance(occ: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Distance from each point [N, 2] to the nearest occupied cell square."""
    js, is_ = np.nonzero(occ)
    px, py = points[:, 0:1], points[:, 1:2]
    gap_x = np.maximum(np.maximum(is_[None, :] - px, px - (is_[None, :] + 1)), 0.0)
    gap_y = np.maximum(np.maximum(js[None, :] - py, py - (js[None, :] + 1)), 0.0)
    return np.sqrt(gap_x**2 + gap_y**2).min(axis=1)


def random_free_poses(occ: np.ndarray, count: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    height, width = occ.shape
    poses = []
    while len(poses) < count:
        xy = rng.uniform([1.0, 1.0], [width - 1.0, height - 1.0], size=(4 * count, 2))
        ok = brute_clearance(occ, xy) > CFG.radius
        theta = rng.uniform(-math.pi, math.pi, size=ok.sum())
        poses.extend(np.column_stack([xy[ok], theta]))
    return np.asarray(poses[:count], dtype=np.float32)


# ---------------------------------------------------------------------------
# Ranges
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", COMMITTED)
def test_ranges_match_dense_sampling(grid_envs, name):
    env = grid_envs[name]
    occ = env.occupancy
    poses = random_free_poses(occ, 60, seed=len(name))
    got = np.asarray(env.ranges_at(poses))
    assert got.shape == (60, 5) and got.dtype == np.float32
    expected = np.stack([dense_ray_ranges(occ, p.astype(np.float64), CFG.max_range) for p in poses])
    np.testing.assert_allclose(got, expected, atol=2e-3)
    assert (got < CFG.max_range).any() and (got == CFG.max_range).any()  # both cases seen


def test_ranges_exact_axis_aligned_and_diagonal():
    occ = jnp.asarray(walled(5, 5))
    pose = jnp.asarray([1.5, 2.25, 0.0], jnp.float32)
    got = np.asarray(grid_geometry.pose_ranges(occ, CFG, pose))
    # -90°: floor at y = 1; -45°: x = 1.5 + t/√2 hits y = 1 first; 0°: wall x = 4;
    # +45°: y = 4 at t = 1.75√2; +90°: y = 4.
    expected = [1.25, 1.25 * math.sqrt(2), 2.5, 1.75 * math.sqrt(2), 1.75]
    np.testing.assert_allclose(got, np.minimum(expected, 4.0), atol=1e-5)
    # Inside an occupied cell the range is 0; beyond max_range it is capped.
    assert np.all(
        np.asarray(grid_geometry.pose_ranges(occ, CFG, jnp.asarray([0.5, 0.5, 0.3]))) == 0.0
    )
    big = walled(12, 12)
    capped = np.asarray(
        grid_geometry.pose_ranges(jnp.asarray(big), CFG, jnp.asarray([1.5, 6.0, 0.0]))
    )
    assert capped[2] == CFG.max_range


# ---------------------------------------------------------------------------
# Collisions
# ---------------------------------------------------------------------------


def test_collisions_at_hand_placed_poses():
    occ = np.zeros((5, 5), dtype=bool)
    occ[2, 2] = True  # the cell [2, 3] x [2, 3]
    cases = {
        (1.75, 2.5): False,  # 0.25 m from the left face
        (1.85, 2.5): True,  # 0.15 m
        (2.5, 3.19): True,  # 0.19 m above the top face
        (2.5, 3.21): False,
        (1.85, 1.85): False,  # 0.212 m from the corner (2, 2)
        (1.88, 1.88): True,  # 0.170 m
        (2.5, 2.5): True,  # inside
        (4.5, 4.5): False,
        (-0.5, 2.5): True,  # outside the map counts as occupied
    }
    points = np.asarray(list(cases), dtype=np.float32)
    got = np.asarray(grid_geometry.disc_collides(jnp.asarray(occ), jnp.asarray(points), CFG.radius))
    np.testing.assert_array_equal(got, list(cases.values()))


def test_collisions_match_brute_force(grid_envs):
    occ = grid_envs["grid20"].occupancy
    rng = np.random.default_rng(0)
    points = rng.uniform(0.0, 20.0, size=(4000, 2)).astype(np.float32)
    expected = brute_clearance(occ, points.astype(np.float64)) < CFG.radius
    got = np.asarray(grid_envs["grid20"].collides_at(points))
    np.testing.assert_array_equal(got, expected)


def _grid_step_fn(occ: np.ndarray, cfg: rb.RobotConfig, target=(100.0, 100.0)):
    occ_j = jnp.asarray(occ)

    def one(state, action):
        return rb.robot_step(
            cfg,
            RewardConfig(),
            state,
            action,
            jnp.asarray(target, jnp.float32),
            jax.random.key(0),
            lambda p: grid_geometry.pose_ranges(occ_j, cfg, p),
            lambda ps: grid_geometry.disc_collides(occ_j, ps[:, :2], cfg.radius),
        )

    return jax.jit(jax.vmap(one))


def _start_states(occ, cfg, poses):
    occ_j = jnp.asarray(occ)
    reset = jax.vmap(
        lambda p: rb.robot_reset(
            cfg,
            p,
            jnp.asarray([100.0, 100.0]),
            jax.random.key(0),
            lambda q: grid_geometry.pose_ranges(occ_j, cfg, q),
        )[0]
    )
    return reset(jnp.asarray(poses, jnp.float32))


def test_no_tunnelling_through_a_one_cell_wall():
    occ = walled(8, 14)
    occ[1:-1, 7] = True  # a 1 m thick wall at x in [7, 8]
    rng = np.random.default_rng(0)
    count = 64
    poses = np.column_stack(
        [rng.uniform(1.3, 6.7, count), rng.uniform(1.3, 6.7, count), rng.uniform(-0.6, 0.6, count)]
    )
    step = _grid_step_fn(occ, CFG)
    state = _start_states(occ, CFG, poses)
    ever_collided = np.zeros(count, dtype=bool)
    for _ in range(12):
        out = step(state, jnp.zeros((count,), jnp.int32))  # full speed ahead
        ever_collided |= np.asarray(out.collided)
        x = np.asarray(out.state.pose[:, 0])
        assert np.all(x[~ever_collided] < 7.0 - CFG.radius + 1e-6)
        assert np.all(x < 7.0)
        state = out.state
    assert ever_collided.mean() > 0.5


def test_substeps_catch_corner_clipping():
    # One obstacle cell; a straight 0.8 m step passes 0.15 m from its corner: both
    # ends are clear, the middle is not. One check per step would miss it.
    occ = np.zeros((6, 6), dtype=bool)
    occ[3, 3] = True
    heading = -math.pi / 4
    mid = np.array([3.0, 3.0]) + 0.15 * np.array([-math.sqrt(0.5), -math.sqrt(0.5)])
    start = mid - 0.4 * np.array([math.cos(heading), math.sin(heading)])
    pose = np.array([[start[0], start[1], heading]])
    for substeps, expect in ((1, False), (CFG.num_substeps, True)):
        cfg = dataclasses.replace(CFG, num_substeps=substeps)
        out = _grid_step_fn(occ, cfg)(_start_states(occ, cfg, pose), jnp.zeros((1,), jnp.int32))
        assert bool(out.collided[0]) is expect


# ---------------------------------------------------------------------------
# Committed maps and planners
# ---------------------------------------------------------------------------


def networkx_shortest(occ: np.ndarray, start, target, radius: float, res: float = 0.2) -> float:
    """8-connected A* (networkx) on nodes whose clearance >= radius, no corner cutting."""
    height, width = occ.shape
    nx_, ny_ = round(width / res), round(height / res)
    centres = (np.arange(nx_) + 0.5) * res, (np.arange(ny_) + 0.5) * res
    gx, gy = np.meshgrid(centres[0], centres[1])
    free = (brute_clearance(occ, np.column_stack([gx.ravel(), gy.ravel()])) >= radius).reshape(
        ny_, nx_
    )
    g = nx.Graph()
    for b in range(ny_):
        for a in range(nx_):
            if not free[b, a]:
                continue
            for db, da in ((0, 1), (1, 0), (1, 1), (1, -1)):
                nb, na = b + db, a + da
                if not (0 <= nb < ny_ and 0 <= na < nx_) or not free[nb, na]:
                    continue
                if db and da and not (free[b, na] and free[nb, a]):
                    continue
                g.add_edge((b, a), (nb, na), weight=res * math.hypot(db, da))
    src = (int(start[1] // res), int(start[0] // res))
    dst = (int(target[1] // res), int(target[0] // res))
    h = lambda u, v: res * math.hypot(u[0] - v[0], u[1] - v[1])
    return nx.astar_path_length(g, src, dst, heuristic=h, weight="weight")


@pytest.mark.parametrize("name", COMMITTED)
def test_committed_layout_file_is_consistent(grid_envs, name):
    layout = maps.load_layout(name)
    assert maps.format_layout(maps.parse_layout(maps.format_layout(layout))) == maps.format_layout(
        layout
    )
    occ = layout.occupancy
    size = int(name[4:])
    assert occ.shape == (size, size)
    assert occ[0].all() and occ[-1].all() and occ[:, 0].all() and occ[:, -1].all()
    assert not occ[1, 1] and not occ[size - 2, size - 2]
    assert 0.1 < occ[1:-1, 1:-1].mean() < 0.35
    env = grid_envs[name]
    np.testing.assert_array_equal(env.occupancy, occ)
    assert env.fewest_steps == layout.fewest_steps == len(layout.plan)
    assert env.shortest_length == layout.shortest_length


@pytest.mark.parametrize("name", COMMITTED)
def test_committed_plan_solves_the_map_in_the_env(grid_envs, name):
    env = grid_envs[name]
    plan = maps.load_layout(name).plan
    state = env.reset(jax.random.key(0))
    actions = jnp.asarray(plan, jnp.int32)

    def body(s, a):
        s = env.step(s, a)
        return s, (s.done, s.metrics["success"], s.metrics["collision"])

    _, (done, success, collision) = jax.jit(lambda s: jax.lax.scan(body, s, actions))(state)
    done, success = np.asarray(done), np.asarray(success)
    assert done[-1] == 1 and success[-1] == 1 and not done[:-1].any()
    assert not np.asarray(collision).any()


@pytest.mark.parametrize("name", COMMITTED)
def test_stored_shortest_length_equals_networkx_astar(name):
    layout = maps.load_layout(name)
    shape = layout.occupancy.shape
    expected = networkx_shortest(
        layout.occupancy,
        grid_geometry.start_pose(shape)[:2],
        grid_geometry.target_point(shape),
        CFG.radius,
    )
    assert layout.shortest_length == pytest.approx(expected, abs=1e-9)
    # The path cannot beat the straight line between cell centres.
    straight = float(
        np.linalg.norm(grid_geometry.target_point(shape) - grid_geometry.start_pose(shape)[:2])
    )
    assert layout.shortest_length >= straight - 1e-9


def test_planners_closed_forms_on_an_open_map():
    occ = walled(10, 10)
    start, target = grid_geometry.start_pose(occ.shape), grid_geometry.target_point(occ.shape)
    # Straight at the target: 7√2 m, reached once within 0.5 m, 0.8 m per step.
    result = lattice_search.lattice_search(occ, start, target, CFG)
    assert result.fewest_steps == math.ceil((7 * math.sqrt(2) - 0.5) / 0.8) == 12
    assert len(result.actions) == 12
    length = planning.shortest_path_length(occ, start[:2], target, radius=CFG.radius)
    assert length == pytest.approx(7 * math.sqrt(2), abs=1e-9)
    # A wall with no gap: no plan, no path.
    blocked = occ.copy()
    blocked[5, :] = True
    assert lattice_search.lattice_search(blocked, start, target, CFG).fewest_steps is None
    assert planning.shortest_path_length(blocked, start[:2], target, radius=CFG.radius) == math.inf


def test_random_pool_layouts_are_solvable_and_cached(monkeypatch, tmp_path):
    monkeypatch.setenv("NDDQN_JAX_CACHE_DIR", str(tmp_path / "jax"))
    env = envs.make("grid10-random", num_maps=3, map_seed=7)
    assert env.layouts.shape == (3, 10, 10)
    assert len({env.layouts[k].tobytes() for k in range(3)}) == 3
    assert list((tmp_path / "maps").glob("grid10-random-*.npz"))
    again = envs.make("grid10-random", num_maps=3, map_seed=7)
    np.testing.assert_array_equal(again.layouts, env.layouts)
    assert [p.plan for p in again.layouts_info] == [p.plan for p in env.layouts_info]
    with pytest.raises(AttributeError, match="layouts"):
        _ = env.occupancy
    for k, layout in enumerate(env.layouts_info):
        occ = layout.occupancy
        step = _grid_step_fn(occ, CFG, target=grid_geometry.target_point(occ.shape))
        state = _start_states(occ, CFG, grid_geometry.start_pose(occ.shape)[None])
        for a in layout.plan:
            out = step(state, jnp.asarray([a], jnp.int32))
            assert not bool(out.collided[0])
            state = out.state
        assert bool(out.reached[0]), k
        assert env.fewest_steps[k] == len(layout.plan)
        expected = networkx_shortest(
            occ, grid_geometry.start_pose(occ.shape)[:2], grid_geometry.target_point(occ.shape), 0.2
        )
        assert env.shortest_length[k] == pytest.approx(expected, abs=1e-9)


# ---------------------------------------------------------------------------
# The env contract
# ---------------------------------------------------------------------------


def test_env_contract_and_reset(grid_envs):
    env = grid_envs["grid10"]
    assert env.observation_size == 10 and env.action_size == 5 and env.backend == "jax"
    state = env.reset(jax.random.key(0))
    assert state.obs.shape == (10,) and state.obs.dtype == jnp.float32
    assert state.reward.dtype == jnp.float32 and float(state.done) == 0.0
    np.testing.assert_allclose(
        np.asarray(state.info["robot"].pose), [1.5, 1.5, math.pi / 4], atol=1e-6
    )
    # Distance feature: 7√2 m over the distance scale (the map size).
    assert float(state.obs[5]) == pytest.approx(7 * math.sqrt(2) / 10, abs=1e-6)
    np.testing.assert_allclose(
        np.asarray(state.obs[6:8]), [0.0, 1.0], atol=1e-6
    )  # facing the target
    np.testing.assert_allclose(
        np.asarray(state.obs[:5]),
        np.asarray(env.ranges_at(state.info["robot"].pose)) / 4.0,
        atol=1e-6,
    )
    assert set(state.metrics) == {
        "reward_collision",
        "reward_goal",
        "reward_safety",
        "reward_progress",
        "reward_shaping",
        "success",
        "collision",
        "timeout",
    }


def test_jit_vmap_step_1024_envs_traces_once(grid_envs, trace_counter):
    env = grid_envs["grid30"]
    num_envs, num_steps = 1024, 30

    def rollout(states, key):
        def body(s, k):
            actions = jax.random.randint(k, (num_envs,), 0, 5, dtype=jnp.int32)
            s = jax.vmap(env.step)(s, actions)
            return s, (s.obs, s.reward, s.done)

        return jax.lax.scan(body, states, jax.random.split(key, num_steps))

    jitted, counter = trace_counter(rollout)
    states = jax.vmap(env.reset)(jax.random.split(jax.random.key(0), num_envs))
    states, (obs, reward, done) = jitted(states, jax.random.key(1))
    states, (obs, reward, done) = jitted(states, jax.random.key(2))
    assert counter.count == 1
    assert obs.shape == (num_steps, num_envs, 10) and reward.shape == (num_steps, num_envs)
    assert np.isfinite(np.asarray(obs)).all() and np.isfinite(np.asarray(reward)).all()
    assert np.asarray(done).any()  # random actions collide somewhere within 60 steps
    assert np.all((np.asarray(obs)[..., :5] >= 0) & (np.asarray(obs)[..., :5] <= 1))


def test_truncation_then_fresh_episode():
    env = envs.make("grid10", max_episode_steps=2)
    s0 = env.reset(jax.random.key(0))
    step = jax.jit(env.step)
    s1 = step(s0, 0)
    assert float(s1.done) == 0.0 and float(s1.info["truncation"]) == 0.0
    np.testing.assert_array_equal(np.asarray(s1.obs), np.asarray(s1.info["last_obs"]))
    s2 = step(s1, 0)
    assert float(s2.done) == 1.0 and float(s2.info["truncation"]) == 1.0
    assert float(s2.metrics["timeout"]) == 1.0 and float(s2.metrics["reward_collision"]) == 0.0
    assert int(s2.info["path"].outcome) == rb.OUTCOME_TIMEOUT
    assert int(s2.info["path"].num_steps) == 2
    # obs is the next episode's first one; the true last one is kept for bootstrapping.
    np.testing.assert_allclose(np.asarray(s2.obs), np.asarray(s0.obs), atol=1e-6)
    assert not np.allclose(np.asarray(s2.info["last_obs"]), np.asarray(s0.obs))
    assert float(s2.info["last_pose"][0]) == pytest.approx(1.5 + 1.6 / math.sqrt(2), abs=1e-5)
    np.testing.assert_allclose(np.asarray(s2.info["robot"].pose), np.asarray(s0.info["robot"].pose))
    assert int(s2.info["robot"].metrics.num_steps) == 0


def test_collision_terminates_without_truncation():
    env = envs.make("grid10")
    state = env.reset(jax.random.key(0))
    step = jax.jit(env.step)
    for _ in range(20):  # quick right from the lower-left corner runs into the bottom wall
        state = step(state, 4)
        if float(state.done):
            break
    assert float(state.done) == 1.0 and float(state.info["truncation"]) == 0.0
    assert (
        float(state.metrics["collision"]) == 1.0
        and float(state.metrics["reward_collision"]) == -100.0
    )
    assert int(state.info["path"].outcome) == rb.OUTCOME_COLLISION
    parts = sum(
        float(state.metrics[k])
        for k in (
            "reward_collision",
            "reward_goal",
            "reward_safety",
            "reward_progress",
            "reward_shaping",
        )
    )
    assert float(state.reward) == pytest.approx(parts, abs=1e-5)


def test_auto_reset_draws_fresh_maps(monkeypatch, tmp_path):
    monkeypatch.setenv("NDDQN_JAX_CACHE_DIR", str(tmp_path / "jax"))
    env = envs.make("grid10-random", num_maps=3, map_seed=7, max_episode_steps=3)
    num_envs = 64
    states = jax.vmap(env.reset)(jax.random.split(jax.random.key(0), num_envs))
    first_maps = np.asarray(states.info["map"])
    assert len(set(first_maps.tolist())) > 1
    step = jax.jit(jax.vmap(env.step))
    for _ in range(3):
        states = step(states, jnp.zeros((num_envs,), jnp.int32))
    assert np.all(np.asarray(states.done) == 1)  # every env timed out or ended
    new_maps = np.asarray(states.info["map"])
    assert (new_maps != first_maps).any()
    # The fresh obs is the reset obs of the new map, recomputed independently here.
    start = jnp.asarray(grid_geometry.start_pose((10, 10)))
    for e in range(8):
        ranges = np.asarray(env.ranges_at(start, map_index=int(new_maps[e])))
        np.testing.assert_allclose(np.asarray(states.obs[e, :5]), ranges / 4.0, atol=1e-6)
        np.testing.assert_allclose(np.asarray(states.obs[e, 8:]), 0.0)
    assert not np.allclose(np.asarray(states.obs), np.asarray(states.info["last_obs"]))


def test_grid_config_validation():
    with pytest.raises(ValueError, match="committed"):
        grid.GridConfig(size=12)
    with pytest.raises(ValueError, match="density"):
        grid.GridConfig(density=0.9)
    with pytest.raises(ValueError, match="radius"):
        grid.GridConfig(robot=rb.RobotConfig(radius=0.6))


def test_brax_training_wrappers_compose_without_our_auto_reset():
    from brax.envs.wrappers import training

    env = envs.make("grid10", auto_reset=False, max_episode_steps=800)
    wrapped = training.wrap(env, episode_length=3, action_repeat=1)
    # brax's EpisodeWrapper reads the batch shape off raw uint32 keys ([B, 2]).
    # brax's EpisodeWrapper compares f32 steps with an i32 limit: not strict-clean.
    with jax.numpy_dtype_promotion("standard"):
        state = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), 2))
        step = jax.jit(wrapped.step)
        for _ in range(3):
            state = step(state, jnp.zeros((2,), jnp.int32))
    # brax's EpisodeWrapper ends the episode at its own limit and marks it truncated.
    np.testing.assert_array_equal(np.asarray(state.done), [1.0, 1.0])
    np.testing.assert_array_equal(np.asarray(state.info["truncation"]), [1.0, 1.0])
    assert state.obs.shape == (2, 10)
