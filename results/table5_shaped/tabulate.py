"""RESULTS.md's "Table 5 under the shaped reward", from the files in one study's folder.

    python results/table5_shaped/tabulate.py grid10
    python results/table5_shaped/tabulate.py e1

Each folder holds what `python -m experiments.ablation --env ENV --seeds 10 --out DIR`
wrote: `ablation.csv` (the runner's table: final return and steps to the return
threshold, as `experiments/stats.py` defines them, mean ± 95 % Student-t half width over
seeds) and `<config>_eval.json` (each configuration's eval.json). Added from the latter:
the seeds whose greedy policy completes the main task (the grid's target from the
map's start, E1's tour; each seed's episodes are identical there), the mean SPL on the
grids, and on E1 the random 7-goal episodes (pooled, 95 % Wilson interval).
"""

import csv
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from experiments.stats import format_ci, steps_to_threshold, summarize_steps  # noqa: E402

HERE = Path(__file__).resolve().parent
LABELS = {
    "nddqn": "NDDQN",
    "no-nstep": "−N-step",
    "no-per": "−PER",
    "no-double": "−DQL",
    "dqn": "DQN",
}


def steps_cell(where: Path, config: str, threshold: float) -> str:
    """Steps to `threshold` over the seeds of `where / <config>_metrics.csv`, by the
    runner's own definition (`experiments.stats.steps_to_threshold`)."""
    with (where / f"{config}_metrics.csv").open() as f:
        history = [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]
    seeds = sorted({int(r["seed"]) for r in history})
    steps = summarize_steps(steps_to_threshold(history, s, threshold) for s in seeds)
    if not steps.num_reached:
        return f"not reached (0/{steps.num_seeds})"
    text = f"{steps.mean:,.0f} ± {steps.half_width:,.0f} ({steps.num_reached}/{steps.num_seeds})"
    return text.replace(",", " ")


def table(name: str, root: Path = HERE, threshold: float | None = None) -> list[str]:
    """The table of the study in `root / name` (a grid's when `name` starts with "grid");
    with `threshold`, the steps to that moving mean return instead of the study's own,
    from each configuration's `<config>_metrics.csv`."""
    where = root / name
    own = threshold is None
    if own:
        threshold = json.loads((where / "ablation.json").read_text())["return_threshold"]
    grid = name.startswith("grid")
    head = ["configuration", "final return", f"env steps to return ≥ {threshold:g}",
            "greedy success", "seeds completing the main task"]  # fmt: skip
    head += ["SPL (mean over seeds)"] if grid else ["random 7-goal episodes [95 % Wilson]"]
    head += ["wall-clock, 10 seeds"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    with (where / "ablation.csv").open() as f:
        for row in csv.DictReader(f):
            e = json.loads((where / f"{row['config']}_eval.json").read_text())
            seeds = e["per_seed"]
            reach = sum(m["success_rate"] == 1.0 for m in seeds)
            cells = [
                LABELS[row["config"]],
                format_ci(
                    float(row["final_return_mean"]),
                    float(row["final_return_ci95"]),
                    int(row["final_return_n"]),
                    decimals=1,
                ),  # fmt: skip
                (
                    f"{float(row['steps_to_threshold_mean']):,.0f} ± "
                    f"{float(row['steps_to_threshold_ci95'] or 0):,.0f} "
                    f"({row['reached']}/{row['seeds']})"
                ).replace(",", " ")
                if own and row["steps_to_threshold_mean"]
                else f"not reached (0/{row['seeds']})"
                if own
                else steps_cell(where, row["config"], threshold),
                format_ci(
                    float(row["success_rate_mean"]),
                    float(row["success_rate_ci95"]),
                    int(row["success_rate_n"]),
                    decimals=2,
                ),  # fmt: skip
                f"{reach}/{len(seeds)}",
            ]
            if grid:
                cells.append(f"{sum(m['spl'] for m in seeds) / len(seeds):.3f}")
            else:
                goals = e["random_goals"]["pooled"]
                low, high = goals["success_wilson95"]
                cells.append(
                    f"{goals['successes'] / goals['episodes']:.3f} [{low:.3f}, {high:.3f}]"
                )
            cells.append(f"{float(row['wall_s']):.0f} s")
            lines.append("| " + " | ".join(cells) + " |")
    return lines


if __name__ == "__main__":
    print("\n".join(table(sys.argv[1] if len(sys.argv) > 1 else "grid10")))
