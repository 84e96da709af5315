"""The tables of the MJX scene experiments (E1, E2), from their runs' eval.json.

- `main_job`: one run per seed (`python -m experiments.e1 --seed k`); per evaluation the
  mean over the runs' success rates with its 95 % Student-t half width, the rate pooled
  over every episode with its 95 % Wilson interval and the per-leg rate pooled; then
  where each run stopped and what it cost (`time.txt`: the command's end-to-end seconds).
- `algorithm_table` (Table 4): one column per run of `--algo A --seeds 6`; a cell is the
  mean over seeds ± its 95 % Student-t half width, and for success rates the 95 % Wilson
  interval over every pooled episode in brackets.
- `ablation_rows` (E2's robot options): one row per 4-seed NDDQN run.

A section that a run did not evaluate (a `--quick` run evaluates the main task only)
shows "–".
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from experiments.paper import files
from experiments.stats import format_ci, mean_ci, summarize_steps, wilson_interval

MISSING = "–"
COLLISION_KINDS = ("static", "mover_seen", "mover_unseen")


def section(e: Mapping[str, Any], *path: str) -> Mapping[str, Any] | None:
    """`e[path[0]][path[1]]...`, or None where a run did not evaluate it."""
    for name in path:
        e = e.get(name) if isinstance(e, Mapping) else None
    return e


def _whole(e):
    return e


MAIN_JOB_SECTIONS: tuple[tuple[str, Callable], ...] = (
    ("the tour S → P1 … P6 → S (100 identical per seed)", _whole),
    ("random start, 7 random goals (200 per seed)", lambda e: section(e, "random_goals")),
    ("random start, one random goal (200 per seed)", lambda e: section(e, "random_pairs")),
    ("tour, range noise σ = 0.05 m", lambda e: section(e, "robustness", "noise_0.05")),
    ("tour, range noise σ = 0.08 m", lambda e: section(e, "robustness", "noise_0.08")),
    ("tour, start jitter ≤ 0.3 m, ≤ 0.5 rad", lambda e: section(e, "robustness", "start_jitter")),
)


def _pooled_row(name: str, parts: Sequence[Mapping[str, Any]]) -> str:
    mean, half, n = mean_ci(m["success_rate"] for p in parts for m in p["per_seed"])
    wins = sum(p["pooled"]["successes"] for p in parts)
    total = sum(p["pooled"]["episodes"] for p in parts)
    low, high = wilson_interval(wins, total)
    legs = sum(p["pooled"]["legs_reached"] for p in parts)
    tried = sum(p["pooled"]["legs_attempted"] for p in parts)
    return (
        f"| {name} | {format_ci(mean, half, n, decimals=3)} | {wins / total:.3f} "
        f"[{low:.3f}, {high:.3f}] | {legs / tried:.3f} |"
    )


def main_job(out: Path, keys: Sequence[str]) -> list[str]:
    """The main job's two tables over the runs `keys` of `out` (the ones present)."""
    runs = [(k, e) for k in keys if (e := files.read_json(out, k)) is not None]
    lines = [
        f"| evaluation ({len(runs)} runs) | success, mean over runs | pooled [95 % Wilson] "
        "| per leg, pooled |",
        "|---|---|---|---|",
    ]
    for name, pick in MAIN_JOB_SECTIONS:
        parts = [pick(e) for _, e in runs]
        if parts and all(p is not None for p in parts):
            lines.append(_pooled_row(name, parts))
        else:
            lines.append(f"| {name} | {MISSING} | {MISSING} | {MISSING} |")
    lines += [
        "",
        "| seed | stopped by | at env steps | training s | end to end s |",
        "|---|---|---|---|---|",
    ]
    for key, e in runs:
        at = e.get("stopped_at") or {"env_steps": e["train_env_steps"], "wall_s": e["train_wall_s"]}
        path = files.find(out, key, "time.txt")
        seconds = f"{float(path.read_text()):.0f}" if path else MISSING
        lines.append(
            f"| {e['seeds'][0]} | {e.get('stopped_by', MISSING)} | {at['env_steps']} "
            f"| {at['wall_s']:.1f} | {seconds} |"
        )
    return lines


def rate(part: Mapping[str, Any] | None, key: str = "success_rate", wilson: bool = True) -> str:
    """Mean over seeds ± 95 % half width, with the pooled Wilson interval for success."""
    if part is None:
        return MISSING
    mean, half, n = mean_ci(m[key] for m in part["per_seed"])
    text = format_ci(mean, half, n, decimals=3)
    if wilson and key == "success_rate":
        low, high = part["pooled"]["success_wilson95"]
        text += f" [{low:.3f}, {high:.3f}]"
    return text


def collision_shares(e: Mapping[str, Any]) -> str:
    shares = section(e, "collision_classes", "shares")
    if not shares:
        return MISSING
    return " / ".join(f"{100 * shares[k]:.0f} %" for k in COLLISION_KINDS)


def convergence(e: Mapping[str, Any]) -> str:
    """Env steps to the run's own convergence criterion, over the seeds that reached it."""
    steps = summarize_steps(c["env_steps"] if c else None for c in e["converged_at"])
    if not steps.num_reached:
        return f"not reached (0/{steps.num_seeds})"
    text = format_ci(steps.mean, steps.half_width, steps.num_reached, decimals=0)
    if steps.num_reached > 1:  # thousands spaced, as in the ablation tables
        text = f"{steps.mean:,.0f} ± {steps.half_width:,.0f}".replace(",", " ")
    return f"{text} ({steps.num_reached}/{steps.num_seeds})"


TABLE4_ROWS: tuple[tuple[str, Callable], ...] = (
    ("tour S → P1 … P6 → S (100 per seed; E2: the movers' starts random)", lambda e: rate(e)),
    ("tour, per leg", lambda e: rate(e, "per_leg_success")),
    ("random start, 7 random goals", lambda e: rate(section(e, "random_goals"))),
    ("the same, per leg", lambda e: rate(section(e, "random_goals"), "per_leg_success")),
    ("random start, one random goal", lambda e: rate(section(e, "random_pairs"))),
    ("its SPL", lambda e: rate(section(e, "random_pairs"), "spl")),
    ("tour, range noise σ = 0.05 m", lambda e: rate(section(e, "robustness", "noise_0.05"))),
    (
        "tour, start jitter ≤ 0.3 m, ≤ 0.5 rad",
        lambda e: rate(section(e, "robustness", "start_jitter")),
    ),
    ("tour collisions: static / mover seen / mover unseen", collision_shares),
    ("env steps to convergence (training success ≥ {threshold:g} held)", convergence),
    ("training wall-clock, {seeds} seeds together", lambda e: f"{e['train_wall_s']:.0f} s"),
)


def algorithm_table(out: Path, columns: Mapping[str, str]) -> list[str]:
    """Table 4's lines, one column per `{label: run key}` of `columns` present in `out`."""
    evals = {label: e for label, k in columns.items() if (e := files.read_json(out, k))}
    if not evals:
        return ["(no runs yet)"]
    first = next(iter(evals.values()))
    names = {"threshold": first.get("threshold", 0.0), "seeds": len(first["seeds"])}
    lines = ["| evaluation | " + " | ".join(evals) + " |", "|---|" + "---|" * len(evals)]
    for name, cell in TABLE4_ROWS:
        cells = [cell(e) for e in evals.values()]
        if any(c != MISSING for c in cells):  # rows no run has (E1's mover classes) are left out
            lines.append(f"| {name.format(**names)} | {' | '.join(cells)} |")
    return lines


def ablation_row(out: Path, spec: Sequence[Any]) -> str:
    """One row of E2's ablation: `spec` is (key, movers, frames, interval, sensors, options)."""
    key, scene, frames, interval, sensors, options = spec
    shown = f"`{options}`" if options else "(defaults)"
    e = files.read_json(out, key)
    if e is None:
        return f"| {scene} | {frames} | {interval:g} | {sensors} | not run | | | | | {shown} |"
    mean, half, n = mean_ci(m["success_rate"] for m in e["per_seed"])
    pooled = e["pooled"]
    low, high = pooled["success_wilson95"]
    goals = section(e, "random_goals", "pooled")
    cells = [
        scene,
        str(frames),
        f"{interval:g}",
        sensors,
        f"{format_ci(mean, half, n, decimals=2)} (n={n})",
        f"{pooled['successes'] / pooled['episodes']:.3f} [{low:.3f}, {high:.3f}]",
        f"{pooled['legs_reached'] / pooled['legs_attempted']:.3f}",
        f"{goals['successes'] / goals['episodes']:.3f}" if goals else MISSING,
        collision_shares(e),
        shown,
    ]
    return "| " + " | ".join(cells) + " |"


def ablation_table(out: Path, rows: Sequence[Sequence[Any]], seeds: int) -> list[str]:
    head = (
        "| movers | frames | interval s | sensors | tour success, mean over seeds [95 %] "
        "| pooled tours [95 % Wilson] | per leg | 7 random goals "
        "| collisions static / mover seen / unseen "
        f"| `python -m experiments.e2 --seeds {seeds}` plus |"
    )
    return [head, "|" + "---|" * 10, *(ablation_row(out, spec) for spec in rows)]
