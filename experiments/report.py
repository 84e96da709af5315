"""After training: greedy evaluation, eval.json, the figures and summary.md of a run.

Definitions (docs/metrics.md), per evaluation episode: *time* is steps × the env's
`action_duration` (1 s by default); *path length*
the sum of travelled arc lengths; a *turn* a maximal run of steps with ω ≠ 0;
*average curvature* the mean |ω|/v over the steps; *length ratio* the path length
over the shortest collision-free path of the map (A* under the robot's radius; grid
maps only); *SPL* success × shortest / max(path, shortest). Path metrics are
averaged over successful episodes (a crash's short path is not a good path); rates
and returns over all episodes. Across seeds: mean and sample standard deviation.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from envs.outcomes import Outcome
from envs.outcomes import name as outcome_name
from experiments import stats
from nddqn_jax.evaluate import make_evaluate
from nddqn_jax.presets import label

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
    "spl",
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


def episode_metrics(result, shortest_length: float | None, action_duration: float = 1.0):
    """The metrics of one seed's evaluation (docs/metrics.md); numpy arrays of [N] leaves.

    `shortest_length`: the env's one shortest path (metres), or None; a result with its
    own per-episode `shortest` (random start/goal pairs) uses that instead."""
    if getattr(result, "shortest", None) is not None:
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


def episode_limit(env) -> int:
    """The env's time-out in steps (its robot config's `episode_step_limit`), 800 if it
    does not say."""
    robot = getattr(getattr(env, "config", None), "robot", None)
    limit = getattr(robot, "episode_step_limit", None)
    return int(getattr(robot, "max_episode_steps", 800) if limit is None else limit)


_episode_limit = episode_limit  # the older name


# Evaluations beyond the main one (docs/metrics.md). Their episodes come from one
# fixed key, the same for every seed and never drawn by training (whose keys are
# PRNGKey(seed + k) and their splits), so seeds are compared on the same episodes.
EVAL_KEY = 20_261_215
RANDOM_GOAL_EPISODES = 200
RANDOM_PAIR_EPISODES = 200
NOISE_STDS = (0.01, 0.05, 0.08)  # metres, on the observed ranges
JITTER = (0.3, 0.5)  # start jitter: up to 0.3 m from the start, up to 0.5 rad of heading


def _seed_keys(seed: int, num_seeds: int) -> np.ndarray:
    return np.stack([np.asarray(jax.random.PRNGKey(seed + k)) for k in range(num_seeds)])


def _evaluator(agent, env, num_episodes: int, **options):
    """`run(params [S, ...], keys [S, 2], noise_std=0.0, alt_reset=False)`: the
    evaluation of every seed, jitted once (the noise level and the choice of start are
    traced, so each reuses the compilation; `alt_reset=True` starts from the
    `alt_reset_fn` of `options`)."""
    evaluate = make_evaluate(
        env, agent.greedy_action, num_episodes, episode_limit(env) + 1, **options
    )
    batched = jax.jit(jax.vmap(evaluate, in_axes=(0, 0, None, None)))

    def run(params, keys, noise_std: float = 0.0, alt_reset: bool = False):
        return jax.device_get(batched(params, keys, np.float32(noise_std), np.bool_(alt_reset)))

    return run


def scene_shortest(env, results):
    """`results` with `shortest` [S, N] filled in for an MJX scene's single-goal
    episodes: the geodesic length from each episode's start to its target over the
    static layout (`envs.planning.scene_distance_fields`; the movers are not in it)."""
    from envs import planning
    from envs.grid_geometry import field_lookup

    layout, radius = env.config.layout, env.config.robot.radius
    starts = np.asarray(results.poses)[:, 0, :, :2]  # [S, N, 2]
    targets = np.asarray(results.target)  # [S, N, 2]
    # One field per distinct target (the fixed evaluation key gives every seed the same
    # episodes), then one batched lookup of every start in its own target's field.
    unique, which = np.unique(targets.reshape(-1, 2), axis=0, return_inverse=True)
    fields = planning.scene_distance_fields(layout, unique, radius=radius)  # [U, NY, NX]
    shortest = field_lookup(
        jnp.asarray(fields),
        jnp.asarray(starts.reshape(-1, 2), jnp.float32),
        planning.FIELD_RESOLUTION,
        jnp.asarray(which.reshape(-1), jnp.int32),
    )
    shortest = np.asarray(shortest).reshape(targets.shape[:2])
    return results._replace(shortest=shortest)


def single_shortest(env) -> float | None:
    """The one shortest path (metres) of an env with one start and target (a single
    grid map's A* length, the reference of its SPL), else None."""
    shortest = getattr(env, "shortest_length", None)
    return float(shortest) if np.ndim(shortest) == 0 and shortest else None


def _pool(env) -> dict[str, Any]:
    """Which pool an evaluation's layouts come from (a generated scene's or a grid's)."""
    config = env.config
    if hasattr(env, "num_layouts"):  # scene-random
        return {"held_out": bool(getattr(config, "held_out", False)),
                "layout_seed": getattr(config, "layout_seed", None),
                "num_layouts": int(env.num_layouts)}  # fmt: skip
    return {"held_out": bool(config.held_out), "map_seed": int(config.map_seed),
            "num_maps": int(env.num_maps)}  # fmt: skip


def _action_duration(env) -> float:
    """Seconds one action lasts in `env` (its robot config's), 1 s if it does not say."""
    robot = getattr(getattr(env, "config", None), "robot", None)
    return float(getattr(robot, "action_duration", 1.0))


def _per_seed_metrics(
    results, num_seeds: int, shortest: float | None, action_duration: float = 1.0
) -> list[dict]:
    return [
        episode_metrics(
            jax.tree_util.tree_map(lambda x, k=k: x[k], results), shortest, action_duration
        )
        for k in range(num_seeds)
    ]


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


def _section(
    results, num_seeds: int, shortest: float | None, episodes: int, action_duration: float = 1.0
) -> dict:
    per_seed = _per_seed_metrics(results, num_seeds, shortest, action_duration)
    return {
        "episodes_per_seed": episodes,
        "per_seed": per_seed,
        "aggregate": aggregate(per_seed),
        "pooled": pooled(results),
    }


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


def jittered_reset(env, radius: float, max_angle: float):
    """`reset_fn(key)` for `make_evaluate`: the env's first pose, moved by up to `radius`
    metres (uniform over the disc) and turned by up to `max_angle` radians; None for
    envs that cannot start at a given pose (only the MJX scenes have `reset_at(pose)`)."""
    if not hasattr(env, "reset_at") or "pose" not in env.reset_at.__code__.co_varnames:
        return None

    def reset(key):
        key, offset_key = jax.random.split(key)
        start = env.reset(key).info["robot"].pose
        r_key, phi_key, theta_key = jax.random.split(offset_key, 3)
        r = radius * jnp.sqrt(jax.random.uniform(r_key))
        phi = jax.random.uniform(phi_key, minval=-jnp.pi, maxval=jnp.pi)
        turn = jax.random.uniform(theta_key, minval=-max_angle, maxval=max_angle)
        offset = jnp.stack([r * jnp.cos(phi), r * jnp.sin(phi), turn]).astype(start.dtype)
        return env.reset_at(key, pose=start + offset)

    return reset


def evaluate_and_write(
    out: Path,
    agent,
    env,
    result,
    num_episodes: int,
    run_config,
    *,
    random_goals_env=None,
    random_pairs_env=None,
    robustness: bool = True,
    sections: dict[str, tuple[Any, int]] | None = None,
):
    """Greedy evaluation of every seed; writes eval.json and eval_paths.npz.

    The main evaluation runs `num_episodes` on `env` (the experiment's task: the tour
    for E1/E2, the map's start and target on a grid). Then, each on episodes from the
    fixed `EVAL_KEY`:
    - `random_goals`: `RANDOM_GOAL_EPISODES` episodes of `random_goals_env` (E1/E2:
      a random start and 7 random goals), when given;
    - `random_pairs`: `RANDOM_PAIR_EPISODES` episodes of `random_pairs_env` (grid
      maps: a random start and heading, one random target; E1/E2: a random start and
      one random goal; SPL against each pair's own shortest path), when given;
    - `robustness`: the main task under range noise of each of `NOISE_STDS`, and from
      a jittered start (`JITTER`, MJX scenes only), `num_episodes` each;
      `robustness=False` skips it;
    - `sections`: `{name: (env, episodes)}`, one section each (`evaluate_sections`).
    Per-leg success counts the targets reached over the targets attempted (a failed
    episode attempted one more); `pooled` adds 95 % Wilson intervals over episodes.
    """
    params = result.state.params
    num_seeds = run_config.num_seeds
    shortest = single_shortest(env)
    # The jittered start shares the main task's compilation (a traced choice of reset).
    jitter_reset = jittered_reset(env, *JITTER) if robustness else None
    run_main = _evaluator(agent, env, num_episodes, alt_reset_fn=jitter_reset)
    results = run_main(params, _seed_keys(10_000 + run_config.seed, num_seeds))
    seconds = _action_duration(env)
    per_seed = _per_seed_metrics(results, num_seeds, shortest, seconds)
    fixed_keys = np.stack([np.asarray(jax.random.PRNGKey(EVAL_KEY))] * num_seeds)
    evaluation = {
        "episodes_per_seed": num_episodes,
        "seeds": [run_config.seed + k for k in range(num_seeds)],
        **_collision_section(env, results),
        "per_seed": per_seed,
        "aggregate": aggregate(per_seed),
        "pooled": pooled(results),
        "converged_at": result.converged_at,
        "threshold": run_config.success_threshold,
        "convergence_definition": (
            f"first chunk after which the moving success rate over the last "
            f"{run_config.success_window} training episodes stays >= "
            f"{run_config.success_threshold} until the end of training"
        ),
        "train_wall_s": result.wall_s,
        "train_env_steps": int(np.max(np.asarray(result.state.env_steps))),
        **stop_section(result, run_config),
        "shortest_length_m": shortest,
    }
    if random_goals_env is not None:
        goals = _evaluator(agent, random_goals_env, RANDOM_GOAL_EPISODES)(params, fixed_keys)
        evaluation["random_goals"] = {
            **_section(goals, num_seeds, None, RANDOM_GOAL_EPISODES, seconds),
            **_collision_section(random_goals_env, goals),
        }
    if random_pairs_env is not None:
        pairs = _evaluator(agent, random_pairs_env, RANDOM_PAIR_EPISODES)(params, fixed_keys)
        if pairs.shortest is None:  # an MJX scene: the planner's lengths, on the host
            pairs = scene_shortest(random_pairs_env, pairs)
        evaluation["random_pairs"] = _section(pairs, num_seeds, None, RANDOM_PAIR_EPISODES, seconds)
    if robustness:
        rows = {}
        for std in NOISE_STDS:
            noisy = run_main(params, fixed_keys, std)
            rows[f"noise_{std:g}"] = _section(noisy, num_seeds, shortest, num_episodes, seconds)
        if jitter_reset is not None:
            jittered = run_main(params, fixed_keys, alt_reset=True)
            rows["start_jitter"] = _section(jittered, num_seeds, shortest, num_episodes, seconds)
        evaluation["robustness"] = {
            "noise_stds_m": list(NOISE_STDS),
            "jitter": {"radius_m": JITTER[0], "max_angle_rad": JITTER[1]},
            **rows,
        }
    if sections:
        evaluation.update(evaluate_sections(agent, params, sections, num_seeds, out))
    (out / "eval.json").write_text(json.dumps(_nan_to_none(evaluation), indent=2))
    movers = {} if results.movers is None else {"movers": np.asarray(results.movers)}
    np.savez_compressed(
        out / "eval_paths.npz", poses=np.asarray(results.poses), outcome=results.outcome, **movers
    )
    return evaluation


def evaluate_sections(
    agent, params, sections: dict[str, tuple[Any, int]], num_seeds: int, out: Path | None = None
):
    """`{name: section}` for each `name: (env, episodes)` of `sections`, plus `sections`
    (their names in order): `episodes` per seed on `env` from the fixed `EVAL_KEY`,
    each with `per_seed`, `aggregate`, `pooled` (`_section`), SPL where the episodes
    carry their shortest path or the env has one (a single grid map: its A* length),
    `collision_classes` with movers, and, on a layout pool (a generated scene's or a
    grid's), `pool` (which pool) and `layouts` (each episode's layout index; the fixed
    key gives every seed the same episodes). With `out`, a `held_out` section on a pool
    also draws `out / HELD_OUT_FIGURE` (`write_held_out_paths`, from the section's own
    recorded poses) and names its episodes and layouts in the section's `figure`."""
    fixed_keys = np.stack([np.asarray(jax.random.PRNGKey(EVAL_KEY))] * num_seeds)
    sections_out: dict[str, Any] = {"sections": list(sections)}
    for name, (env, episodes) in sections.items():
        results = _evaluator(agent, env, episodes)(params, fixed_keys)
        shortest = single_shortest(env)
        section = {
            **_section(results, num_seeds, shortest, episodes, _action_duration(env)),
            **_collision_section(env, results),
        }
        if shortest is not None:
            section["shortest_length_m"] = shortest
        if results.layout is not None:
            section["pool"] = _pool(env)
            section["layouts"] = np.asarray(results.layout)[0].tolist()
            if name == "held_out" and out is not None:
                path = Path(out) / HELD_OUT_FIGURE
                episodes = write_held_out_paths(path, env, results).episodes
                section["figure"] = {
                    "file": HELD_OUT_FIGURE,
                    "seed_index": 0,
                    "episodes": episodes,
                    "layouts": [section["layouts"][k] for k in episodes],
                }
        sections_out[name] = section
    return sections_out


HELD_OUT_FIGURE = "held_out_paths.png"
HELD_OUT_PANELS = 6  # 2 x 3


def held_out_episodes(layouts, count: int = HELD_OUT_PANELS) -> list[int]:
    """The first `count` episodes (their indices) whose layouts all differ: one per
    layout, in episode order; fewer when the episodes use fewer layouts."""
    chosen, seen = [], set()
    for k, layout in enumerate(np.asarray(layouts).tolist()):
        if layout not in seen and len(chosen) < count:
            seen.add(layout)
            chosen.append(k)
    return chosen


class HeldOutFigure(NamedTuple):
    """What `write_held_out_paths` drew: the matplotlib Figure (one axes per panel) and
    the episodes of its panels (indices into the section's episodes)."""

    figure: Any
    episodes: list[int]


def write_held_out_paths(path: Path, env, results) -> HeldOutFigure:
    """held_out_paths.png: the first seed's greedy episodes of a layout pool's
    evaluation `results` (a batched `EvalResult`, [S, ...] leaves, with `layout`), the
    first `HELD_OUT_PANELS` that use distinct layouts (`held_out_episodes`), one panel
    each in a 2 x 3 grid (unused panels removed): the episode's layout
    (`env.scene_drawing(layout)`: boxes and walls, or occupied cells), its start
    (square), its goal (star, with the goal radius), the driven path, the movers'
    tracks where the env has movers; the title names the episode, the layout, the
    outcome and the episode's SPL (n/a without a shortest path)."""
    from envs import render

    first = jax.tree_util.tree_map(lambda x: np.asarray(x)[0], results)  # the first seed
    episodes = held_out_episodes(first.layout)
    spl = np.full(first.outcome.shape, np.nan)
    if first.shortest is not None:
        spl = episode_spl(first.outcome, first.shortest, first.path.path_length)
    fig = render._figure((13.0, 8.6))
    axes = fig.subplots(2, HELD_OUT_PANELS // 2).ravel()
    for ax, k in zip(axes, episodes, strict=False):
        layout = int(first.layout[k])
        track = first.poses[:, k, :2]
        track = track[np.all(np.isfinite(track), axis=1)]
        scene = {
            **env.scene_drawing(layout),
            "start": tuple(float(v) for v in track[0]),
            "targets": {"G": tuple(float(v) for v in first.target[k][:2])},
        }
        if first.movers is not None:
            scene["movers"] = first.movers[:, k]
        score = "n/a" if not np.isfinite(spl[k]) else f"{spl[k]:.2f}"
        outcome = outcome_name(int(first.outcome[k]))
        outcome = {"timeout": "time-out"}.get(outcome, outcome)
        render.draw_topdown(
            ax,
            **scene,
            trajectories={"greedy path": track},
            colours={"greedy path": "tab:blue"},
            legend=False,
            title=f"episode {k}, layout {layout}: {outcome}, SPL {score}",
        )
        ax.title.set_fontsize(9)
    for ax in axes[len(episodes) :]:
        fig.delaxes(ax)
    fig.suptitle(
        "Greedy policy (first seed) on held-out layouts: the first episodes with distinct "
        "layouts (S start, G goal)"
    )
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    return HeldOutFigure(fig, episodes)


def stop_section(result, run_config) -> dict[str, Any]:
    """eval.json's `stopped_by` ("budget", "greedy_stop", "threshold"), `stopped_at`
    (chunk, env steps, wall-clock) and the greedy-evaluation settings it ran with."""
    stopped = getattr(result, "stopped", None) or {}
    rule = getattr(run_config, "greedy_stop", None)
    section = {
        "stopped_by": stopped.get("by", "budget"),
        "stopped_at": {k: stopped[k] for k in ("chunk", "env_steps", "wall_s") if k in stopped},
        "eval_every": getattr(run_config, "eval_every", 0),
    }
    if section["eval_every"]:
        section["eval_batch"] = run_config.eval_batch
        section["greedy_stop"] = None if rule is None else dataclasses.asdict(rule)
    return section


def write_figures(out: Path, env, result, evaluation, label: str) -> None:
    """reward_curve.png (training) and paths.png (first evaluation episode per seed).

    reward_curve.png: the chunk mean return (left) beside the moving success rate
    (right; the dashed line is the convergence threshold, named in the legend), one
    line per seed. A run with greedy evaluations during training (`greedy.csv` in
    `out`) also shows their success in the right panel (dotted, a dot per evaluation,
    the seed's colour): the greedy policy the stop rule judged, which the exploring
    training success understates. Read the panels together: a return that falls while
    success rises is a policy that stops collecting per-step reward by circling and
    starts finishing episodes. paths.png: seed k in the same colour as its curves, the
    outcome of the episode in its label; an env with moving obstacles also shows their
    tracks in the first seed's episode (thin grey lines from an open circle).
    """
    from envs import render
    from nddqn_jax.presets import label as display_label

    name = display_label(label)
    history = result.history
    seeds = sorted({row["seed"] for row in history})
    styles = render.trajectory_styles([f"seed {seed}" for seed in seeds])
    fig = render._figure((10.0, 3.6))
    ax_ret, ax_succ = fig.subplots(1, 2)
    for seed in seeds:
        rows = [r for r in history if r["seed"] == seed]
        steps = [r["env_steps"] for r in rows]
        colour = styles[f"seed {seed}"]["color"]
        ax_ret.plot(steps, [r["mean_return"] for r in rows], lw=1, color=colour)
        ax_succ.plot(
            steps, [r["moving_success"] for r in rows], lw=1, color=colour, label=f"seed {seed}"
        )
    greedy = _greedy_success(out)
    for k, seed in enumerate(sorted(greedy)):
        steps, success = greedy[seed]
        colour = styles.get(f"seed {seed}", {}).get("color", "0.3")
        label = "greedy evaluations (greedy.csv)" if k == 0 else None
        ax_succ.plot(steps, success, ":", marker="o", ms=3, lw=1, color=colour, label=label)
    threshold = evaluation["threshold"]
    ax_succ.axhline(threshold, color="0.5", ls="--", lw=1, label=f"success threshold {threshold:g}")
    ax_ret.set(xlabel="env steps", ylabel="mean episode return", title=f"{name}: return")
    ax_succ.set(
        xlabel="env steps",
        ylabel="success rate",
        ylim=(-0.02, 1.02),
        title=f"{name}: success (training: last 100 episodes"
        + ("; greedy evaluations dotted)" if greedy else ")"),
    )
    handles, labels = ax_succ.get_legend_handles_labels()
    if len(seeds) > 10:  # ten seeds' entries are unreadable anyway: greedy and threshold only
        handles, labels = handles[-1 - bool(greedy) :], labels[-1 - bool(greedy) :]
    fig.tight_layout()
    # One legend for both panels, right of them (bbox_inches="tight" keeps it).
    fig.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.0, 0.95), fontsize=8)
    fig.savefig(out / "reward_curve.png", dpi=110, bbox_inches="tight")

    with np.load(out / "eval_paths.npz") as data:
        poses, outcome = data["poses"], data["outcome"]  # [S, T+1, N, 3], [S, N]
        # [S, T+1, N, M, 2]: the movers of the first seed's first episode (drawn).
        movers = data["movers"][0, :, 0] if "movers" in data else None
    trajectories, colours = {}, {}
    for k, seed in enumerate(seeds[:5]):
        track = poses[k, :, 0, :2]
        key = f"seed {seed} ({outcome_name(int(outcome[k, 0]))})"
        trajectories[key] = track[np.all(np.isfinite(track), axis=1)]
        colours[key] = styles[f"seed {seed}"]["color"]
    scene = env.scene_drawing() if hasattr(env, "scene_drawing") else {}
    render.render_topdown(
        out / "paths.png",
        trajectories=trajectories,
        colours=colours,
        title=f"{name}: first greedy evaluation episode per seed"
        + ("; moving obstacles of the first" if movers is not None and len(seeds) > 1 else ""),
        movers=movers,
        **scene,
    )


def _greedy_success(out: Path) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """seed -> (env steps, success rate) of the run's greedy evaluations during training
    (`out/greedy.csv`, in chunk order); empty when it has none."""
    from experiments.outputs import read_csv

    path = out / "greedy.csv"
    if not path.is_file() or path.stat().st_size == 0:
        return {}
    rows = read_csv(path)
    if not len(rows.get("seed", ())):
        return {}
    curves = {}
    for seed in sorted({int(s) for s in rows["seed"]}):
        mine = rows["seed"] == seed
        order = np.argsort(rows["chunk"][mine], kind="stable")
        curves[seed] = (
            rows["env_steps"][mine][order].astype(float),
            rows["success_rate"][mine][order].astype(float),
        )
    return curves


def _collision_section(env, results) -> dict[str, Any]:
    classes = classify_collisions(env, results)
    return {} if classes is None else {"collision_classes": classes}


def _wilson_text(low_high) -> str:
    low, high = low_high
    return f"[{low:.3f}, {high:.3f}]"


def _section_row(name: str, section: dict[str, Any], timeouts: bool = False) -> str:
    agg, pool = section["aggregate"], section["pooled"]
    success = f"{pool['successes'] / max(pool['episodes'], 1):.3f}"
    legs = "n/a"
    if "legs_attempted" in pool:
        legs = f"{pool['legs_reached'] / max(pool['legs_attempted'], 1):.3f} "
        legs += _wilson_text(pool["per_leg_wilson95"])
    collision = agg.get("collision_rate", {}).get("mean", math.nan)
    spl = agg.get("spl", {}).get("mean")
    spl = "n/a" if spl is None or not math.isfinite(spl) else f"{spl:.3f}"
    timeout = f" {agg.get('timeout_rate', {}).get('mean', math.nan):.3f} |" if timeouts else ""
    return (
        f"| {name} | {pool['episodes']} | {success} {_wilson_text(pool['success_wilson95'])} "
        f"| {legs} | {collision:.3f} |{timeout} {spl} |"
    )


def sections_table(evaluation: dict[str, Any]) -> list[str]:
    """summary.md's table of the named sections (`evaluate_sections`), if any."""
    names = evaluation.get("sections") or []
    if not names:
        return []
    return [
        "",
        "Zero-shot evaluations (every episode of every seed; 95 % Wilson score intervals):",
        "",
        "| section | episodes | success | per-leg success | collision rate | time-out rate | SPL |",
        "|---|---|---|---|---|---|---|",
        *(_section_row(name, evaluation[name], timeouts=True) for name in names),
    ]


def _sections_markdown(evaluation: dict[str, Any]) -> list[str]:
    """The tables of summary.md beyond the main metrics: pooled success, random goals,
    robustness (rates over every episode of every seed, 95 % Wilson intervals)."""
    lines = [
        "",
        "Over every episode of every seed (95 % Wilson score intervals over episodes):",
        "",
        "| evaluation | episodes | success | per-leg success | collision rate | SPL |",
        "|---|---|---|---|---|---|",
        _section_row("main task", {**evaluation, "pooled": evaluation["pooled"]}),
    ]
    if "random_goals" in evaluation:
        lines.append(_section_row("random start, 7 random goals", evaluation["random_goals"]))
    if "random_pairs" in evaluation:
        lines.append(_section_row("random start/goal pairs", evaluation["random_pairs"]))
    robustness = evaluation.get("robustness", {})
    for std in robustness.get("noise_stds_m", []):
        lines.append(_section_row(f"range noise σ = {std:g} m", robustness[f"noise_{std:g}"]))
    if "start_jitter" in robustness:
        jitter = robustness["jitter"]
        name = f"start jitter ≤ {jitter['radius_m']:g} m, ≤ {jitter['max_angle_rad']:g} rad"
        lines.append(_section_row(name, robustness["start_jitter"]))
    for name, section in (
        ("main task", evaluation),
        ("random goals", evaluation.get("random_goals")),
    ):
        classes = (section or {}).get("collision_classes")
        if classes and classes["collisions"]:
            shares = ", ".join(
                f"{key.replace('_', ' ')} {classes['shares'][key]:.0%}" for key in COLLISION_CLASSES
            )
            lines.append("")
            lines.append(f"Collisions of the {name} ({classes['collisions']}): {shares}.")
    return lines


def write_summary(out: Path, algo: str, env_name: str, result, evaluation, run_config) -> str:
    """summary.md of a run (mean ± sample std over seeds); returns its text."""
    agg = evaluation["aggregate"]

    def cell(key: str, digits: int = 3) -> str:
        if key not in agg or not math.isfinite(agg[key]["mean"]):
            return "n/a"
        m, s = agg[key]["mean"], agg[key]["std"]
        return f"{m:.{digits}g} ± {s:.{digits}g}" if agg[key]["n"] > 1 else f"{m:.{digits}g}"

    lines = [
        f"# {label(algo)} on {env_name}",
        "",
        f"Seeds {evaluation['seeds']}; {evaluation['train_env_steps']} env steps per seed in "
        f"{result.wall_s:.1f} s wall-clock; greedy evaluation over "
        f"{evaluation['episodes_per_seed']} episodes per seed (mean ± std over seeds).",
        "",
        "| metric | value |",
        "|---|---|",
    ]
    for key in METRICS:
        if key in agg:
            lines.append(f"| {key} | {cell(key)} |")
    lines.append("")
    stopped_at = evaluation.get("stopped_at") or {}
    if "chunk" in stopped_at:
        lines.append(
            f"Training stopped by {evaluation['stopped_by'].replace('_', ' ')} after chunk "
            f"{stopped_at['chunk']} ({stopped_at['env_steps']} env steps, "
            f"{stopped_at['wall_s']:.1f} s)."
        )
        lines.append("")
    lines.append(f"Convergence: {evaluation['convergence_definition']}.")
    for seed, conv in zip(evaluation["seeds"], evaluation["converged_at"], strict=True):
        if conv is None:
            lines.append(f"- seed {seed}: not reached")
        else:
            lines.append(
                f"- seed {seed}: {conv['env_steps']} env steps, {conv['total_episodes']} "
                f"episodes, {conv['wall_s']:.1f} s"
            )
    lines += _sections_markdown(evaluation)
    lines += sections_table(evaluation)
    text = "\n".join(lines) + "\n"
    (out / "summary.md").write_text(text)
    return text


def write_comparison(run_dir: Path, algos: list[str], env_name: str) -> str:
    """comparison.md from `run_dir/<algo>/eval.json` of each algorithm; returns it.

    Every metric is mean ± 95 % CI over seeds of the per-seed greedy evaluation; the
    env steps per seed and the wall-clock of each algorithm's training are listed so
    that the rows can be read at equal env steps.
    """
    run_dir = Path(run_dir)
    evaluations = {}
    for algo in algos:
        path = run_dir / algo / "eval.json"
        if not path.is_file():
            raise FileNotFoundError(f"{path} is missing: did the {algo} run finish?")
        evaluations[algo] = json.loads(path.read_text())

    def value(metrics: dict[str, Any], key: str) -> float:
        v = metrics.get(key)
        return math.nan if v is None else float(v)

    present = [
        key for key in METRICS if any(key in m for e in evaluations.values() for m in e["per_seed"])
    ]
    steps = sorted({e["train_env_steps"] for e in evaluations.values()})
    lines = [
        f"# NDDQN vs baselines on {env_name}",
        "",
        "Greedy evaluation of every seed after training; mean ± 95 % confidence interval "
        "over seeds (Student t, n - 1 degrees of freedom; path metrics over successful "
        "episodes only, `[k of n finite]` when some seeds had none). "
        + (
            f"Every algorithm trained for the same {steps[0]} env steps per seed."
            if len(steps) == 1
            else f"The env-step budgets per seed differ ({steps}; PPO rounds up to whole "
            f"rollouts), by {100 * (steps[-1] / steps[0] - 1):.1f} % at most."
        ),
        "",
        "| metric | " + " | ".join(label(a) for a in algos) + " |",
        "|---|" + "---|" * len(algos),
    ]
    for key in present:
        cells = [
            stats.format_values([value(m, key) for m in evaluations[a]["per_seed"]]) for a in algos
        ]
        lines.append(f"| {key} | " + " | ".join(cells) + " |")
    conv_cells = []
    for a in algos:
        conv = evaluations[a].get("converged_at") or []
        conv_cells.append(
            stats.summarize_steps(None if c is None else c["env_steps"] for c in conv).text()
        )
    lines.append("| convergence (env steps) | " + " | ".join(conv_cells) + " |")
    lines.append("| seeds | " + " | ".join(str(len(evaluations[a]["seeds"])) for a in algos) + " |")
    lines.append(
        "| env steps per seed | "
        + " | ".join(str(evaluations[a]["train_env_steps"]) for a in algos)
        + " |"
    )
    lines.append(
        "| training wall-clock (s, all seeds) | "
        + " | ".join(f"{evaluations[a]['train_wall_s']:.1f}" for a in algos)
        + " |"
    )
    definition = next(iter(evaluations.values())).get("convergence_definition", "")
    lines += [
        "",
        f"Convergence: {definition}; mean ± CI over the seeds that converged, the others "
        "counted as not reached.",
        "Wall-clock is the training time of all seeds of one algorithm trained together "
        "(compilation included), on this machine.",
    ]
    text = "\n".join(lines) + "\n"
    (run_dir / "comparison.md").write_text(text)
    return text
