"""The cost of a hyper-parameter sweep in one compiled call against its seeds alone.

Trains, in this one process and in turn, the experiment's NDDQN on `--env` for
`--total-steps` env steps per row:

- **seeds alone**: `--seeds` seeds in one `nddqn_jax.train.run`, as `python -m
  experiments.<env> --seeds S` trains them;
- **sweep**: every combination of `--sweep FIELD=V1,V2,...` (default three learning
  rates) × the same seeds, the rows of one compiled call (`nddqn_jax.sweep.make_sweep`),
  as `--sweep` trains them.

The pair runs `--repeats` times, alternating, so that a machine that slows down during
the command slows both sides. Each side reports the whole `train.run` (its first chunk
compiles, or loads from the persistent cache) and the chunks after the first; the ratio
sweep / seeds alone is what the sweep costs over its seeds alone. Training a sweep's C
combinations as C separate runs would cost C× (less only the compilations they share).
Early stopping is off on both sides, as in `--sweep`, so they train the same budget.

Run: `python -m experiments.bench sweep [--env grid10] [--total-steps 20000] [--seeds 4]
[--sweep learning_rate=1e-4,5e-4,1e-3]`.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time

from experiments.bench.timing import print_table


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--env", default="grid10", help="env of an experiment (grid*, e1, e2)")
    parser.add_argument("--total-steps", type=int, default=20_000, help="env steps per row")
    parser.add_argument("--seeds", type=int, default=4, help="seeds per combination")
    parser.add_argument(
        "--sweep",
        action="append",
        default=None,
        metavar="FIELD=V1,V2,...",
        help="a swept field (repeatable; default learning_rate=1e-4,5e-4,1e-3)",
    )
    parser.add_argument("--repeats", type=int, default=1, help="alternating pairs of runs")


def _train(agent, run_config, init_inputs=None) -> dict:
    from nddqn_jax import train

    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as out:
        start = time.perf_counter()
        result = train.run(agent, run_config, out, progress=False, init_inputs=init_inputs)
        wall = time.perf_counter() - start
    first = result.history[0]["wall_s"]
    return {
        "wall_s": wall,
        "after_first_chunk_s": result.wall_s - first,
        "chunks": result.chunks,
        "rows": run_config.num_seeds,
    }


def run(args) -> dict:
    import dataclasses

    import envs
    from experiments.common import agent_config
    from experiments.defaults import experiment_defaults
    from nddqn_jax import sweep, train
    from nddqn_jax.agents import dqn

    for name, value in (("--total-steps", args.total_steps), ("--seeds", args.seeds),
                        ("--repeats", args.repeats)):  # fmt: skip
        if value < 1:
            raise SystemExit(f"error: {name} must be >= 1, got {value}")
    try:
        grid = sweep.parse(args.sweep or ["learning_rate=1e-4,5e-4,1e-3"])
        defaults = experiment_defaults(args.env)
        env = envs.make(args.env, **dict(defaults.train_env_overrides))
        combos = sweep.combinations(grid)
        config = agent_config(defaults, "nddqn", args.total_steps, defaults.num_envs)
        swept, inputs = sweep.make_sweep(config, env, combos, args.seeds, 0)  # checks γ
    except ValueError as err:
        raise SystemExit(f"error: {err}") from None
    alone = dqn.make_train(config, env)
    base_run = train.RunConfig(
        total_env_steps=args.total_steps,
        num_seeds=args.seeds,
        stop_at_threshold=False,
        checkpoint_every=10**6,
    )
    sweep_run = dataclasses.replace(base_run, num_seeds=len(combos) * args.seeds)
    runs: dict[str, list[dict]] = {"seeds alone": [], "sweep": []}
    for _ in range(args.repeats):
        runs["seeds alone"].append(_train(alone, base_run))
        runs["sweep"].append(_train(swept, sweep_run, inputs))
    keys = ("wall_s", "after_first_chunk_s")
    summary = {
        side: {key: statistics.median(r[key] for r in rs) for key in keys}
        for side, rs in runs.items()
    }
    ratio = {key: summary["sweep"][key] / summary["seeds alone"][key] for key in keys}
    names = [sweep.combination_name(c) for c in combos]
    print(
        f"{args.env}, NDDQN, {args.total_steps} env steps per row, {args.seeds} seeds; "
        f"sweep: {len(combos)} combinations ({'; '.join(names)}); median of {args.repeats}"
    )
    print_table(
        ["side", "rows", "chunks", "train.run s", "after first chunk s", "/ seeds alone"],
        [
            [side, rs[0]["rows"], rs[0]["chunks"], summary[side]["wall_s"],
             summary[side]["after_first_chunk_s"],
             f"{ratio['wall_s']:.3g} ({ratio['after_first_chunk_s']:.3g} after the first chunk)"
             if side == "sweep" else "1"]
            for side, rs in runs.items()
        ],
    )  # fmt: skip
    return {
        "env": args.env,
        "total_steps": args.total_steps,
        "seeds": args.seeds,
        "combinations": names,
        "runs": runs,
        "median": summary,
        "sweep_over_seeds_alone": ratio,
    }
