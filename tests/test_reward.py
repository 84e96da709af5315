"""The default reward has no loophole: tests against the planner, theory and brute force.

- For every registered env, under its default reward and the learner's discount,
  driving the planner's path to the target is worth more than circling (holding any
  one action for the whole episode), and more than the most any policy that never
  reaches a target can earn.
- The shaping term is potential-based: over a closed loop of states it sums
  (discounted) to ``(γ^T - 1) Φ(s_0)``, over a whole episode to ``γ^T Φ(s_T) - Φ(s_0)``
  with ``Φ = 0`` at terminal states, checked against numpy.
- Hand-computed single steps: a collision and a reached goal pay back ``-Φ(s)``, a
  time-out keeps ``Φ(s')``, a waypoint switch uses the new target's ``Φ(s')`` and
  the step after it is an ordinary one.
- The geodesic distance field equals a brute-force Dijkstra written here.

Compiles are few: one jitted rollout per env, vmapped over all its action sequences.
"""

from __future__ import annotations

import dataclasses
import heapq
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import grid_geometry, lattice_search, planning
from envs import robot as rb
from envs.mjx import config as scene_config
from envs.mjx.env import MjxSceneEnv
from envs.mjx.geometry import MoverState
from envs.reward import RewardConfig, check_learner_gamma, safety_reward, shaping_reward
from nddqn_jax.agents import dqn, ppo

F32 = jnp.float32
MAPS = Path(envs.__file__).resolve().parent / "maps"
DEFAULT = RewardConfig()


def f32(x):
    return jnp.asarray(x, dtype=F32)


# ---------------------------------------------------------------------------
# The default and the learners
# ---------------------------------------------------------------------------


def test_default_reward_values_and_learner_gamma():
    assert (DEFAULT.goal, DEFAULT.collision) == (100.0, -100.0)
    # No step is ever paid for: the safe-distance table only penalises.
    table = (
        DEFAULT.safe_to_safe,
        DEFAULT.safe_to_unsafe,
        DEFAULT.unsafe_to_safe,
        DEFAULT.unsafe_to_unsafe,
    )
    assert max(table) == 0.0 and min(table) < 0.0
    assert DEFAULT.progress_gain == 0.0 and DEFAULT.shaped
    # The shaping discount is the learners' own default discount.
    assert DEFAULT.shaping_gamma == dqn.DQNConfig().gamma == ppo.PPOConfig().gamma


def test_make_train_refuses_another_gamma():
    env = envs.make("grid10", shaping_gamma=0.9)
    with pytest.raises(ValueError, match="shaping_gamma=0.9"):
        dqn.make_train(dqn.DQNConfig(), env)
    with pytest.raises(ValueError, match="shaping_gamma=0.9"):
        ppo.make_train(ppo.PPOConfig(), env)
    # Matching discounts, or no shaping at all, are fine.
    dqn.make_train(dqn.DQNConfig(gamma=0.9), env)
    unshaped = envs.make("grid10", reward="progress")
    ppo.make_train(ppo.PPOConfig(gamma=0.99), unshaped)
    check_learner_gamma(RewardConfig.paper(), 0.5)


# ---------------------------------------------------------------------------
# Every registered env: the planner's path beats circling
# ---------------------------------------------------------------------------

# E2's capsules stand still inside the central box (half-size 0.65 m > their radius),
# so the tour planned on the static layout is collision-free in E2 too.
PARKED_IN_BOX = np.asarray([(6.1, 6.0), (6.1, 6.0)], np.float32)


def build(name: str):
    """The registered env ``name`` with its default reward, no auto-reset, small pools."""
    overrides = {"auto_reset": False}
    if name.endswith("-random"):  # a small pool: two layouts on 10 x 10, one on bigger maps
        overrides.update(num_maps=2 if name.startswith("grid10") else 1, map_seed=5)
    if name == "grid-file":
        overrides["map_path"] = str(MAPS / "grid10.txt")
    return envs.make(name, **overrides)


@pytest.fixture(scope="module")
def tour_plan():
    """The lattice planner's tour of E1's static layout (E2 shares it)."""
    return lattice_search.layout_tour_plan(
        scene_config.default_config("e1").layout, scene_config.default_config().robot
    )


def start_states(env, count: int, map_index: int = 0):
    keys = jax.random.split(jax.random.key(0), count)
    if isinstance(env, MjxSceneEnv):
        m = env.num_movers
        movers = MoverState(
            jnp.broadcast_to(jnp.asarray(PARKED_IN_BOX[:m]), (count, m, 2)),
            jnp.zeros((count, m, 2), F32),
        )
        return jax.vmap(lambda k, mv: env.reset_at(k, None, mv))(keys, movers)
    return jax.vmap(lambda k: env.reset_at(k, map_index))(keys)


def rollout_fn(env):
    """Jitted ``(states [B], actions [B, T]) -> (return, shaping return, steps, final state)``
    with the reward's discount; a finished rollout is frozen at its last step."""
    gamma = env.config.reward.shaping_gamma

    def run(states, actions):
        batch = actions.shape[0]

        def body(carry, a_t):
            state, alive, ret, shaping, steps, discount = carry
            nxt = jax.vmap(env.step)(state, a_t)
            live = alive.astype(F32)
            ret = ret + live * discount * nxt.reward
            shaping = shaping + live * discount * nxt.metrics["reward_shaping"]
            steps = steps + alive.astype(jnp.int32)
            keep = lambda n, s: jnp.where(
                jnp.reshape(alive, alive.shape + (1,) * (n.ndim - 1)), n, s
            )
            state = jax.tree.map(keep, nxt, state)
            alive = alive & (nxt.done == 0)
            return (state, alive, ret, shaping, steps, discount * gamma), None

        zeros = jnp.zeros((batch,), F32)
        init = (
            states,
            jnp.ones((batch,), bool),
            zeros,
            zeros,
            jnp.zeros((batch,), jnp.int32),
            f32(1.0),
        )
        (state, _, ret, shaping, steps, _), _ = jax.lax.scan(
            body, init, jnp.swapaxes(actions, 0, 1)
        )
        return ret, shaping, steps, state

    return jax.jit(run)


def numpy_potential(reward: RewardConfig, d) -> np.ndarray:
    """``Φ = -k d`` of live states at distance ``d``, in numpy."""
    return -reward.shaping_gain * np.asarray(d, np.float64)


def numpy_distance(env, xy: np.ndarray, target: np.ndarray, map_index: int) -> np.ndarray:
    """The reward's distance, in numpy: a bilinear read of the env's field, or Euclidean."""
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    fields = getattr(env, "distance_fields", None)
    if fields is None:
        return np.linalg.norm(xy - np.asarray(target, np.float64).reshape(-1, 2), axis=-1)
    return numpy_bilinear(fields[map_index].astype(np.float64), xy, env.field_resolution)


def numpy_bilinear(field: np.ndarray, xy: np.ndarray, res: float) -> np.ndarray:
    ny, nx = field.shape
    out = []
    for x, y in xy:
        u, v = x / res - 0.5, y / res - 0.5
        a, b = min(max(int(math.floor(u)), 0), nx - 2), min(max(int(math.floor(v)), 0), ny - 2)
        fu, fv = min(max(u - a, 0.0), 1.0), min(max(v - b, 0.0), 1.0)
        low = field[b, a] * (1 - fu) + field[b, a + 1] * fu
        high = field[b + 1, a] * (1 - fu) + field[b + 1, a + 1] * fu
        out.append(low * (1 - fv) + high * fv)
    return np.asarray(out)


def cases(env, tour_plan):
    """``(map_index, plan, first target, start pose)`` for each layout of ``env``."""
    if isinstance(env, MjxSceneEnv):
        layout = env.layout
        start = np.asarray([*layout.start, layout.start_heading])
        return [(0, tour_plan, np.asarray(layout.tour[0]), start)]
    return [
        (k, info.plan, np.asarray(env.target), np.asarray(env.start_pose))
        for k, info in enumerate(env.layouts_info)
    ]


def never_reaching_bound(env, phi0: float) -> float:
    """The most a policy that never reaches a target can earn, discounted.

    Shaping sums to ``γ^T Φ(s_T) - Φ(s_0) <= -Φ(s_0)`` (``Φ <= 0``, and 0 after a
    collision); every other term a step can pay without reaching a target is at most
    the best safe-distance entry plus the progress term's ``gain * v * duration``, on
    every step forever.
    """
    reward, robot = env.config.reward, env.config.robot
    table = (reward.safe_to_safe, reward.safe_to_unsafe, reward.unsafe_to_safe)
    best = max(*table, reward.unsafe_to_unsafe) + reward.progress_gain * robot.speed * (
        robot.action_duration
    )
    return -phi0 + max(best, 0.0) / (1.0 - reward.shaping_gamma)


def path_and_circles(env, tour_plan):
    """Per layout of ``env``: the discounted returns, shaping sums, steps, outcomes and
    final states of holding each action for the whole episode and of the plan (last)."""
    horizon = env.config.robot.max_episode_steps
    num_actions = env.action_size
    layouts = cases(env, tour_plan)
    rows, states = [], []
    for map_index, plan, _, _ in layouts:
        assert len(plan) < horizon
        for action in range(num_actions):  # hold one action for the whole episode
            rows.append(np.full(horizon, action, np.int32))
        padded = np.zeros(horizon, np.int32)
        padded[: len(plan)] = plan
        rows.append(padded)
        states.append(start_states(env, num_actions + 1, map_index))
    states = jax.tree.map(lambda *xs: jnp.concatenate(xs), *states)
    ret, shaping, steps, final = jax.device_get(
        rollout_fn(env)(states, jnp.asarray(np.stack(rows)))
    )
    outcome = np.asarray(final.info["path"].outcome)
    per = num_actions + 1
    out = []
    for row, layout_case in enumerate(layouts):
        block = slice(row * per, (row + 1) * per)
        part = jax.tree.map(lambda x, block=block: x[block], final)
        out.append((layout_case, ret[block], shaping[block], steps[block], outcome[block], part))
    return out


# Scenes that draw a new layout every episode have no one start, target and plan to
# replay; they step through the same scene code and reward as E1 (checked below).
PER_EPISODE_LAYOUTS = ("scene-random", "scene-random-movers")
# Fleets step K robots at once (tests/test_fleet.py); their reward is the scene's.
FLEETS = ("e1-fleet",)


def test_per_episode_layout_scenes_share_e1s_reward():
    from envs.mjx.env import MjxSceneEnv as SceneEnv

    for name in PER_EPISODE_LAYOUTS:
        env = envs.make(name, auto_reset=False)
        # Its step is MjxSceneEnv._step_on on the episode's layout (SceneArrays).
        assert isinstance(env, SceneEnv), name
        assert env.config.reward == envs.default_config("e1").reward, name


@pytest.mark.parametrize(
    "name", [n for n in envs.list_envs() if n not in PER_EPISODE_LAYOUTS + FLEETS]
)
def test_planned_path_beats_circling_and_every_never_reaching_policy(name, tour_plan):
    env = build(name)
    reward = env.config.reward
    gamma = reward.shaping_gamma
    assert reward == envs.default_config(name).reward  # the env's default reward
    for (map_index, plan, target, start), r, s, n, o, final in path_and_circles(env, tour_plan):
        label = (name, map_index)
        # The plan reaches the (last) target and ends the episode there.
        assert o[-1] == rb.OUTCOME_SUCCESS and n[-1] == len(plan), label
        phi0 = float(numpy_potential(reward, numpy_distance(env, start[:2], target, map_index))[0])
        # Under the default reward whatever never reaches a target earns at most the
        # shaping's -Φ(s_0) (every other term it can collect is <= 0).
        bound = never_reaching_bound(env, phi0)
        assert bound == pytest.approx(-phi0)
        assert r[-1] > bound + 1.0, (*label, r[-1], bound)
        # Holding one action: a circle (or a straight run) that does not end in success.
        circles = [a for a in range(env.action_size) if o[a] != rb.OUTCOME_SUCCESS]
        assert circles, label
        legs = np.asarray(final.info["task"].leg) if "task" in final.info else np.zeros(len(r))
        for a in circles:
            assert r[a] < r[-1], (*label, a, r[a], r[-1])
            if legs[a] == 0:  # reached no waypoint either (E1's straight run reaches P1)
                assert r[a] <= bound + 1e-3, (*label, a)
        # The shaping's discounted sum telescopes (numpy, independent of the env's sums):
        # -Φ(s_0) for an episode that ended, γ^T Φ(s_T) - Φ(s_0) for a time-out.
        final_pose = np.asarray(final.info["robot"].pose)
        if isinstance(env, MjxSceneEnv):
            final_target = np.asarray(final.info["task"].target)
        else:
            final_target = np.broadcast_to(target, (len(r), 2))
        for a in range(len(r)):
            expected = -phi0
            if o[a] == rb.OUTCOME_TIMEOUT:
                d_t = numpy_distance(env, final_pose[a, :2], final_target[a], map_index)[0]
                expected += gamma ** int(n[a]) * float(numpy_potential(reward, d_t))
            assert s[a] == pytest.approx(expected, rel=1e-4, abs=2e-3), (*label, a)


@pytest.mark.parametrize("preset", ["paper", "progress"])
def test_the_paper_rewards_cannot_promise_the_same(preset):
    """The same check fails for the paper's reward and the previous default on grid20:
    their bound for never reaching the target (5 a step for staying safe forever is
    already 100 at γ = 0.95) is above the planner's path, and circling is what DQN
    and PPO learned there."""
    env = envs.make("grid20", reward=preset, auto_reset=False)
    assert not env.config.reward.shaped
    [(_, r, _, _, o, _)] = path_and_circles(env, None)
    assert o[-1] == rb.OUTCOME_SUCCESS
    assert r[-1] < never_reaching_bound(env, 0.0)


# ---------------------------------------------------------------------------
# Potential-based shaping: closed loops and single steps by hand
# ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def grid10():
    return envs.make("grid10")


@pytest.mark.parametrize("gain", [DEFAULT.shaping_gain, 7.5])
def test_closed_loop_shaping_matches_theory_geodesic_and_euclidean(gain, grid10):
    """Σ_t γ^t F_t over a loop of states s_0 .. s_T = s_0 is (γ^T - 1) Φ(s_0)."""
    reward = dataclasses.replace(DEFAULT, shaping_gain=gain)
    env = grid10
    gamma = reward.shaping_gamma
    # A loop through the committed grid10's free cells near the start, and its reverse.
    loop = np.asarray(
        [(1.5, 1.5), (1.9, 1.5), (2.5, 1.6), (2.5, 2.3), (1.8, 2.5), (1.5, 2.0), (1.5, 1.5)],
        np.float32,
    )
    assert not np.asarray(env.collides_at(loop)).any()
    rng = np.random.default_rng(0)
    for xy in (loop, loop[::-1], np.concatenate([loop, loop[1:]])):
        for distance_of in (
            lambda p: np.asarray(env.distance_at(p)),  # geodesic field
            lambda p: np.linalg.norm(p - env.target, axis=-1),  # Euclidean
        ):
            d = distance_of(xy).astype(np.float32)
            terminal = jnp.zeros(len(d) - 1, bool)
            shaping = np.asarray(
                shaping_reward(reward, f32(d[:-1]), f32(d[1:]), terminal), np.float64
            )
            steps = len(shaping)
            total = float(np.sum(gamma ** np.arange(steps) * shaping))
            phi0 = float(numpy_potential(reward, d[0]))
            assert total == pytest.approx((gamma**steps - 1) * phi0, rel=1e-5, abs=1e-4)
            # Undiscounted, a closed loop earns nothing at all from a potential.
            undiscounted = shaping_reward(
                dataclasses.replace(reward, shaping_gamma=1.0), f32(d[:-1]), f32(d[1:]), terminal
            )
            assert float(np.sum(np.asarray(undiscounted, np.float64))) == pytest.approx(
                0.0, abs=1e-4
            )
    # Random open paths: γ^T Φ(s_T) - Φ(s_0), Φ(s_T) = 0 when the last step is terminal.
    for _ in range(5):
        d = rng.uniform(0, 20, 9).astype(np.float32)
        terminal = np.zeros(8, bool)
        terminal[-1] = rng.random() < 0.5
        shaping = np.asarray(shaping_reward(reward, f32(d[:-1]), f32(d[1:]), terminal))
        total = float(np.sum(gamma ** np.arange(8) * shaping.astype(np.float64)))
        last = 0.0 if terminal[-1] else float(numpy_potential(reward, d[-1]))
        expected = gamma**8 * last - float(numpy_potential(reward, d[0]))
        assert total == pytest.approx(expected, rel=1e-5, abs=1e-4)


# Hand-made geometry: an open floor, a wall filling x >= 1.5 for the collision case.
def open_ranges(pose):
    return jnp.full((5,), 4.0, F32) + 0.0 * pose[0]


def no_collision(poses):
    return jnp.zeros(poses.shape[:1], bool)


def wall_collides(poses):
    return poses[:, 0] + 0.2 > 1.5


CFG = rb.RobotConfig()
_step = jax.jit(rb.robot_step, static_argnames=("config", "reward", "ranges_fn", "collides_fn"))


def step(state, action, target, collides_fn=no_collision, cfg=CFG):
    return _step(
        config=cfg,
        reward=DEFAULT,
        state=state,
        action=jnp.asarray(action, jnp.int32),
        target=f32(target),
        key=jax.random.key(0),
        ranges_fn=open_ranges,
        collides_fn=collides_fn,
    )


def start(target, pose=(0.0, 0.0, 0.0), cfg=CFG):
    return rb.robot_reset(cfg, f32(pose), f32(target), jax.random.key(0), open_ranges)[0]


def test_terminal_states_have_zero_potential():
    k, gamma = DEFAULT.shaping_gain, DEFAULT.shaping_gamma
    # Collision: 0.8 m straight at x, then a hit at x = 1.4 (stops at x = 1.3).
    target = (0.0, 3.0)
    s1 = step(start(target), 0, target, wall_collides)
    assert not bool(s1.terminated)
    d0, d1 = 3.0, math.hypot(0.8, 3.0)
    assert float(s1.parts.shaping) == pytest.approx(k * d0 - gamma * k * d1, abs=1e-4)
    s2 = step(s1.state, 0, target, wall_collides)
    assert bool(s2.collided)
    # F = γ·0 - Φ(s) = k d(s): the potential is paid back, whatever the new pose is.
    assert float(s2.parts.shaping) == pytest.approx(k * d1, abs=1e-4)
    assert float(s2.reward) == pytest.approx(-100.0 + k * d1, abs=1e-4)  # safe: no penalty
    # Goal: reached 0.3 m before the end of a straight step from 1.1 m away.
    out = step(start((1.1, 0.0)), 0, (1.1, 0.0))
    assert bool(out.reached) and bool(out.terminated)
    assert float(out.parts.shaping) == pytest.approx(k * 1.1, abs=1e-5)
    assert float(out.reward) == pytest.approx(100.0 + k * 1.1, abs=1e-4)
    # Time-out (truncation): s' keeps its potential, the learner bootstraps from it.
    cfg = dataclasses.replace(CFG, max_episode_steps=1)
    out = step(start((5.0, 0.0), cfg=cfg), 0, (5.0, 0.0), cfg=cfg)
    assert bool(out.truncated) and not bool(out.terminated)
    assert float(out.parts.shaping) == pytest.approx(k * 5.0 - gamma * k * 4.2, abs=1e-4)


def test_waypoint_switch_uses_the_new_targets_potential_without_a_spike():
    k, gamma = DEFAULT.shaping_gain, DEFAULT.shaping_gamma
    first, second = (1.1, 0.0), (5.0, 0.0)
    out = step(start(first), 0, first)  # reaches `first`, ends at x = 0.8
    assert bool(out.reached)
    new_distance = rb.target_distance(out.state.pose, f32(second))  # 4.2 m
    switched = rb.continue_after_waypoint(DEFAULT, out, new_distance, jnp.asarray(True))
    # F = γ Φ_new(s') - Φ_old(s) = -γ k 4.2 + k 1.1.
    assert float(switched.parts.shaping) == pytest.approx(-gamma * k * 4.2 + k * 1.1, abs=1e-4)
    assert float(switched.reward) == pytest.approx(100.0 - gamma * k * 4.2 + k * 1.1, abs=1e-4)
    assert float(switched.state.distance) == pytest.approx(4.2, abs=1e-5)
    # The next step is an ordinary one for the new target: F = k (4.2 - γ 3.4).
    nxt = step(switched.state, 0, second)
    assert float(nxt.parts.shaping) == pytest.approx(k * (4.2 - gamma * 3.4), abs=1e-4)
    # Where nothing switched, the result is untouched.
    same = rb.continue_after_waypoint(DEFAULT, out, new_distance, jnp.asarray(False))
    assert float(same.reward) == float(out.reward)
    assert float(same.state.distance) == float(out.state.distance)


def test_paper_presets_had_the_loopholes_the_default_closes():
    """Circling safely pays the paper's +5 a step; the default pays nothing for it."""
    safe = jnp.asarray(True)
    unsafe = jnp.asarray(False)
    for preset in ("paper", "progress"):
        reward = RewardConfig.from_preset(preset)
        assert float(safety_reward(reward, safe, safe)) == 5.0
        # In and out of the unsafe band: -5 + 10 per round trip.
        cycle = safety_reward(reward, safe, unsafe) + safety_reward(reward, unsafe, safe)
        assert float(cycle) == 5.0
    for a in (safe, unsafe):
        for b in (safe, unsafe):
            assert float(safety_reward(DEFAULT, a, b)) <= 0.0


# ---------------------------------------------------------------------------
# The geodesic field against brute force
# ---------------------------------------------------------------------------

SMALL_MAP = """\
XXXXXXX
X....TX
X.XXX.X
X...X.X
X.X.X.X
XS....X
XXXXXXX
"""


def brute_free(occ: np.ndarray, radius: float, res: float) -> np.ndarray:
    """Nodes whose distance to every occupied cell square (outside counts) is >= radius."""
    height, width = occ.shape
    padded = np.pad(occ, 1, constant_values=True)
    js, is_ = np.nonzero(padded)
    is_, js = is_ - 1, js - 1
    nx, ny = int(round(width / res)), int(round(height / res))
    free = np.zeros((ny, nx), bool)
    for b in range(ny):
        for a in range(nx):
            x, y = (a + 0.5) * res, (b + 0.5) * res
            gx = np.maximum(np.maximum(is_ - x, x - (is_ + 1)), 0.0)
            gy = np.maximum(np.maximum(js - y, y - (js + 1)), 0.0)
            free[b, a] = np.min(gx * gx + gy * gy) >= radius * radius
    return free


def brute_dijkstra(free: np.ndarray, target, res: float) -> np.ndarray:
    """Heap Dijkstra over free nodes, 8-connected, no corner cutting; seeds within 2 res."""
    ny, nx = free.shape
    dist = np.full((ny, nx), np.inf)
    heap = []
    for b in range(ny):
        for a in range(nx):
            d = math.hypot((a + 0.5) * res - target[0], (b + 0.5) * res - target[1])
            if free[b, a] and d <= 2 * res + 1e-9:
                dist[b, a] = d
                heap.append((d, b, a))
    heapq.heapify(heap)
    while heap:
        d, b, a = heapq.heappop(heap)
        if d > dist[b, a]:
            continue
        for db in (-1, 0, 1):
            for da in (-1, 0, 1):
                nb, na = b + db, a + da
                if not (db or da) or not (0 <= nb < ny and 0 <= na < nx) or not free[nb, na]:
                    continue
                if db and da and not (free[b, na] and free[nb, a]):
                    continue
                nd = d + res * math.hypot(db, da)
                if nd < dist[nb, na]:
                    dist[nb, na] = nd
                    heapq.heappush(heap, (nd, nb, na))
    return dist


def test_geodesic_field_matches_brute_force_dijkstra():
    from envs import map_files

    occ = np.asarray([[c == "X" for c in row] for row in reversed(SMALL_MAP.split())], dtype=bool)
    start, target = map_files.cell_centre((1, 1)), map_files.cell_centre((5, 5))
    res, radius = planning.FIELD_RESOLUTION, CFG.radius
    free = brute_free(occ, radius, res)
    np.testing.assert_array_equal(planning.inflated_free(occ, radius, res), free)
    expected = brute_dijkstra(free, target, res)
    field = planning.distance_field(occ, target, radius=radius)
    reachable = np.isfinite(expected)
    assert reachable.sum() > 0.5 * free.sum()
    np.testing.assert_allclose(field[reachable], expected[reachable], rtol=1e-6, atol=1e-5)
    # Blocked nodes next to free ones hold finite values, so every read is finite.
    assert np.isfinite(field).all()
    # Around the walls the path is much longer than the straight line.
    at = lambda xy: np.asarray(grid_geometry.field_lookup(jnp.asarray(field), jnp.asarray(xy), res))
    assert float(at(start)) > 1.3 * float(np.linalg.norm(start - target))
    # The jitted lookup is a bilinear read of the field (numpy twin), incl. a stack.
    rng = np.random.default_rng(1)
    xy = rng.uniform(0, 7, (300, 2)).astype(np.float32)
    np.testing.assert_allclose(
        at(xy), numpy_bilinear(field.astype(np.float64), xy, res), rtol=1e-5, atol=1e-4
    )
    stacked = jnp.asarray(np.stack([np.zeros_like(field), field]))
    np.testing.assert_allclose(
        np.asarray(grid_geometry.field_lookup(stacked, jnp.asarray(xy), res, 1)), at(xy), atol=1e-6
    )


def test_geodesic_field_on_an_open_map_is_the_straight_line_within_octile_error():
    occ = np.zeros((10, 10), bool)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    target = grid_geometry.target_point(occ.shape)
    field = planning.distance_field(occ, target, radius=0.2)
    xy = np.asarray([(1.5, 1.5), (5.0, 3.0), (2.0, 8.0), (8.0, 8.0)], np.float32)
    geodesic = np.asarray(grid_geometry.field_lookup(jnp.asarray(field), jnp.asarray(xy), 0.1))
    straight = np.linalg.norm(xy - target, axis=-1)
    # 8-connected lengths exceed the straight line by at most 1 / cos(22.5°) - 1 ≈ 8 %.
    assert np.all(geodesic >= straight - 0.02)
    assert np.all(geodesic <= straight / math.cos(math.pi / 8) + 0.02)
