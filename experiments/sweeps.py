"""`--sweep FIELD=V1,V2 ...`: every combination × every seed in one compiled training call.

`run(session, defaults, options)` trains the grid of values (`nddqn_jax.sweep`) as one
`nddqn_jax.train.run` whose row axis is combinations × seeds (one compiled call, sharded over
the devices as seeds are), then writes each combination's outputs as a run of it
alone would have them:

    <out>/sweep.json           the options and the combinations (what --resume reads)
    <out>/train/               the joint run: config.json, metrics.csv / episodes.csv
                               (rows c * S + k, seed column = base seed + that row),
                               checkpoints/ (exact resume of the whole sweep)
    <out>/<combination>/       e.g. learning_rate=0.001,gamma=0.99: config.json (with
                               the combination's agent config and "sweep"), metrics.csv,
                               episodes.csv, greedy.csv with --eval-every, eval.json,
                               eval_paths.npz, the figures and summary.md
    <out>/sweep.md, sweep.csv  one row per combination (`write_table`)

Early stopping on the training threshold is off, as for `--algo all`, so that every
combination trains the same budget and equals its own single run; `--stop-when`
(which would stop all combinations at once), `--tensorboard`, `--algo all` and PPO are
refused (`experiments.config.sweep_grid`, checked with the other options). A γ sweep
is refused under the shaped reward (`nddqn_jax.sweep.check_gamma`). This module
depends on the pipeline and the config; `experiments.common` dispatches `--sweep` here.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from pathlib import Path
from typing import Any

from experiments import cli, pipeline, stats
from experiments.config import ExperimentConfig, sweep_grid
from experiments.defaults import ExperimentDefaults

TABLE_FIELDS = (
    "combination",
    "seeds",
    "train_success_mean",
    "train_success_low",
    "train_success_high",
    "eval_success_mean",
    "eval_success_low",
    "eval_success_high",
    "converged_seeds",
    "converged_env_steps_mean",
    "converged_env_steps_half_width",
    "train_env_steps",
)


def run(session: cli.Session, defaults: ExperimentDefaults, options: ExperimentConfig) -> int:
    """Train and evaluate the sweep of `options` (see the module docstring)."""
    from nddqn_jax import checkpoint, sweep, train
    from nddqn_jax.agents import dqn
    from nddqn_jax.runtime import is_main_process

    grid = sweep_grid(options)
    equal_budget = dataclasses.replace(defaults, stop_at_threshold=False)
    spec = pipeline.run_spec(equal_budget, options)
    combos = sweep.combinations(grid)
    configs = sweep.configs(spec.agent, combos)
    names = [sweep.combination_name(c) for c in combos]
    num_seeds, seed = spec.run.num_seeds, spec.run.seed
    out = Path(options.out) if options.out else pipeline.default_out(defaults)
    main_process = is_main_process()
    if main_process:
        out.mkdir(parents=True, exist_ok=True)
        if not options.resume:
            recorded = {**options.run_options(), "sweep": list(options.sweep)}
            record = {"experiment": defaults.name, "grid": grid, "combinations": names}
            (out / "sweep.json").write_text(json.dumps({**record, "cli": recorded}, indent=2))
    session.out = out
    session.check("before training (nothing trained yet)")

    gamma = {"reward": spec.reward, "shaping_gamma": spec.agent.gamma}
    env = pipeline.make_env(
        session, spec.env, **gamma, **spec.env_overrides, **spec.train_env_overrides
    )
    eval_env = pipeline.make_env(
        session, spec.eval_env_name, **gamma, **spec.env_overrides, **spec.eval_env_overrides
    )
    agent, inputs = sweep.make_sweep(spec.agent, env, combos, num_seeds, seed)
    joint = dataclasses.replace(spec.run, num_seeds=len(combos) * num_seeds)
    train_dir = out / "train"
    from_checkpoint = options.resume and checkpoint.latest(train_dir / "checkpoints") is not None
    joint_spec = dataclasses.replace(spec, run=joint, cli=None)
    if main_process:
        train_dir.mkdir(parents=True, exist_ok=True)
        config = {**joint_spec.config_json(), "sweep": grid, "combinations": names}
        (train_dir / "config.json").write_text(json.dumps(config, indent=2))
        print(
            f"{spec.experiment}: sweeping {spec.algo} on {spec.label or spec.env} over "
            f"{len(combos)} combination(s) x {num_seeds} seed(s) in one call "
            f"({', '.join(f'{k}: {len(v)}' for k, v in grid.items())}; budget "
            f"{joint.total_env_steps} steps/seed); outputs in {out}",
            flush=True,
        )
    hooks = {}
    if joint.eval_every:  # as a single run's (no stop rule: a sweep refuses one)
        hooks["greedy_eval"] = pipeline.greedy_hook(session, joint_spec, agent, env, eval_env)
    try:
        result = train.run(
            agent,
            joint,
            train_dir,
            resume=from_checkpoint,
            progress=not options.no_progress,
            metadata={"algo": spec.algo, "sweep": grid},
            init_inputs=inputs,
            **hooks,
        )
    except train.TrainingInterrupted as err:
        where = f"sweep {err.where}"
        stopped = train.TrainingInterrupted(where, where)
        stopped.stopped = getattr(err, "stopped", None)
        raise stopped from None
    session.check("after training the sweep, before its evaluations (checkpoint kept)")
    if not main_process:
        return 0
    with open(train_dir / "episodes.csv", newline="") as f:
        episodes = list(csv.DictReader(f))
    for c, (combo, config, name) in enumerate(zip(combos, configs, names, strict=True)):
        part = _write_combination(out / name, out, spec, config, combo, result, episodes, c)
        # The combination's own (untraced) agent: the same network and greedy policy.
        sub_spec = dataclasses.replace(spec, agent=config)
        sub_agent = dqn.make_train(config, env)
        pipeline.evaluate_and_report(session, sub_spec, out / name, sub_agent, env, eval_env, part)
    print(write_table(out, combos, names, spec.label or spec.env))
    print(f"sweep: {out / 'sweep.md'}")
    return 0


def _write_combination(sub: Path, out: Path, spec, config, combo, result, episodes, c: int):
    """Combination `c`'s config.json and training logs in `sub`, as its own run would
    write them; returns its part of the joint `result` (`nddqn_jax.sweep.split`)."""
    from nddqn_jax import sweep, train
    from nddqn_jax.logs import CsvLog

    num_seeds, seed = spec.run.num_seeds, spec.run.seed
    sub.mkdir(parents=True, exist_ok=True)
    record = {**dataclasses.replace(spec, agent=config).config_json(), "sweep": combo,
              "sweep_dir": str(out)}  # fmt: skip
    (sub / "config.json").write_text(json.dumps(record, indent=2))
    part = sweep.split(result, c, num_seeds, seed, out_dir=sub)
    logs = [
        ("metrics.csv", train.METRIC_FIELDS, part.history),
        ("episodes.csv", train.EPISODE_FIELDS, sweep.split_rows(episodes, c, num_seeds, seed)),
    ]
    if part.greedy is not None:
        from nddqn_jax.greedy import GREEDY_FIELDS

        logs.append(("greedy.csv", GREEDY_FIELDS, part.greedy))
    for file_name, fields, rows in logs:
        log = CsvLog.open(sub / file_name, fields)
        log.write(rows)
        log.close()
    return part


def _cell(value: float) -> Any:
    return "" if value is None or (isinstance(value, float) and math.isnan(value)) else value


def table_rows(out: Path, combos, names) -> list[dict[str, Any]]:
    """One row per combination from its sub-directory's metrics.csv and eval.json.

    Training success: the moving success rate (last 100 training episodes) at the last
    chunk; evaluation success: the greedy evaluation's success rate; both mean and
    95 % interval over seeds (`stats.rate_mean_ci`: Student t, clipped to [0, 1]).
    Convergence: env steps at which the moving success rate reached the threshold and
    stayed there (eval.json's `converged_at`), over the seeds that converged.
    """
    rows = []
    for combo, name in zip(combos, names, strict=True):
        sub = out / name
        evaluation = json.loads((sub / "eval.json").read_text())
        with open(sub / "metrics.csv", newline="") as f:
            metrics = list(csv.DictReader(f))
        last = max(int(m["chunk"]) for m in metrics)
        train_rates = [float(m["moving_success"]) for m in metrics if int(m["chunk"]) == last]
        eval_rates = [m["success_rate"] for m in evaluation["per_seed"]]
        t_mean, t_low, t_high, _ = stats.rate_mean_ci(train_rates)
        e_mean, e_low, e_high, _ = stats.rate_mean_ci(eval_rates)
        conv = stats.summarize_steps(
            None if c is None else c["env_steps"] for c in evaluation.get("converged_at") or []
        )
        row = {
            "combination": name,
            **combo,
            "seeds": len(eval_rates),
            "train_success_mean": t_mean,
            "train_success_low": t_low,
            "train_success_high": t_high,
            "eval_success_mean": e_mean,
            "eval_success_low": e_low,
            "eval_success_high": e_high,
            "converged_seeds": conv.num_reached,
            "converged_env_steps_mean": conv.mean,
            "converged_env_steps_half_width": conv.half_width,
            "train_env_steps": evaluation["train_env_steps"],
        }
        rows.append({k: _cell(v) for k, v in row.items()})
    return rows


def _interval(mean, low, high) -> str:
    if mean == "":
        return "n/a"
    if low == "" or high == "":
        return f"{mean:.2f} (no CI)"
    return f"{mean:.2f} [{low:.2f}, {high:.2f}]"


def write_table(out: Path, combos, names, env_name: str) -> str:
    """sweep.csv and sweep.md in `out`; returns the markdown."""
    out = Path(out)
    rows = table_rows(out, combos, names)
    fields = list(combos[0])
    with open(out / "sweep.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=[TABLE_FIELDS[0], *fields, *TABLE_FIELDS[1:]])
        writer.writeheader()
        writer.writerows(rows)
    threshold = ""
    first = json.loads((out / names[0] / "eval.json").read_text())
    if "threshold" in first:
        threshold = f" (moving success rate >= {first['threshold']:g} until the end)"
    lines = [
        f"# Sweep on {env_name}",
        "",
        "All combinations x seeds trained together in one compiled call, each as its own "
        "run would train it. Success rates: mean [95 % interval over seeds, Student t "
        "clipped to [0, 1]]; training success is the moving success rate of the last "
        "100 training episodes at the end; evaluation success the greedy evaluation's. "
        f"Convergence: env steps to the threshold{threshold}, over the seeds that reached it.",
        "",
        "| " + " | ".join(fields) + " | seeds | training success | greedy success | "
        "convergence (env steps) | run |",
        "|" + "---|" * (len(fields) + 5),
    ]
    for row in rows:
        reached, seeds = row["converged_seeds"], row["seeds"]
        if reached == 0:
            conv_text = f"not reached (0/{seeds})"
        else:
            value = stats.format_ci(
                float(row["converged_env_steps_mean"]),
                math.nan
                if row["converged_env_steps_half_width"] == ""
                else float(row["converged_env_steps_half_width"]),
                reached,
                0,
            )
            conv_text = f"{value} ({reached}/{seeds} reached)"
        cells = [f"{row[k]:g}" for k in fields] + [
            str(seeds),
            _interval(
                row["train_success_mean"], row["train_success_low"], row["train_success_high"]
            ),
            _interval(row["eval_success_mean"], row["eval_success_low"], row["eval_success_high"]),
            conv_text,
            f"[{row['combination']}]({row['combination']}/summary.md)",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    (out / "sweep.md").write_text(text)
    return text
