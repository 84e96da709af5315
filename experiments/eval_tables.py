"""The markdown of a run's evaluation: summary.md, its section tables, comparison.md."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from experiments import stats
from experiments.eval_metrics import COLLISION_CLASSES, METRICS
from nddqn_jax.presets import label


def _wilson_text(low_high) -> str:
    low, high = low_high
    return f"[{low:.3f}, {high:.3f}]"


def _spl_text(agg: dict[str, Any], key: str) -> str:
    value = agg.get(key, {}).get("mean")
    return "n/a" if value is None or not math.isfinite(value) else f"{value:.3f}"


def _section_row(name: str, section: dict[str, Any], timeouts: bool = False) -> str:
    """One row of a section table; its last two cells are the SPL against A* and
    against the robot's own shortest drivable length (n/a where a section has none)."""
    agg, pool = section["aggregate"], section["pooled"]
    success = f"{pool['successes'] / max(pool['episodes'], 1):.3f}"
    legs = "n/a"
    if "legs_attempted" in pool:
        legs = f"{pool['legs_reached'] / max(pool['legs_attempted'], 1):.3f} "
        legs += _wilson_text(pool["per_leg_wilson95"])
    collision = agg.get("collision_rate", {}).get("mean", math.nan)
    spl = f"{_spl_text(agg, 'spl')} | {_spl_text(agg, 'spl_drivable')}"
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
        "| section | episodes | success | per-leg success | collision rate | time-out rate "
        "| SPL | SPL (drivable) |",
        "|---|---|---|---|---|---|---|---|",
        *(_section_row(name, evaluation[name], timeouts=True) for name in names),
    ]


def _sections_markdown(evaluation: dict[str, Any]) -> list[str]:
    """The tables of summary.md beyond the main metrics: pooled success, random goals,
    robustness (rates over every episode of every seed, 95 % Wilson intervals)."""
    lines = [
        "",
        "Over every episode of every seed (95 % Wilson score intervals over episodes; SPL "
        "against the A* length and against the robot's own shortest drivable length, "
        "docs/metrics.md):",
        "",
        "| evaluation | episodes | success | per-leg success | collision rate | SPL "
        "| SPL (drivable) |",
        "|---|---|---|---|---|---|---|",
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
