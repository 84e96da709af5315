"""Curves and tables over runs' seeds: training, greedy and episode curves aligned by
chunk, steps to a return threshold, final returns, summary rows and their markdown."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from experiments import stats
from experiments.curves import align, moving_average
from experiments.run_dirs import Run


def seed_curves(
    runs: Run | Sequence[Run], y: str = "mean_return", x: str = "env_steps"
) -> tuple[np.ndarray, np.ndarray]:
    """Per-seed training curves from metrics.csv, aligned by chunk.

    Returns `x [K]` (the mean of `x` over the seeds at each chunk) and `values [S, K]`
    (one row per seed of every run, NaN where a seed has no such chunk).
    """
    runs = [runs] if isinstance(runs, Run) else list(runs)
    xs, ys = [], []
    for run in runs:
        metrics = run.metrics
        if y not in metrics:
            raise KeyError(f"{run.path / 'metrics.csv'} has no column {y!r}")
        for seed in run.seeds:
            rows = metrics["seed"] == seed
            order = np.argsort(metrics["chunk"][rows], kind="stable")
            xs.append(metrics[x][rows][order].astype(float))
            ys.append(metrics[y][rows][order].astype(float))
    return align(xs, ys)


def greedy_columns(runs: Run | Sequence[Run], columns: Sequence[str]) -> list[list[np.ndarray]]:
    """Each of greedy.csv's `columns` per seed of `runs`, every seed's rows in chunk
    order: one list per column, one array per seed (empty lists when none of `runs` has
    a greedy.csv)."""
    runs = [runs] if isinstance(runs, Run) else list(runs)
    out: list[list[np.ndarray]] = [[] for _ in columns]
    for run in runs:
        greedy = run.greedy
        if greedy is None:
            continue
        for seed in sorted({int(s) for s in greedy["seed"]}):
            rows = greedy["seed"] == seed
            order = np.argsort(greedy["chunk"][rows], kind="stable")
            for values, column in zip(out, columns, strict=True):
                values.append(greedy[column][rows][order].astype(float))
    return out


def greedy_curves(
    runs: Run | Sequence[Run], y: str = "success_rate", x: str = "env_steps"
) -> tuple[np.ndarray, np.ndarray] | None:
    """Per-seed curves of the greedy evaluations during training (greedy.csv), aligned
    by evaluation: `x [K]` and `values [S, K]` as `seed_curves`; None when none of
    `runs` has a greedy.csv (runs without one add no rows)."""
    xs, ys = greedy_columns(runs, (x, y))
    return align(xs, ys) if ys else None


def episode_curves(
    runs: Run | Sequence[Run], y: str = "return", window: int = 20
) -> tuple[np.ndarray, np.ndarray]:
    """Per-seed moving averages over training episodes from episodes.csv.

    `y` is a numeric column ("return", "length") or "success" (1 for an episode whose
    outcome is success). Returns `episode [E]` (1-based) and `values [S, E]`, NaN
    past a seed's last episode.
    """
    runs = [runs] if isinstance(runs, Run) else list(runs)
    ys = []
    for run in runs:
        episodes = run.episodes
        for seed in run.seeds:
            rows = episodes["seed"] == seed
            order = np.argsort(episodes["episode"][rows], kind="stable")
            if y == "success":
                raw = (episodes["outcome"][rows][order] == "success").astype(float)
            else:
                raw = episodes[y][rows][order].astype(float)
            ys.append(moving_average(raw, window) if raw.size else raw)
    xs = [np.arange(1, len(v) + 1, dtype=float) for v in ys]
    return align(xs, ys)


# -- tables -----------------------------------------------------------------------


def history(run: Run) -> list[dict[str, Any]]:
    """metrics.csv as the training loop's history rows (what `experiments.stats` reads)."""
    metrics = run.metrics
    keys = [k for k in ("chunk", "seed", "env_steps", "episodes", "mean_return") if k in metrics]
    return [{k: metrics[k][i].item() for k in keys} for i in range(len(metrics["chunk"]))]


def _per_seed(runs: Run | Sequence[Run], fn) -> list[float]:
    runs = [runs] if isinstance(runs, Run) else list(runs)
    out = []
    for run in runs:
        rows = history(run)
        out.extend(fn(rows, seed) for seed in run.seeds)
    return out


def steps_to_threshold(runs: Run | Sequence[Run], threshold: float) -> list[float]:
    """Per seed: `experiments.stats.steps_to_threshold` (the first chunk whose moving mean
    return reaches `threshold`, the definition of the ablation runner); NaN for "not
    reached"."""

    def steps(rows, seed):
        found = stats.steps_to_threshold(rows, seed, threshold)
        return math.nan if found is None else float(found)

    return _per_seed(runs, steps)


def final_returns(runs: Run | Sequence[Run]) -> list[float]:
    """Per seed: `experiments.stats.final_return` (episode-weighted, last 10 % of chunks)."""
    return _per_seed(runs, stats.final_return)


def final_values(runs: Run | Sequence[Run], y: str = "mean_return", last: int = 1) -> list[float]:
    """Per seed: the mean of `y` over its last `last` chunks of metrics.csv."""
    _, values = seed_curves(runs, y)
    out = []
    for row in values:
        row = row[np.isfinite(row)]
        out.append(float(np.mean(row[-last:])) if row.size else math.nan)
    return out


def eval_values(runs: Run | Sequence[Run], key: str) -> list[float]:
    """Per seed: an eval.json per-seed metric (e.g. "success_rate", "mean_return")."""
    runs = [runs] if isinstance(runs, Run) else list(runs)
    return [float(m.get(key, math.nan)) for run in runs for m in run.evaluation["per_seed"]]


def study_threshold(runs: Sequence[Run]) -> float:
    """The return threshold of the ablation study that wrote `runs`.

    Read from the `ablation.json` beside the runs (one threshold for all of them);
    runs without one get the ablation runner's default for their env.
    """
    from experiments.defaults import default_return_threshold

    found = set()
    for run in runs:
        study = run.path.parent / "ablation.json"
        if study.is_file():
            found.add(float(json.loads(study.read_text())["return_threshold"]))
        else:
            found.add(default_return_threshold(run.env_name, run.reward))
    if len(found) != 1:
        raise ValueError(
            f"the runs come from studies with different return thresholds {sorted(found)}; "
            "set RETURN_THRESHOLD"
        )
    return found.pop()


def summary_row(runs: Sequence[Run], return_threshold: float, last: int = 1) -> dict[str, Any]:
    """One configuration's Table 5 row: per-seed values over all seeds of `runs`.

    Final return and steps to threshold are `experiments.stats`' definitions (those of
    the ablation runner); final train success is the moving success rate averaged over
    the last `last` chunks; eval values come from eval.json."""
    runs = list(runs)
    steps = steps_to_threshold(runs, return_threshold)
    return {
        "seeds": sum(len(run.seeds) for run in runs),
        "final_return": final_returns(runs),
        "final_success": final_values(runs, "moving_success", last),
        "eval_return": eval_values(runs, "mean_return"),
        "eval_success": eval_values(runs, "success_rate"),
        "steps_to_threshold": steps,
        "reached": int(np.sum(np.isfinite(steps))),
        "env_steps": max(float(np.nanmax(run.metrics["env_steps"])) for run in runs),
    }


def markdown_table(rows: Mapping[str, Mapping[str, Any]], return_threshold: float) -> str:
    """The ablation table (one `summary_row` per configuration) as Markdown.

    Every cell is mean ± 95 % confidence interval over seeds (`experiments.stats`, the
    same formatter as the runner's tables); steps count only the seeds that reached the
    threshold and say how many did not.
    """
    lines = [
        "| configuration | seeds | final return | final train success | eval return | "
        f"eval success | steps to return ≥ {return_threshold:g} |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, row in rows.items():
        steps = [None if not math.isfinite(v) else int(v) for v in row["steps_to_threshold"]]
        lines.append(
            f"| {name} | {row['seeds']} | {stats.format_values(row['final_return'])} | "
            f"{stats.format_values(row['final_success'], decimals=2)} | "
            f"{stats.format_values(row['eval_return'])} | "
            f"{stats.format_values(row['eval_success'], decimals=2)} | "
            f"{stats.summarize_steps(steps).text()} |"
        )
    return "\n".join(lines) + "\n"


# -- evaluation paths ---------------------------------------------------------------
