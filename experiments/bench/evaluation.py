"""Greedy evaluation: a run's final evaluations, stopping at the last episode's end or not.

    python -m experiments.bench eval --run runs/e1/<time>

`nddqn_jax.evaluate.make_evaluate` runs every episode of a batch until the last one has
finished (`stop_early=True`, the default) instead of stepping all `episode_limit + 1`
steps (801 on E1) every time (`stop_early=False`, what it did before). This benchmark
takes a finished run of an MJX scene experiment (E1 by default: its newest run under
`runs/e1`), loads its policy (every seed of its newest checkpoint) and times, in
interleaved rounds, both loops on the evaluations `experiments.report.evaluate_and_write`
runs after training: the tour (`eval_episodes` of them), the tour under range noise
sigma = 0.05 m, the tour from jittered starts, random 7-goal episodes and random
start/goal pairs (200 each). A row: the seconds of each loop (median over `--repeats`
rounds, after one untimed call each that compiles), their ratio, the steps the longest
episode took against the limit, and whether both gave the same outcomes and lengths.
Then the host's part of the random pairs' SPL: the geodesic distance field to each
pair's target, built one graph per target (`planning.scene_distance_field` in a loop,
what the evaluation did before) against one graph for all of them
(`planning.scene_distance_fields`, what it does now), with whether both give the same
fields to the bit.
"""

from __future__ import annotations

import argparse
from typing import Any

from experiments.bench.timing import print_table, summarize


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--run",
        default="runs/e1",
        help="a finished run of e1, e2 or generalise (or a folder of runs: its newest)",
    )
    p.add_argument("--repeats", type=int, default=3, help="timed rounds per loop and section")
    p.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="episodes of every section (default: what the final evaluation runs)",
    )


def _sections(config: dict[str, Any], make) -> list[tuple[str, Any, int, Any, float]]:
    """(name, env, episodes, reset_fn, noise std) of each final evaluation of the run."""
    from experiments import report

    tour = make("tour")
    episodes = int(config.get("eval_episodes", 100))
    return [
        ("tour", tour, episodes, None, 0.0),
        ("tour, range noise 0.05 m", tour, episodes, None, 0.05),
        ("tour, start jitter", tour, episodes, report.jittered_reset(tour, *report.JITTER), 0.0),
        ("random 7-goal episodes", make("random-goals"), report.RANDOM_GOAL_EPISODES, None, 0.0),
        (
            "random start/goal pairs",
            make("random-goals", num_goals=1),
            report.RANDOM_PAIR_EPISODES,
            None,
            0.0,
        ),
    ]


def run(args) -> dict:
    import time

    import jax
    import numpy as np

    import envs
    from experiments import report
    from experiments.export import load_agent, read_run, run_agent_config, run_seeds
    from nddqn_jax.evaluate import make_evaluate

    if args.repeats < 1:
        raise SystemExit(f"error: --repeats must be >= 1, got {args.repeats}")
    if args.episodes is not None and args.episodes < 1:
        raise SystemExit(f"error: --episodes must be >= 1, got {args.episodes}")
    run_dir, config = read_run(args.run)
    if config.get("experiment") not in ("e1", "e2", "generalise"):
        raise SystemExit(
            f"error: {run_dir} is a run of {config.get('experiment')!r}; this benchmark "
            "times the final evaluations of e1, e2 or generalise"
        )
    _, agent_config = run_agent_config(config)
    name = config.get("eval_env") or config["env"]
    base = {
        **config.get("env_overrides", {}),
        "reward": config.get("reward", "shaped"),
        "shaping_gamma": agent_config.gamma,
    }

    def make(task, **more):
        return envs.make(name, **{**base, "task": task, **more})

    sections = _sections(config, make)
    agent, params, path, _ = load_agent(run_dir, config, sections[0][1])
    seeds = run_seeds(config)
    keys = np.stack([np.asarray(jax.random.PRNGKey(report.EVAL_KEY))] * len(seeds))
    print(f"run {run_dir}, checkpoint {path.name}, seeds {seeds}")
    rows, table = [], []
    for title, env, episodes, reset_fn, noise in sections:
        episodes = args.episodes or episodes
        limit = report.episode_limit(env) + 1
        loops = {}
        for stop_early in (True, False):
            evaluate = make_evaluate(
                env, agent.greedy_action, episodes, limit, reset_fn=reset_fn, stop_early=stop_early
            )
            batched = jax.jit(jax.vmap(evaluate, in_axes=(0, 0, None)))
            std = np.float32(noise)
            call = lambda b=batched, s=std: jax.device_get(b(params, keys, s))  # noqa: E731
            loops[stop_early] = (call, call())  # the untimed call compiles
        (_, early), (_, full) = loops[True], loops[False]
        if title == sections[-1][0]:  # the random pairs: their targets, for the fields
            pairs_targets = early.target
        same = np.array_equal(early.outcome, full.outcome)
        same = bool(same and np.array_equal(early.length, full.length))
        samples = {True: [], False: []}
        for _ in range(args.repeats):
            for stop_early in (True, False):
                start = time.perf_counter()
                loops[stop_early][0]()
                samples[stop_early].append(time.perf_counter() - start)
        stats = {k: summarize(v) for k, v in samples.items()}
        ratio = stats[False]["median_s"] / stats[True]["median_s"]
        longest = int(np.max(early.length))
        rows.append(
            {
                "section": title,
                "episodes": episodes * len(seeds),
                "stop_early": stats[True],
                "every_step": stats[False],
                "ratio": ratio,
                "longest_episode": longest,
                "step_limit": limit,
                "identical": same,
            }
        )
        table.append(
            [
                title,
                episodes * len(seeds),
                stats[False]["median_s"],
                stats[True]["median_s"],
                ratio,
                f"{longest} / {limit}",
                same,
            ]  # fmt: skip
        )
    total = {k: sum(r[k]["median_s"] for r in rows) for k in ("stop_early", "every_step")}
    ratio = total["every_step"] / total["stop_early"]
    same = all(r["identical"] for r in rows)
    table.append(["all of them", "", total["every_step"], total["stop_early"], ratio, "", same])
    print_table(
        [
            "evaluation",
            "episodes",
            "every step s",
            "stop early s",
            "ratio",
            "longest / limit",
            "same results",
        ],  # fmt: skip
        table,
    )
    fields = _fields_row(sections[-1][1], pairs_targets, args.repeats)
    print_table(
        ["random pairs' distance fields", "targets", "a graph each s", "one graph s", "ratio",
         "same fields"],
        [["host work of the SPL", fields["targets"], fields["a_graph_each"]["median_s"],
          fields["one_graph"]["median_s"], fields["ratio"], fields["identical"]]],
    )  # fmt: skip
    return {"run": str(run_dir), "checkpoint": path.name, "seeds": seeds, "rows": rows,
            "total_s": total, "ratio": ratio, "fields": fields}  # fmt: skip


def _fields_row(env, targets, repeats: int) -> dict[str, Any]:
    """The distance fields to the distinct `targets [..., 2]` of the random pairs: one
    graph per target against one for all, timed in interleaved rounds."""
    import time

    import numpy as np

    from envs import planning

    layout, radius = env.config.layout, env.config.robot.radius
    unique = np.unique(np.asarray(targets).reshape(-1, 2), axis=0)
    ways = {
        "a_graph_each": lambda: np.stack(
            [planning.scene_distance_field(layout, t, radius=radius) for t in unique]
        ),
        "one_graph": lambda: planning.scene_distance_fields(layout, unique, radius=radius),
    }
    results = {name: way() for name, way in ways.items()}
    samples = {name: [] for name in ways}
    for _ in range(repeats):
        for name, way in ways.items():
            start = time.perf_counter()
            way()
            samples[name].append(time.perf_counter() - start)
    stats = {name: summarize(v) for name, v in samples.items()}
    return {
        "targets": len(unique),
        **stats,
        "ratio": stats["a_graph_each"]["median_s"] / stats["one_graph"]["median_s"],
        "identical": bool(np.array_equal(results["a_graph_each"], results["one_graph"])),
    }
