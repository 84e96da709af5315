"""Greedy evaluation of a policy driving every robot of a fleet (`e1-fleet`, tour task).

One *fleet episode* resets a fleet env (K robots, each on its own tour,
docs/fleet.md) and runs the greedy policy on every robot until each robot's first
episode has ended (tour completed, collision or time-out) or `max_steps` steps have
passed. A robot whose first episode has ended starts another one, as the env does, and
keeps driving among the others; only first episodes are counted. Per robot and fleet
episode it records:

* the outcome (`envs.outcomes.Outcome`) and the step its first episode ended at;
* whether a collision was a *robot–robot* one (`FleetEnv.robot_contacts`: the first
  colliding sub-step touches another robot, not the scene) or a *static* one;
* the tour's targets reached (`legs`);
* a *deadlock*: the robot made no progress for `deadlock_steps` consecutive steps,
  progress meaning that its distance to its current target fell `PROGRESS_M` below
  the least distance it had reached on that leg (a new target starts a new count).

The tour's starts are fixed, so a greedy policy would drive nearly the same fleet
episode every time (only robots that restart early, or robots beyond the tour's seven
points, draw their starts): `jittered_fleet_reset` moves and turns each robot's start a little at
random (what `experiments.fleet` does unless `--no-jitter`).

`summarize` turns the episodes of each seed into rates with 95 % Wilson intervals
(`experiments.stats.wilson_interval`): per robot success (tours completed), all tours
of an episode completed, robot–robot and static collisions (per robot episode), the
share of fleet episodes with any robot–robot collision, time-outs, deadlocks (per robot
and per fleet episode), and the time until every robot had completed its tour (mean
over the fleet episodes in which all did; steps x the action's duration).

`make_fleet_evaluate(..., record=R)` also records the poses of the first `R` fleet
episodes (`FleetEpisodes.poses [T+1, R, K, 3]`: the starts, then each robot's pose
after every step of its first episode, NaN after that episode's end), what
`experiments.fleet` writes as `fleet_paths.npz` (`experiments.fleet_paths`).

A `nddqn_jax.evaluate.MemoryPolicy` (the tracking safety layer,
`nddqn_jax.shield.make_tracking_policy`) can drive the fleet in place of a plain
policy: it sees the robots as rows `[N K, O]` (row `n K + k` is robot `k` of fleet
episode `n`), a robot's memory starts afresh (the policy's `init`) wherever that
robot's episode ended, since its next scan is of a new episode, and the steps on which
it overrode its network are counted over each robot's first episode
(`FleetEpisodes.overrides`, `summarize`'s `override_share`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from envs.outcomes import Outcome
from experiments import stats
from nddqn_jax.episodes import outcome_code, task_reward
from nddqn_jax.evaluate import MemoryPolicy

PROGRESS_M = 0.05  # metres closer to the target that count as progress
DEADLOCK_STEPS = 30  # steps without progress that make a deadlock


class FleetEpisodes(NamedTuple):
    """Each robot's first episode in each fleet episode, `[N, K]` each."""

    outcome: jax.Array  # i8 Outcome; UNFINISHED when max_steps cut it
    end_step: jax.Array  # i32 the step (1-based) the episode ended at; 0 if unfinished
    robot_collision: jax.Array  # bool, ended by touching another robot
    legs: jax.Array  # i32 targets of the tour reached
    deadlock: jax.Array  # bool, no progress for deadlock_steps steps at some point
    episode_return: jax.Array  # f32 task return (no shaping)
    # i32 steps of the first episode on which a `MemoryPolicy` overrode its network,
    # and the steps that episode ran (its end step, or all steps run when unfinished);
    # None for a plain policy.
    overrides: Any = None
    steps: Any = None
    # f32 [T+1, R, K, 3] poses of the first R fleet episodes with `record=R`: row 0 the
    # starts, row t the pose after step t (before an auto-reset moved the robot) while
    # the robot's first episode runs, NaN after its end; None without `record`.
    poses: Any = None


def jittered_fleet_reset(env, radius: float, max_angle: float):
    """`reset_fn(key)` for `make_fleet_evaluate`: every robot's own start (`env.reset`)
    moved by up to `radius` metres (uniform over the disc) and turned by up to
    `max_angle` radians, each robot drawn on its own, as `envs.jitter.jittered_reset`
    does for one robot. Starts keep `goal_clearance` from the scene and `start_gap`
    from each other (1 m each in `e1-fleet`), so with E1's 0.3 m no jittered start
    touches the scene or another robot (two starts 1 m apart stay 0.4 m = two radii
    apart at worst)."""
    num = int(env.num_robots)

    def reset(key):
        key, offset_key = jax.random.split(key)
        start = env.reset(key).info["robot"].pose  # [K, 3]
        r_key, phi_key, theta_key = jax.random.split(offset_key, 3)
        r = radius * jnp.sqrt(jax.random.uniform(r_key, (num,)))
        phi = jax.random.uniform(phi_key, (num,), minval=-jnp.pi, maxval=jnp.pi)
        turn = jax.random.uniform(theta_key, (num,), minval=-max_angle, maxval=max_angle)
        offset = jnp.stack([r * jnp.cos(phi), r * jnp.sin(phi), turn], axis=-1)
        return env.reset_at(key, start + offset.astype(start.dtype))

    return reset


def make_fleet_evaluate(
    env,
    policy_fn: Callable[[Any, jax.Array], jax.Array],
    num_episodes: int,
    max_steps: int,
    deadlock_steps: int = DEADLOCK_STEPS,
    reset_fn: Callable[[jax.Array], Any] | None = None,
    record: int = 0,
) -> Callable[[Any, jax.Array], FleetEpisodes]:
    """`evaluate(params, key) -> FleetEpisodes` of `num_episodes` fleet episodes on the
    fleet `env` (a `FleetEnv`); `policy_fn(params, obs [..., O]) -> [...]` i32 acts for
    every robot with the same parameters. `reset_fn(key) -> State` replaces `env.reset`
    for the fleet episodes' starts (e.g. `jittered_fleet_reset`). A `MemoryPolicy` as
    `policy_fn` acts on rows `[N K, O]` with a memory per robot, reset to its `init`
    where the robot's episode ended, and its overrides are counted (module docstring).
    `record=R` (0 to `num_episodes`) records the poses of the first R fleet episodes
    (`FleetEpisodes.poses`)."""
    if num_episodes < 1 or max_steps < 1 or deadlock_steps < 1:
        raise ValueError(
            f"num_episodes, max_steps and deadlock_steps must be >= 1, got "
            f"{num_episodes}, {max_steps}, {deadlock_steps}"
        )
    if not 0 <= record <= num_episodes:
        raise ValueError(f"record must be from 0 to num_episodes ({num_episodes}), got {record}")
    reset = jax.vmap(env.reset if reset_fn is None else reset_fn)
    step = jax.vmap(env.step)
    contacts = jax.vmap(env.robot_contacts)
    shape = (num_episodes, int(env.num_robots))
    rows = shape[0] * shape[1]
    with_memory = isinstance(policy_fn, MemoryPolicy)

    def act(params, obs, memory):
        """(action [N, K], overridden [N, K] bool or None, memory)."""
        if not with_memory:
            return policy_fn(params, obs), None, memory
        action, overridden, memory = policy_fn.act(
            params, jnp.reshape(obs, (rows, obs.shape[-1])), memory
        )
        return jnp.reshape(action, shape), jnp.reshape(overridden, shape), memory

    def restart(memory, done):
        """`memory` with each row whose episode ended (`done [N, K]`) set afresh."""
        if not with_memory:
            return memory
        ended = jnp.reshape(done > 0, (rows,))

        def pick(fresh, old):
            mask = jnp.reshape(ended, (rows,) + (1,) * (old.ndim - 1))
            return jnp.where(mask, fresh, old)

        return jax.tree.map(pick, policy_fn.init(rows), memory)

    def distance(state):
        pose = state.info["robot"].pose[..., :2]
        return jnp.linalg.norm(pose - state.info["task"].target, axis=-1)

    def evaluate(params, key: jax.Array) -> FleetEpisodes:
        state = reset(jax.random.split(key, num_episodes))
        zero_i = jnp.zeros(shape, jnp.int32)
        false = jnp.zeros(shape, bool)
        episodes = FleetEpisodes(
            jnp.full(shape, Outcome.UNFINISHED, jnp.int8),
            zero_i,
            false,
            zero_i,
            false,
            jnp.zeros(shape, jnp.float32),
            zero_i if with_memory else None,
            zero_i if with_memory else None,
        )
        memory0 = policy_fn.init(rows) if with_memory else ()
        if record:
            start = state.info["robot"].pose[:record].astype(jnp.float32)
            poses0 = jnp.full((max_steps + 1, *start.shape), jnp.nan, jnp.float32)
            episodes = episodes._replace(poses=poses0.at[0].set(start))
        # (state, finished, best distance on the leg, steps since progress, episodes,
        # the policy's memory)
        carry0 = (state, false, distance(state), zero_i, episodes, memory0)

        def body(loop):
            t, (state, finished, best, since, ep, memory) = loop
            action, overridden, memory = act(params, state.obs, memory)  # [N, K]
            robot_contact = contacts(state, action)
            target_tm1 = state.info["task"].target
            state = step(state, action)
            memory = restart(memory, state.done)  # the next scan is a new episode's
            running = ~finished
            ends = running & (state.done > 0)
            outcome = outcome_code(state.metrics)
            legs = jnp.sum(state.info["legs"].reached, axis=-1).astype(jnp.int32)
            # Progress on the leg: a new target (or a fresh episode) restarts the count.
            dist = distance(state)
            new_leg = jnp.any(state.info["task"].target != target_tm1, axis=-1)
            improved = dist < best - PROGRESS_M
            fresh = new_leg | improved | (state.done > 0)
            best = jnp.where(fresh, dist, best)
            since = jnp.where(fresh, 0, since + 1)
            ep = FleetEpisodes(
                jnp.where(ends, outcome, ep.outcome),
                jnp.where(ends, t + 1, ep.end_step),
                jnp.where(ends, robot_contact & (outcome == Outcome.COLLISION), ep.robot_collision),
                jnp.where(ends, legs, ep.legs),
                ep.deadlock | (running & (since >= deadlock_steps)),
                ep.episode_return
                + jnp.where(running, task_reward(state.reward, state.metrics), 0.0),
                None
                if overridden is None
                else ep.overrides + (overridden & running).astype(jnp.int32),
                None if overridden is None else ep.steps + running.astype(jnp.int32),
                None if ep.poses is None else _record_poses(ep.poses, t, state, running),
            )
            return t + 1, (state, finished | ends, best, since, ep, memory)

        def unfinished(loop):
            t, (_, finished, *_) = loop
            return (t < max_steps) & ~jnp.all(finished)

        loop0 = (jnp.zeros((), jnp.int32), carry0)
        _, (*_, episodes, _) = jax.lax.while_loop(unfinished, body, loop0)
        return episodes

    return evaluate


def _record_poses(poses: jax.Array, t: jax.Array, state, running: jax.Array) -> jax.Array:
    """`poses [T+1, R, K, 3]` with row `t + 1` set to the pose each of the first R fleet
    episodes' robots ended step `t` in (`last_pose`: before an auto-reset), NaN for a
    robot whose first episode had already ended (`running [N, K]` False)."""
    count = poses.shape[1]
    pose = state.info.get("last_pose", state.info["robot"].pose)[:count].astype(jnp.float32)
    pose = jnp.where(running[:count, :, None], pose, jnp.nan)
    return jax.lax.dynamic_update_index_in_dim(poses, pose, t + 1, 0)


def shield_config(obstacle_speed: float | None = None):
    """The tracking layer of `experiments.fleet --shield`: E2's setting
    (`nddqn_jax.shield.TRACKING`) with the speed cap ``obstacle_speed`` (its default
    when None; ValueError when negative)."""
    from nddqn_jax import shield

    return shield.tracking_config(
        shield.TRACKING_SPEED if obstacle_speed is None else obstacle_speed
    )


def tracking_policy(values_fn, env, config) -> MemoryPolicy:
    """The tracking layer of `config` for the fleet robot of `env` over the network
    `values_fn(params, obs) [..., A]` (`nddqn_jax.shield.make_tracking_policy`)."""
    from nddqn_jax import shield

    return shield.make_tracking_policy(values_fn, shield.make_tables(env.config.robot, config))


def _rate(count: int, n: int) -> dict[str, Any]:
    """A share with its 95 % Wilson interval: {rate, low, high, count, n}."""
    low, high = stats.wilson_interval(count, n)
    rate = count / n if n else float("nan")
    return {"rate": rate, "low": low, "high": high, "count": int(count), "n": int(n)}


def summarize(episodes: FleetEpisodes | dict[str, np.ndarray], action_duration: float):
    """The module docstring's metrics of `[N, K]` fleet episodes (numpy or jax)."""
    ep = {
        k: np.asarray(v)
        for k, v in (episodes._asdict() if hasattr(episodes, "_asdict") else episodes).items()
        if v is not None
    }
    outcome = ep["outcome"]
    num, num_robots = outcome.shape
    success = outcome == Outcome.SUCCESS
    collision = outcome == Outcome.COLLISION
    robot_hit = ep["robot_collision"] & collision
    static_hit = collision & ~robot_hit
    all_done = np.all(success, axis=1)
    times = ep["end_step"].max(axis=1)[all_done] * action_duration
    cells = num * num_robots
    return {
        "fleet_episodes": int(num),
        "robots": int(num_robots),
        "success": _rate(int(success.sum()), cells),
        "success_per_robot": [_rate(int(success[:, k].sum()), num) for k in range(num_robots)],
        "all_tours_completed": _rate(int(all_done.sum()), num),
        "robot_collision": _rate(int(robot_hit.sum()), cells),
        "static_collision": _rate(int(static_hit.sum()), cells),
        "episodes_with_robot_collision": _rate(int(np.any(robot_hit, axis=1).sum()), num),
        "timeout": _rate(int((outcome == Outcome.TIMEOUT).sum()), cells),
        "unfinished": _rate(int((outcome == Outcome.UNFINISHED).sum()), cells),
        "deadlock": _rate(int(ep["deadlock"].sum()), cells),
        "episodes_with_deadlock": _rate(int(np.any(ep["deadlock"], axis=1).sum()), num),
        "time_all_tours_s": {
            "mean": float(np.mean(times)) if times.size else float("nan"),
            "max": float(np.max(times)) if times.size else float("nan"),
            "n": int(times.size),
        },
        "mean_legs": float(np.mean(ep["legs"])),
        "mean_return": float(np.mean(ep["episode_return"])),
        **_override_share(ep),
    }


def _override_share(ep: dict[str, np.ndarray]) -> dict[str, Any]:
    """`{"override_share": {share, overridden, steps}}` over the robots' first episodes
    when the episodes count a safety layer's overrides; `{}` for a plain policy."""
    if ep.get("overrides") is None or ep.get("steps") is None:
        return {}
    overridden, steps = int(np.sum(ep["overrides"])), int(np.sum(ep["steps"]))
    share = overridden / steps if steps else float("nan")
    return {"override_share": {"share": share, "overridden": overridden, "steps": steps}}


def pooled(per_seed: Sequence[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The fleet episodes of several seeds as one `[S N, K]` set (each array joined;
    fields that are None, as a plain policy's overrides, are left out, and so are the
    recorded poses, whose first axis is time)."""
    return {
        k: np.concatenate([np.asarray(s[k]) for s in per_seed])
        for k, v in per_seed[0].items()
        if v is not None and k != "poses"
    }


def _cell(rate: dict[str, Any]) -> str:
    if not rate["n"]:
        return "–"
    return f"{rate['rate']:.2f} [{rate['low']:.2f}, {rate['high']:.2f}]"


TABLE_HEADER = (
    "| policy | robots | fleet episodes | success (robot tours) | all tours | "
    "robot–robot coll. | static coll. | episodes w/ robot–robot coll. | deadlock | "
    "time to all tours (s) |",
    "|---|---|---|---|---|---|---|---|---|---|",
)


def table_row(name: str, summary: dict[str, Any]) -> str:
    """One Markdown row of `TABLE_HEADER` (rates with their 95 % Wilson intervals)."""
    time = summary["time_all_tours_s"]
    when = f"{time['mean']:.1f} (n={time['n']})" if time["n"] else "–"
    cells = [
        name,
        str(summary["robots"]),
        str(summary["fleet_episodes"]),
        _cell(summary["success"]),
        _cell(summary["all_tours_completed"]),
        _cell(summary["robot_collision"]),
        _cell(summary["static_collision"]),
        _cell(summary["episodes_with_robot_collision"]),
        _cell(summary["deadlock"]),
        when,
    ]
    return "| " + " | ".join(cells) + " |"
