"""Table 5 (the ablation studies) and the generalisation tables.

`table5`: the study that `python -m experiments.ablation --env ENV --out DIR` wrote:
its `ablation.csv` (final return and steps to the return threshold, as
`experiments/stats.py` defines them, mean ± 95 % Student-t half width over seeds) and
each configuration's eval.json: the seeds whose greedy policy completes the main task
(the grid's target from the map's start, E1's tour; each seed's episodes are identical
there), the mean SPL on the grids, and on E1 the random 7-goal episodes (pooled, 95 %
Wilson interval). At a `threshold` other than the study's own, the steps column is
recomputed from each configuration's metrics.csv by the runner's own definition.

`generalise_row`: one run of `python -m experiments.generalise` (trained on a pool, or
`--policy-from` a run of another experiment): per evaluation section the mean over
seeds of the per-seed success rate with its 95 % Student-t interval over seeds clipped
to [0, 1], and the held-out pairs' SPL.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from experiments.paper import files
from experiments.paper.scene_tables import MISSING, section
from experiments.stats import format_ci, rate_mean_ci, steps_to_threshold, summarize_steps

LABELS = {
    "nddqn": "NDDQN",
    "no-nstep": "−N-step",
    "no-per": "−PER",
    "no-double": "−DQL",
    "dqn": "DQN",
    "ppo": "PPO",
}


def _spaced(text: str) -> str:
    return text.replace(",", " ")


def _own_steps(row: Mapping[str, str]) -> str:
    if not row["steps_to_threshold_mean"]:
        return f"not reached (0/{row['seeds']})"
    mean, half = float(row["steps_to_threshold_mean"]), float(row["steps_to_threshold_ci95"] or 0)
    return _spaced(f"{mean:,.0f} ± {half:,.0f} ({row['reached']}/{row['seeds']})")


def _steps_at(out: Path, key: str, threshold: float) -> str:
    with files.find(out, key, "metrics.csv").open() as f:
        hist = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]
    seeds = sorted({int(r["seed"]) for r in hist})
    steps = summarize_steps(steps_to_threshold(hist, s, threshold) for s in seeds)
    if not steps.num_reached:
        return f"not reached (0/{steps.num_seeds})"
    return _spaced(
        f"{steps.mean:,.0f} ± {steps.half_width:,.0f} ({steps.num_reached}/{steps.num_seeds})"
    )


def _ci(row: Mapping[str, str], name: str, decimals: int) -> str:
    mean, half, n = (row[f"{name}_{s}"] for s in ("mean", "ci95", "n"))
    return format_ci(float(mean), float(half or "nan"), int(n), decimals=decimals)


def _task_cells(e: Mapping[str, Any], grid: bool) -> list[str]:
    seeds = e["per_seed"]
    cells = [f"{sum(m['success_rate'] == 1.0 for m in seeds)}/{len(seeds)}"]
    if grid:
        return [*cells, f"{sum(m['spl'] for m in seeds) / len(seeds):.3f}"]
    goals = section(e, "random_goals", "pooled")
    if goals is None:
        return [*cells, MISSING]
    low, high = goals["success_wilson95"]
    return [*cells, f"{goals['successes'] / goals['episodes']:.3f} [{low:.3f}, {high:.3f}]"]


def table5(out: Path, key: str, grid: bool, threshold: float | None = None) -> list[str]:
    """The study `key` of `out`; with `threshold`, its steps column at that return."""
    where = out / key
    own = json.loads((where / "ablation.json").read_text())["return_threshold"]
    at = own if threshold is None else threshold
    head = [
        "configuration",
        "final return",
        f"env steps to return ≥ {at:g}",
        "greedy success",
        "seeds completing the main task",
    ]
    head += ["SPL (mean over seeds)"] if grid else ["random 7-goal episodes [95 % Wilson]"]
    seeds = json.loads((where / "ablation.json").read_text()).get("cli", {}).get("seeds")
    head += [f"wall-clock, {seeds} seeds" if seeds else "wall-clock"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    with (where / "ablation.csv").open() as f:
        rows = list(csv.DictReader(f))
    for row in rows:
        config = row["config"]
        steps = _own_steps(row) if at == own else _steps_at(where, config, at)
        cells = [LABELS[config], _ci(row, "final_return", 1), steps, _ci(row, "success_rate", 2)]
        cells += _task_cells(files.read_json(where, config), grid)
        cells.append(f"{float(row['wall_s']):.0f} s")
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _rate_cell(part: Mapping[str, Any] | None) -> str:
    if part is None:
        return MISSING
    mean, low, high, n = rate_mean_ci(m["success_rate"] for m in part["per_seed"])
    return f"{mean:.2f} [{low:.2f}, {high:.2f}]" if n > 1 else f"{mean:.2f} (n={n}, no CI)"


def generalise_row(out: Path, key: str, name: str, algo: str, sections: Sequence[str]) -> str:
    """The row of run `key` (`<trained>_<algo>`) of `out` over its evaluation `sections`."""
    e = files.read_json(out, key)
    if e is None:
        return f"| {name} | {LABELS[algo]} | not run |" + " |" * (len(sections) + 1)
    held = e["held_out"]
    spl = np.mean([m["spl"] for m in held["per_seed"]])
    cells = [name, LABELS[algo], str(len(e["seeds"])), *(_rate_cell(e.get(s)) for s in sections)]
    return "| " + " | ".join([*cells, f"{spl:.3f}"]) + " |"
