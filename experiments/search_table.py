"""The rows of a configuration search's table (RESULTS.md's "fastest configuration"
sections), from the files a search keeps in one folder.

A search runs each configuration NAME once per seed k, one command at a time, and keeps
`NAME_s<k>_eval.json` (the run's eval.json), `NAME_s<k>_config.json` (its config.json)
and `NAME_s<k>_time.txt` (the command's end-to-end seconds). `read_runs` reads them
back; `common_cells` gives the columns every such table shares: replayed samples per
env step (updates per iteration x batch / envs), how many runs the stop rule ended before
the cap, the mean env steps and training seconds, and the end-to-end seconds as a mean
with its 95 % Student-t half width over the runs. `pooled_success` pools one evaluation
section's successes over the runs.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any, NamedTuple

from experiments.stats import format_ci, mean_ci


class SearchRuns(NamedTuple):
    evals: list[dict[str, Any]]
    configs: list[dict[str, Any]]
    times: list[float]


def read_runs(folder: Path, name: str) -> SearchRuns:
    """Every seed's files of configuration `name` in `folder` (empty lists: none)."""
    runs = SearchRuns([], [], [])
    for path in sorted(Path(folder).glob(f"{name}_s*_eval.json")):
        stem = path.name[: -len("_eval.json")]
        runs.evals.append(json.loads(path.read_text()))
        runs.configs.append(json.loads((path.parent / f"{stem}_config.json").read_text()))
        runs.times.append(float((path.parent / f"{stem}_time.txt").read_text()))
    return runs


def common_cells(runs: SearchRuns) -> list[str]:
    """samples / env step, stopped, env steps, training s, end to end s."""
    evals = runs.evals
    agent = runs.configs[0]["agent"]
    ratio = agent["updates_per_iteration"] * agent["batch_size"] / agent["num_envs"]
    stopped = sum(e.get("stopped_by") == "greedy_stop" for e in evals)
    steps = sum(e["train_env_steps"] for e in evals) / len(evals)
    train_s = sum(e["train_wall_s"] for e in evals) / len(evals)
    mean, half, n = mean_ci(runs.times)
    return [
        f"{ratio:g}",
        f"{stopped}/{len(evals)}",
        f"{steps / 1000:.0f}k",
        f"{train_s:.0f}",
        format_ci(mean, half, n, decimals=0),
    ]


def pooled_success(sections: Iterable[dict[str, Any]]) -> str:
    """Successes over episodes of eval.json sections (each with a `pooled` entry)."""
    sections = list(sections)
    wins = sum(s["pooled"]["successes"] for s in sections)
    total = sum(s["pooled"]["episodes"] for s in sections)
    return f"{wins / total:.3f}"
