"""The greedy evaluations after training: the main task, random goals and pairs,
robustness (range noise, start jitter), named sections; eval.json and eval_paths.npz."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from envs.jitter import jittered_reset
from experiments.eval_figures import HELD_OUT_FIGURE, write_held_out_paths
from experiments.eval_metrics import (
    _nan_to_none,
    aggregate,
    classify_collisions,
    episode_metrics,
    pooled,
)
from nddqn_jax.evaluate import make_evaluate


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


def single_drivable(env) -> float | None:
    """The robot's own shortest drivable length (metres) of an env with one start and
    target where it is defined (a single grid map's main task: `GridEnv.drivable_length`),
    the second reference of its SPL; else None."""
    drivable = getattr(env, "drivable_length", None)
    return float(drivable) if drivable else None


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
    results,
    num_seeds: int,
    shortest: float | None,
    action_duration: float = 1.0,
    drivable: float | None = None,
) -> list[dict]:
    return [
        episode_metrics(
            jax.tree_util.tree_map(lambda x, k=k: x[k], results),
            shortest,
            action_duration,
            drivable,
        )
        for k in range(num_seeds)
    ]


def _section(
    results,
    num_seeds: int,
    shortest: float | None,
    episodes: int,
    action_duration: float = 1.0,
    drivable: float | None = None,
) -> dict:
    per_seed = _per_seed_metrics(results, num_seeds, shortest, action_duration, drivable)
    return {
        "episodes_per_seed": episodes,
        "per_seed": per_seed,
        "aggregate": aggregate(per_seed),
        "pooled": pooled(results),
    }


def _collision_section(env, results) -> dict[str, Any]:
    classes = classify_collisions(env, results)
    return {} if classes is None else {"collision_classes": classes}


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
    shortest, drivable = single_shortest(env), single_drivable(env)
    # The jittered start shares the main task's compilation (a traced choice of reset).
    jitter_reset = jittered_reset(env, *JITTER) if robustness else None
    run_main = _evaluator(agent, env, num_episodes, alt_reset_fn=jitter_reset)
    results = run_main(params, _seed_keys(10_000 + run_config.seed, num_seeds))
    seconds = _action_duration(env)
    per_seed = _per_seed_metrics(results, num_seeds, shortest, seconds, drivable)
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
        "drivable_length_m": drivable,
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
            rows[f"noise_{std:g}"] = _section(
                noisy, num_seeds, shortest, num_episodes, seconds, drivable
            )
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
        shortest, drivable = single_shortest(env), single_drivable(env)
        section = {
            **_section(results, num_seeds, shortest, episodes, _action_duration(env), drivable),
            **_collision_section(env, results),
        }
        if shortest is not None:
            section["shortest_length_m"] = shortest
        if drivable is not None:
            section["drivable_length_m"] = drivable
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
