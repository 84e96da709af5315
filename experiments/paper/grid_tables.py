"""Table 3 (the grid maps) and the configuration searches' tables.

`table3_row`: one algorithm on one map from its eval.json and metrics.csv. A seed
"reaches" the target when its greedy policy does from the map's start (its evaluation
episodes are identical): S success, C crash, T time-out. Convergence is re-tabulated
at this version's grid threshold (`experiments.defaults.GRID_THRESHOLD`) with the
training loop's own `nddqn_jax.train.converged_at`, because some committed runs were
made when the threshold was 0.9.

`search_row`: one configuration of a search, run once per seed as `NAME_s<k>`, with the
columns every search shares (`experiments.search_table.common_cells`) and the pooled
success of the evaluation sections it names.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from envs.maps import load_layout
from experiments.defaults import GRID_THRESHOLD
from experiments.paper import files
from experiments.paper.scene_tables import MISSING, section
from experiments.search_table import SearchRuns, common_cells, pooled_success
from nddqn_jax.train import converged_at

ALGOS = {"nddqn": "NDDQN", "dqn": "DQN", "ppo": "PPO"}
TABLE3_HEAD = (
    "| map | algorithm | reach | success [95 % Wilson] | SPL | SPL (drivable) "
    "| length ÷ A* (reaching seeds) "
    "| random pairs success [95 %] | pairs SPL | σ = 0.05 m success "
    f"| converged (≥ {GRID_THRESHOLD} held), mean steps | env steps per seed |"
)


def history(path: Path) -> list[dict[str, Any]]:
    ints = ("chunk", "seed")
    with path.open() as f:
        return [
            {k: int(v) if k in ints else float(v) for k, v in r.items()} for r in csv.DictReader(f)
        ]


def _mean(values) -> float:
    return float(np.mean(list(values)))


def _pairs_cells(pairs: Mapping[str, Any] | None) -> list[str]:
    if pairs is None:
        return [MISSING, MISSING]
    low, high = pairs["pooled"]["success_wilson95"]
    rates = _mean(m["success_rate"] for m in pairs["per_seed"])
    return [
        f"{rates:.2f} [{low:.2f}, {high:.2f}]",
        f"{_mean(m['spl'] for m in pairs['per_seed']):.2f}",
    ]


def spl_drivable(m: Mapping[str, Any], drivable: float) -> float:
    """A seed's SPL against the robot's own shortest drivable length: eval.json's when
    it has one, else from its success rate and mean successful path length, which is
    exact for the grids' main task (a seed's evaluation episodes are all the same)."""
    if m.get("spl_drivable") is not None:
        return float(m["spl_drivable"])
    length = m.get("path_length_m")
    if not m["success_rate"] or length is None:
        return 0.0
    return float(m["success_rate"]) * drivable / max(float(length), drivable)


def table3_row(out: Path, size: int, algo: str) -> str | None:
    """The row of run `gridN/<algo>` in `out`, or None when it is not there."""
    key = f"grid{size}/{algo}"
    e = files.read_json(out, key)
    if e is None:
        return None
    per = e["per_seed"]
    code = "".join(
        "S" if m["success_rate"] > 0.5 else "C" if m["collision_rate"] > 0.5 else "T" for m in per
    )
    low, high = e["pooled"]["success_wilson95"]
    ratios = [m["length_ratio"] for m in per if m["success_rate"] > 0.5]
    noise = section(e, "robustness", "noise_0.05")
    hist = history(files.find(out, key, "metrics.csv"))
    steps = [c["env_steps"] for s in e["seeds"] if (c := converged_at(hist, s, GRID_THRESHOLD))]
    drivable = e.get("drivable_length_m") or load_layout(f"grid{size}").drivable_length
    cells = [
        f"{size}×{size}",
        ALGOS[algo],
        f"{code.count('S')}/{len(code)} ({code})",
        f"{_mean(m['success_rate'] for m in per):.2f} [{low:.2f}, {high:.2f}]",
        f"{_mean(m.get('spl', 0.0) for m in per):.3f}",
        f"{_mean(spl_drivable(m, drivable) for m in per):.3f}",
        f"{min(ratios):.2f}–{max(ratios):.2f}" if ratios else "–",
        *_pairs_cells(section(e, "random_pairs")),
        f"{_mean(m['success_rate'] for m in noise['per_seed']):.2f}" if noise else MISSING,
        f"{len(steps)}/{len(code)}" + (f", {np.mean(steps) / 1000:.0f}k" if steps else ""),
        f"{e['train_env_steps'] // 1000}k",
    ]
    return "| " + " | ".join(cells) + " |"


def table3(out: Path, sizes: Sequence[int]) -> list[str]:
    """Table 3's lines for the runs of `sizes` × ALGOS that `out` holds."""
    rows = [r for n in sizes for a in ALGOS if (r := table3_row(out, n, a)) is not None]
    return [TABLE3_HEAD, "|" + "---|" * 12, *rows]


def search_runs(out: Path, name: str, seeds: int) -> SearchRuns:
    """The runs `NAME_s0` … of one configuration that `out` holds."""
    runs = SearchRuns([], [], [])
    for k in range(seeds):
        key = f"{name}_s{k}"
        eval_path, time_path = files.find(out, key, "eval.json"), files.find(out, key, "time.txt")
        if eval_path is None or time_path is None:
            continue
        runs.evals.append(json.loads(eval_path.read_text()))
        runs.configs.append(json.loads(files.find(out, key, "config.json").read_text()))
        runs.times.append(float(time_path.read_text()))
    return runs


def _pooled(evals: Sequence[Mapping[str, Any]], *path: str) -> str:
    parts = [section(e, *path) for e in evals]
    return pooled_success(parts) if all(p is not None for p in parts) else MISSING


def e1_search_row(runs: SearchRuns, name: str, flags: str) -> str:
    cells = [
        f"`{name}` {flags}",
        *common_cells(runs),
        _pooled(runs.evals, "random_goals"),
        _pooled(runs.evals, "robustness", "start_jitter"),
        _pooled(runs.evals, "robustness", "noise_0.05"),
    ]
    return "| " + " | ".join(cells) + " |"


def grid_search_row(runs: SearchRuns, rule: str, name: str, flags: str) -> str:
    evals = runs.evals
    cells = [
        rule,
        f"`{name}` {flags}",
        *common_cells(runs),
        f"{sum(e['per_seed'][0]['success_rate'] == 1.0 for e in evals)}/{len(evals)}",
        f"{sum(e['per_seed'][0]['spl'] for e in evals) / len(evals):.2f}",
        _pooled(evals, "robustness", "noise_0.05"),
        _pooled(evals, "random_pairs"),
    ]
    return "| " + " | ".join(cells) + " |"
