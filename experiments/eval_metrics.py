"""Evaluation metrics in numpy: per-episode metrics, aggregates over seeds, pooled
rates with Wilson intervals, SPL and the classes of collisions with movers.

Definitions (docs/metrics.md), per evaluation episode: *time* is steps × the env's
`action_duration` (1 s by default); *path length*
the sum of travelled arc lengths; a *turn* a maximal run of steps with ω ≠ 0;
*average curvature* the mean |ω|/v over the steps; *length ratio* the path length
over the shortest collision-free path of the map (A* under the robot's radius; grid
maps only); *SPL* success × shortest / max(path, shortest); `length_ratio_drivable`
and `spl_drivable` the same against the robot's own shortest drivable length (a
single grid map's main task only, `envs/drivable_length.py`). Path metrics are
averaged over successful episodes (a crash's short path is not a good path); rates
and returns over all episodes. Across seeds: mean and sample standard deviation.
"""

from __future__ import annotations

import math
from typing import Any

import jax.numpy as jnp
import numpy as np

from envs.outcomes import Outcome
from experiments import stats

# The evaluation metrics, in the order every table shows them.
METRICS = (
    "success_rate",
    "per_leg_success",
    "collision_rate",
    "timeout_rate",
    "mean_return",
    "time_s",
    "path_length_m",
    "turns",
    "average_curvature",
    "length_ratio",
    "length_ratio_drivable",
    "spl",
    "spl_drivable",
)


def _mean(values) -> float:
    values = np.asarray(values, dtype=float)
    return float(np.mean(values)) if values.size else float("nan")


def _nan_to_none(tree):
    if isinstance(tree, dict):
        return {k: _nan_to_none(v) for k, v in tree.items()}
    if isinstance(tree, list | tuple):
        return [_nan_to_none(v) for v in tree]
    if isinstance(tree, float) and not math.isfinite(tree):
        return None
    return tree


def episode_metrics(
    result,
    shortest_length: float | None,
    action_duration: float = 1.0,
    drivable_length: float | None = None,
):
    """The metrics of one seed's evaluation (docs/metrics.md); numpy arrays of [N] leaves.

    `shortest_length`: the env's one shortest path (metres), or None; a result with its
    own per-episode `shortest` (random start/goal pairs) uses that instead.
    `drivable_length`: the robot's own shortest drivable length of the env's one start
    and target (metres), or None; it adds `length_ratio_drivable` and `spl_drivable`
    (never for a result with its own per-episode `shortest`)."""
    own_shortest = getattr(result, "shortest", None) is not None
    if own_shortest:
        shortest_length = np.asarray(result.shortest, dtype=float)
    outcome = np.asarray(result.outcome)
    success = outcome == Outcome.SUCCESS
    path = result.path
    steps = np.asarray(path.num_steps, dtype=float)
    length = np.asarray(path.path_length, dtype=float)
    turns = np.asarray(path.num_turns, dtype=float)
    curvature = np.where(steps > 0, np.asarray(path.curvature_sum) / np.maximum(steps, 1), 0.0)
    metrics = {
        "episodes": int(outcome.size),
        "success_rate": float(np.mean(success)),
        "collision_rate": float(np.mean(outcome == Outcome.COLLISION)),
        "timeout_rate": float(np.mean(outcome == Outcome.TIMEOUT)),
        "mean_return": _mean(result.episode_return),
        "time_s": _mean(steps[success] * action_duration),
        "path_length_m": _mean(length[success]),
        "turns": _mean(turns[success]),
        "average_curvature": _mean(curvature[success]),
    }
    legs = getattr(result, "legs_reached", None)
    if legs is not None:
        legs = np.asarray(legs, dtype=float)
        attempted = legs + (~success).astype(float)  # a failed episode failed one more leg
        metrics["legs_reached"] = float(np.sum(legs))
        metrics["legs_attempted"] = float(np.sum(attempted))
        metrics["per_leg_success"] = float(np.sum(legs) / max(np.sum(attempted), 1.0))
    if shortest_length is not None and np.all(np.asarray(shortest_length) > 0):
        shortest = np.broadcast_to(np.asarray(shortest_length, dtype=float), length.shape)
        metrics["length_ratio"] = _mean(length[success] / shortest[success])
        metrics["spl"] = float(np.mean(episode_spl(outcome, shortest, length)))
    if drivable_length is not None and drivable_length > 0 and not own_shortest:
        metrics["length_ratio_drivable"] = _mean(length[success] / drivable_length)
        drivable = np.full(length.shape, float(drivable_length))
        metrics["spl_drivable"] = float(np.mean(episode_spl(outcome, drivable, length)))
    return metrics


def episode_spl(outcome, shortest, length) -> np.ndarray:
    """Each episode's SPL (docs/metrics.md): success × shortest / max(path, shortest)."""
    shortest, length = np.asarray(shortest, dtype=float), np.asarray(length, dtype=float)
    success = np.asarray(outcome) == Outcome.SUCCESS
    return np.where(success, shortest / np.maximum(length, shortest), 0.0)


def aggregate(per_seed: list[dict[str, float]]) -> dict[str, dict[str, float]]:
    """mean and sample std over seeds of every metric."""
    out = {}
    for key in per_seed[0]:
        values = np.array([m[key] for m in per_seed], dtype=float)
        finite = values[np.isfinite(values)]
        out[key] = {
            "mean": float(np.mean(finite)) if finite.size else float("nan"),
            "std": float(np.std(finite, ddof=1)) if finite.size > 1 else 0.0,
            "n": int(finite.size),
        }
    return out


def pooled(results) -> dict[str, Any]:
    """Success and per-leg success over every episode of every seed, with 95 % Wilson
    score intervals over episodes (legs)."""
    outcome = np.asarray(results.outcome).ravel()
    successes = int(np.sum(outcome == Outcome.SUCCESS))
    out = {"episodes": int(outcome.size), "successes": successes,
           "success_wilson95": list(stats.wilson_interval(successes, outcome.size))}  # fmt: skip
    if results.legs_reached is not None:
        legs = np.asarray(results.legs_reached).ravel()
        attempted = int(np.sum(legs) + np.sum(outcome != Outcome.SUCCESS))
        out.update(
            legs_reached=int(np.sum(legs)),
            legs_attempted=attempted,
            per_leg_wilson95=list(stats.wilson_interval(int(np.sum(legs)), attempted)),
        )
    return out


SEEN_STEPS = 3  # a mover counts as seen when it was in the sensor fan in the last 3 steps
COLLISION_CLASSES = ("static", "mover_seen", "mover_unseen")


def classify_collisions(env, results, seen_steps: int = SEEN_STEPS) -> dict[str, Any] | None:
    """Each collision of an evaluation with movers (E2) as `static` (the robot was
    nearer a wall or box than any mover when it stopped), `mover_seen` (a mover, which
    stood inside the sensor fan's angles and within range, counting its radius, at one
    of the last `seen_steps` recorded poses) or `mover_unseen` (a mover that never did).

    `results`: a batched `EvalResult` ([S, ...] leaves, with `movers`). The collision
    pose is the last one recorded (`last_pose`: the last collision-free sub-step) with
    the movers recorded beside it. Returns counts and shares over all seeds, or None
    for results without movers. The fan is `RobotConfig.sensor_angles`' extent.
    """
    if results.movers is None:
        return None
    robot = env.config.robot
    mover_radius = float(env.config.layout.mover_radius)
    low, high = min(robot.sensor_angles), max(robot.sensor_angles)
    poses = np.asarray(results.poses)  # [S, T + 1, N, 3]
    movers = np.asarray(results.movers)  # [S, T + 1, N, M, 2]
    outcome = np.asarray(results.outcome)  # [S, N]
    length = np.asarray(results.length)  # [S, N]
    counts = dict.fromkeys(COLLISION_CLASSES, 0)
    seeds, episodes = np.nonzero(outcome == Outcome.COLLISION)
    if seeds.size:
        end = length[seeds, episodes]
        pose = poses[seeds, end, episodes]  # [K, 3]
        mover = movers[seeds, end, episodes]  # [K, M, 2]
        far = np.full_like(mover, 1e4)  # the static scene alone
        static = np.asarray(env.clearance_at(jnp.asarray(pose), jnp.asarray(far)))
        gap = np.linalg.norm(mover - pose[:, None, :2], axis=-1) - mover_radius - robot.radius
        nearest = np.argmin(gap, axis=1)  # [K]
        for k in range(seeds.size):
            if static[k] <= gap[k, nearest[k]]:
                counts["static"] += 1
                continue
            seen = False
            for t in range(max(0, end[k] - seen_steps + 1), end[k] + 1):
                x, y, theta = poses[seeds[k], t, episodes[k]]
                mx, my = movers[seeds[k], t, episodes[k], nearest[k]]
                dist = math.hypot(mx - x, my - y)
                bearing = math.atan2(my - y, mx - x) - theta
                bearing = (bearing + math.pi) % (2 * math.pi) - math.pi
                half = math.asin(min(1.0, mover_radius / max(dist, 1e-9)))
                in_fan = low - half <= bearing <= high + half
                seen |= in_fan and dist - mover_radius <= robot.max_range
            counts["mover_seen" if seen else "mover_unseen"] += 1
    total = int(seeds.size)
    return {
        "collisions": total,
        **counts,
        "shares": {name: (counts[name] / total if total else None) for name in COLLISION_CLASSES},
        "definition": (
            f"static: nearer a static obstacle than any mover at the collision; mover_seen: "
            f"the mover was within the sensor fan ({low:.3g}..{high:.3g} rad, its radius "
            f"counted) and {robot.max_range:g} m at one of the last {seen_steps} poses"
        ),
    }
