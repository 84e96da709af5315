"""scene-random: the generated pools against independent numpy references.

Every reference here is written from scratch (perimeter sampling for box gaps, a
deque BFS for reachability, segment-edge intersection for rays), not with the
module's own helpers. The nearest perimeter sample is found with scipy's k-d tree:
the same answer as comparing every pair of samples, without the all-pairs cost.
"""

from __future__ import annotations

import collections
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial import cKDTree

import envs
from envs import planning, scene_pool

NUM = 24  # a small training pool keeps the tests fast


@pytest.fixture(scope="module", autouse=True)
def _private_cache(tmp_path_factory):
    import os

    old = os.environ.get("NDDQN_JAX_CACHE_DIR")
    os.environ["NDDQN_JAX_CACHE_DIR"] = str(tmp_path_factory.mktemp("cache") / "jax")
    yield
    if old is None:
        os.environ.pop("NDDQN_JAX_CACHE_DIR")
    else:
        os.environ["NDDQN_JAX_CACHE_DIR"] = old


@pytest.fixture(scope="module")
def env():
    return envs.make("scene-random", num_layouts=NUM)


@pytest.fixture(scope="module")
def movers_env():
    return envs.make("scene-random-movers", num_layouts=8, mode="dynamic")


def _real_boxes(pool, k):
    return pool.boxes[k, : pool.num_boxes[k]].astype(np.float64)


def _perimeter(box, step=0.005):
    cx, cy, sx, sy = box
    xs = np.arange(cx - sx / 2, cx + sx / 2 + step / 2, step)
    ys = np.arange(cy - sy / 2, cy + sy / 2 + step / 2, step)
    return np.concatenate(
        [
            np.stack([xs, np.full_like(xs, cy - sy / 2)], 1),
            np.stack([xs, np.full_like(xs, cy + sy / 2)], 1),
            np.stack([np.full_like(ys, cx - sx / 2), ys], 1),
            np.stack([np.full_like(ys, cx + sx / 2), ys], 1),
        ]
    )


def _nearest(points, samples):
    """Distance from each of ``points [N, 2]`` to its nearest row of ``samples [K, 2]``."""
    return cKDTree(samples).query(points)[0]


def _brute_gap(a, b):
    """Distance between two closed rectangles: 0 if they intersect, else the smallest
    distance between their perimeters (sampled every 5 mm)."""
    overlap_x = abs(a[0] - b[0]) <= (a[2] + b[2]) / 2
    overlap_y = abs(a[1] - b[1]) <= (a[3] + b[3]) / 2
    if overlap_x and overlap_y:
        return 0.0
    return float(_nearest(_perimeter(a), _perimeter(b)).min())


def _brute_clearance(points, boxes, size):
    """Distance from points to the nearest box perimeter (sampled every 1 cm) or wall
    (points outside boxes)."""
    wall = np.minimum.reduce([points[:, 0], size - points[:, 0], points[:, 1], size - points[:, 1]])
    per = np.concatenate([_perimeter(b, 0.01) for b in boxes])
    return np.minimum(wall, _nearest(points, per))


def test_every_layout_keeps_the_passage_rule(env):
    cfg, pool = env.config, env.pool
    size, clear = cfg.layout.arena_size, cfg.clearance
    assert pool.boxes.shape == (NUM, cfg.max_boxes, 4)
    for k in range(NUM):
        boxes = _real_boxes(pool, k)
        assert cfg.min_boxes <= len(boxes) <= cfg.max_boxes
        assert np.all(boxes[:, 2:] >= cfg.min_side - 1e-6)
        assert np.all(boxes[:, 2:] <= cfg.max_side + 1e-6)
        lo, hi = boxes[:, :2] - boxes[:, 2:] / 2, boxes[:, :2] + boxes[:, 2:] / 2
        assert np.all(lo >= -1e-6) and np.all(hi <= size + 1e-6), f"layout {k} leaves the arena"
        walls = np.concatenate([lo, size - hi], axis=1)  # [n, 4] gaps to W, S, E, N
        bad = (walls > 1e-6) & (walls < clear - 1e-6)
        assert not bad.any(), f"layout {k}: a wall passage narrower than {clear} m"
        for i in range(len(boxes)):
            for j in range(i):
                gap = _brute_gap(boxes[i], boxes[j])
                assert gap <= 1e-6 or gap >= clear - 0.01, f"layout {k}: boxes {j},{i} {gap}"
        parked = pool.boxes[k, pool.num_boxes[k] :]
        assert np.all(parked[:, :2] + parked[:, 2:] / 2 < 0), "unused slots outside the arena"


def test_passage_problems_flags_narrow_gaps():
    assert scene_pool.passage_problems([(3, 3, 1, 1), (5.0, 3, 1, 1)], 12.0, 1.8)
    assert scene_pool.passage_problems([(1.5, 6, 1, 1)], 12.0, 1.8)  # 1 m from the wall
    assert not scene_pool.passage_problems([(0.5, 6, 1, 1), (3, 3, 1, 1)], 12.0, 1.8)
    assert not scene_pool.passage_problems([(3, 3, 1, 1), (4, 3, 1, 1)], 12.0, 1.8)  # touching


def _bfs_reached(free, start):
    seen = np.zeros_like(free)
    queue = collections.deque([start])
    seen[start] = True
    while queue:
        r, c = queue.popleft()
        for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            nr, nc = r + dr, c + dc
            if 0 <= nr < free.shape[0] and 0 <= nc < free.shape[1]:
                if free[nr, nc] and not seen[nr, nc]:
                    seen[nr, nc] = True
                    queue.append((nr, nc))
    return seen


@pytest.mark.parametrize("k", [0, 7, 13, 23])
def test_starts_and_goals_are_free_and_reachable(env, k):
    cfg, pool = env.config, env.pool
    boxes, size = _real_boxes(pool, k), cfg.layout.arena_size
    goals = pool.goal_points[k, : pool.goal_count[k]].astype(np.float64)
    movers = pool.mover_points[k, : pool.mover_count[k]].astype(np.float64)
    assert np.all(_brute_clearance(goals, boxes, size) >= cfg.goal_clearance - 0.01)
    assert np.all(_brute_clearance(movers, boxes, size) >= cfg.mover_clearance - 0.01)
    # BFS over a 0.1 m lattice of positions where the robot disc fits (brute clearance).
    res = 0.1
    ticks = (np.arange(int(size / res)) + 0.5) * res
    grid = np.stack(np.meshgrid(ticks, ticks, indexing="xy"), -1).reshape(-1, 2)
    inside = np.zeros(len(grid), bool)
    for b in boxes:
        inside |= (np.abs(grid[:, 0] - b[0]) < b[2] / 2) & (np.abs(grid[:, 1] - b[1]) < b[3] / 2)
    free = ~inside & (_brute_clearance(grid, boxes, size) >= cfg.robot.radius + 0.01)
    free = free.reshape(len(ticks), len(ticks))
    node = lambda p: (int(p[1] / res), int(p[0] / res))
    reached = _bfs_reached(free, node(goals[0]))
    assert all(reached[node(p)] for p in goals), f"layout {k}: a goal point is cut off"
    assert all(reached[node(p)] for p in movers)
    # The planner's geodesic field agrees: every goal is a finite distance away.
    layout = env.scene_layout(k)
    field = planning.scene_distance_field(layout, goals[0], radius=cfg.robot.radius)
    dist = scene_pool.field_at(field, goals)
    assert np.all(dist < field.max() - 1e-3) or field.max() == dist.max()
    assert np.all(dist >= np.hypot(*(goals - goals[0]).T) - 0.15)


def _brute_ray(origin, angle, boxes, size, movers=(), radius=0.25):
    """Nearest hit along a ray by intersecting every box edge and wall as a segment."""
    d = np.array([math.cos(angle), math.sin(angle)])
    best = np.inf
    segments = [((0, 0), (size, 0)), ((size, 0), (size, size)), ((size, size), (0, size)),
                ((0, size), (0, 0))]  # fmt: skip
    for cx, cy, sx, sy in boxes:
        c = [(cx - sx / 2, cy - sy / 2), (cx + sx / 2, cy - sy / 2),
             (cx + sx / 2, cy + sy / 2), (cx - sx / 2, cy + sy / 2)]  # fmt: skip
        segments += [(c[i], c[(i + 1) % 4]) for i in range(4)]
    for a, b in segments:
        a, b = np.asarray(a, float), np.asarray(b, float)
        e = b - a
        den = d[0] * (-e[1]) - d[1] * (-e[0])
        if abs(den) < 1e-12:
            continue
        rhs = a - origin
        t = (rhs[0] * (-e[1]) - rhs[1] * (-e[0])) / den
        s = (d[0] * rhs[1] - d[1] * rhs[0]) / den
        if t >= 0 and -1e-9 <= s <= 1 + 1e-9:
            best = min(best, t)
    ts = np.linspace(0, 5, 50001)  # marching, 0.1 mm
    for m in movers:
        inside = np.hypot(*(origin + ts[:, None] * d - m).T) <= radius
        if inside.any():
            best = min(best, ts[np.argmax(inside)])  # the first sample inside
    return best


def test_kinematic_ranges_equal_brute_force_rays(env):
    cfg, pool = env.config, env.pool
    rng = np.random.default_rng(3)
    angles = np.asarray(cfg.robot.sensor_angles)
    for k in (0, 5, 17):
        goals = pool.goal_points[k, : pool.goal_count[k]]
        poses = np.concatenate(
            [goals[rng.choice(len(goals), 6)], rng.uniform(-np.pi, np.pi, (6, 1))], 1
        )
        got = np.asarray(env.ranges_at(poses, layout=k))
        for p, row in zip(poses, got, strict=True):
            want = [
                min(_brute_ray(p[:2], p[2] + a, _real_boxes(pool, k), 12.0), cfg.robot.max_range)
                for a in angles
            ]
            np.testing.assert_allclose(row, want, atol=1e-4)


def test_kinematic_ranges_see_movers(movers_env):
    env = movers_env  # ranges_at is the kinematic cast whatever the env's mode
    pose = np.asarray(env.pool.goal_points[0, 0].tolist() + [0.0], np.float32)
    mover = pose[:2] + np.asarray([1.0, 0.0], np.float32)
    far = np.asarray([[-5.0, -5.0]], np.float32)
    movers = np.stack([mover, far[0]])
    got = np.asarray(env.ranges_at(pose, movers, layout=0))
    angles = np.asarray(env.config.robot.sensor_angles)
    boxes = _real_boxes(env.pool, 0)
    want = [min(_brute_ray(pose[:2], a, boxes, 12.0, [mover]), 5.0) for a in angles]
    np.testing.assert_allclose(got, np.minimum(want, env.config.robot.max_range), atol=1e-3)


def test_dynamic_ranges_agree_with_kinematic(movers_env):
    env, rng = movers_env, np.random.default_rng(5)
    for k in range(4):
        goals = env.pool.goal_points[k, : env.pool.goal_count[k]]
        poses = np.concatenate(
            [goals[rng.choice(len(goals), 8)], rng.uniform(-np.pi, np.pi, (8, 1))], 1
        )
        movers = env.pool.mover_points[k, :2]
        kin = np.asarray(env.ranges_at(poses, movers, layout=k))
        dyn = np.asarray(env.mjx_ranges_at(poses, movers, layout=k))
        np.testing.assert_allclose(dyn, kin, atol=2e-3)


def test_dynamic_step_uses_each_envs_own_layout(movers_env):
    env = movers_env
    keys = jax.random.split(jax.random.PRNGKey(1), 6)
    state = jax.jit(jax.vmap(env.reset))(keys)
    layouts = np.asarray(state.info["layout"])
    assert len(set(layouts.tolist())) > 1
    state = jax.jit(jax.vmap(env.step))(state, jnp.zeros(6, jnp.int32))
    done = np.asarray(state.done) > 0
    poses = np.asarray(state.info["robot"].pose)
    movers = np.asarray(state.info["movers"].pos)
    max_range = env.config.robot.max_range
    for i in np.nonzero(~done)[0]:
        k = int(state.info["layout"][i])
        want = np.asarray(env.ranges_at(poses[i], movers[i], layout=k))
        np.testing.assert_allclose(state.obs[i, :5] * max_range, want, atol=5e-3)


def test_held_out_pool_is_disjoint_and_large(env):
    held = envs.make("scene-random", held_out=True, task="random-pairs")
    assert held.num_layouts >= 100
    train_seeds = {tuple(s) for s in env.pool.seeds.tolist()}
    assert not train_seeds & {tuple(s) for s in held.pool.seeds.tolist()}
    train = {np.round(env.pool.boxes[k], 3).tobytes() for k in range(NUM)}
    assert not train & {np.round(held.pool.boxes[k], 3).tobytes() for k in range(held.num_layouts)}
    # The pairs' shortest lengths are the planner's geodesic, at least min_pair_distance.
    pairs = held.pairs
    assert pairs.shortest.shape == (held.num_layouts, 2)
    assert np.all(pairs.shortest >= held.config.min_pair_distance)
    for k in (0, 50):
        field = planning.scene_distance_field(
            held.scene_layout(k), pairs.targets[k, 0], radius=held.config.robot.radius
        )
        np.testing.assert_allclose(
            scene_pool.field_at(field, pairs.starts[k, 0, :2]), pairs.shortest[k, 0], atol=1e-4
        )
    state = jax.jit(jax.vmap(held.reset))(jax.random.split(jax.random.PRNGKey(0), 8))
    k, p = np.asarray(state.info["layout"]), np.asarray(state.info["pair"])
    np.testing.assert_allclose(state.info["shortest"], pairs.shortest[k, p])
    np.testing.assert_allclose(state.info["robot"].pose, pairs.starts[k, p], atol=1e-6)


def test_auto_reset_draws_a_new_layout(env):
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(2), 16))
    step = jax.jit(jax.vmap(env.step))
    seen = set(np.asarray(state.info["layout"]).tolist())
    changed = False
    for t in range(60):
        before = np.asarray(state.info["layout"])
        state = step(state, jnp.full(16, t % 5, jnp.int32))
        after = np.asarray(state.info["layout"])
        done = np.asarray(state.done) > 0
        assert np.all(after[~done] == before[~done])
        changed |= bool(np.any(after[done] != before[done]))
        seen |= set(after.tolist())
    assert changed and len(seen) > 8


@pytest.mark.parametrize(
    "override, message",
    [
        ({"clearance": 0.3}, "clearance must exceed"),
        ({"min_boxes": 10, "max_boxes": 9}, "min_boxes <= max_boxes"),
        ({"max_boxes": 40}, "max_boxes <= 32"),
        ({"min_side": 0.0}, "min_side"),
        ({"max_side": 9.0}, "max_side"),
        ({"num_layouts": 0}, "num_layouts"),
        ({"layout_seed": -1}, "layout_seed"),
        ({"held_out": 1}, "held_out must be a bool"),
        ({"task": "tour"}, "task must be one of"),
        ({"pairs_per_layout": 0}, "pairs_per_layout"),
        ({"min_pair_distance": -1.0}, "min_pair_distance"),
    ],
)
def test_bad_config_values_raise_clear_errors(override, message):
    with pytest.raises(ValueError, match=message):
        envs.default_config("scene-random").__class__(**override)
