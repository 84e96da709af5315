"""The paper's Tables 3 and 4 beside ours: `python -m experiments.paper versus --out results`.

The paper's numbers are constants here, typed from its tables (Yuan, Zhu, Hu, Tian and
Li, "Assembly Measurement Path Planning for Mobile Robots Using an Improved Deep
Reinforcement Learning", 2025); ours are read from the committed runs of the tables
that RESULTS.md gives in full, so this table cannot drift from them either. It trains
nothing of its own: its runs are those tables' (`python -m experiments.paper table3` and
`table4`, and E2's default `python -m experiments.e2`), and a missing one shows as "–".

Our grid maps are not the paper's (its layouts are not published; ours are generated,
docs/scenes.md), so a path length compares only as a ratio between the algorithms on
the same map: the paper's DQN drives 42.32 / 40.05 = 1.06× NDDQN's length on its 30×30
map. The paper's E1 and E2 are Gazebo scenes; ours are the MJX scenes built from its
description (docs/scenes.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from experiments.paper import files
from experiments.paper.scene_tables import MISSING
from experiments.paper.targets import Options, Part, Target
from experiments.stats import wilson_interval

ALGOS = {"nddqn": "NDDQN", "dqn": "DQN", "ppo": "PPO"}
# The paper's Table 3: total path length (m) of the greedy path, per map and algorithm.
PAPER_LENGTH = {
    10: {"nddqn": 14.33, "dqn": 14.55, "ppo": 14.66},
    20: {"nddqn": 28.78, "dqn": 29.02, "ppo": 30.25},
    30: {"nddqn": 40.05, "dqn": 42.32, "ppo": 43.17},
}
# The paper's Table 4: success rate (%) and convergence time (minutes) on E1 and E2.
PAPER_SUCCESS = {
    "e1": {"nddqn": 92.7, "dqn": 58.3, "ppo": 34.2},
    "e2": {"nddqn": 88.6, "dqn": 49.2, "ppo": 28.4},
}
PAPER_MINUTES = {
    "e1": {"nddqn": 114, "dqn": 153, "ppo": 248},
    "e2": {"nddqn": 142, "dqn": 193, "ppo": 286},
}
# Where ours come from, relative to `--out` (results/): Table 3 under the shaped reward,
# Table 4 E1 under it, E2's 17-ray Table 4 (all three algorithms at 400 000 steps) and
# E2's default NDDQN (12.8M steps; its seeds 0-2 and 3 are two runs).
TABLE3 = "table3_shaped/grid{size}/{algo}"
E1 = "table4_shaped/e1/{algo}"
E2 = "table4_shaped/e2_17rays/{algo}"
E2_DEFAULT = ("e2/levers/default_12m8_upi2", "e2/levers/default_12m8_upi2_seed3")
HEAD = "| the paper's claim | algorithm | paper | ours | ours, from |"


def _reaching_length(e: dict[str, Any]) -> tuple[float, int, int] | None:
    """Mean path length of the seeds whose greedy policy reaches the target, and how
    many of how many do; None when none does."""
    reached = [m["path_length_m"] for m in e["per_seed"] if m["success_rate"] > 0.5]
    if not reached:
        return None
    return sum(reached) / len(reached), len(reached), len(e["per_seed"])


def table3_rows(out: Path) -> list[str]:
    rows = []
    for size, paper in PAPER_LENGTH.items():
        ours = {a: files.read_json(out, TABLE3.format(size=size, algo=a)) for a in ALGOS}
        base = _reaching_length(ours["nddqn"]) if ours["nddqn"] else None
        for algo, name in ALGOS.items():
            e = ours[algo]
            got = _reaching_length(e) if e else None
            ratio = paper[algo] / paper["nddqn"]
            if got is None:
                cell = MISSING if e is None else f"no seed reaches (0/{len(e['per_seed'])})"
            else:
                length, k, n = got
                cell = f"{length:.2f} m ({k}/{n} seeds reach)"
                if algo != "nddqn" and base is not None:
                    cell += f", {length / base[0]:.2f}× NDDQN's"
                elif algo == "nddqn":
                    cell += f", {length / e['shortest_length_m']:.2f}× A*"
            shown = f"{paper[algo]:.2f} m" + (f", {ratio:.2f}× NDDQN's" if algo != "nddqn" else "")
            rows.append(
                f"| Table 3, {size}×{size}: path length | {name} | {shown} | {cell} "
                f"| `{TABLE3.format(size=size, algo=algo)}` |"
            )
    return rows


def _tour_cell(evals: Sequence[dict[str, Any]]) -> str:
    """Tour success pooled over `evals` (runs of the same configuration), with its
    Wilson interval and the seed count."""
    wins = sum(e["pooled"]["successes"] for e in evals)
    total = sum(e["pooled"]["episodes"] for e in evals)
    seeds = sum(len(e["seeds"]) for e in evals)
    low, high = wilson_interval(wins, total)
    return f"{100 * wins / total:.1f} % [{100 * low:.1f}, {100 * high:.1f}] ({seeds} seeds)"


def _convergence_cell(e: dict[str, Any]) -> str:
    reached = [c for c in e.get("converged_at") or [] if c]
    if not reached:
        return f"not reached (0/{len(e['seeds'])})"
    steps = sum(c["env_steps"] for c in reached) / len(reached)
    minutes = sum(c["wall_s"] for c in reached) / len(reached) / 60
    together = len(e["seeds"])
    return (
        f"{steps / 1000:.0f}k env steps, {minutes:.1f} min ({len(reached)}/{together} seeds; "
        f"{together} trained together)"
    )


def table4_rows(out: Path) -> list[str]:
    rows = []
    for scene, where in (("e1", E1), ("e2", E2)):
        for algo, name in ALGOS.items():
            e = files.read_json(out, where.format(algo=algo))
            key = f"`{where.format(algo=algo)}`"
            rows.append(
                f"| Table 4, {scene.upper()}: tour success | {name} | "
                f"{PAPER_SUCCESS[scene][algo]} % | {_tour_cell([e]) if e else MISSING} | {key} |"
            )
        if scene == "e2":
            evals = [e for k in E2_DEFAULT if (e := files.read_json(out, k)) is not None]
            cell = _tour_cell(evals) if len(evals) == len(E2_DEFAULT) else MISSING
            rows.append(
                f"| Table 4, E2: tour success | NDDQN, E2's default (12.8M steps) | "
                f"{PAPER_SUCCESS['e2']['nddqn']} % | {cell} | "
                + ", ".join(f"`{k}`" for k in E2_DEFAULT)
                + " |"
            )
        for algo, name in ALGOS.items():
            e = files.read_json(out, where.format(algo=algo))
            rows.append(
                f"| Table 4, {scene.upper()}: convergence | {name} | "
                f"{PAPER_MINUTES[scene][algo]} min | {_convergence_cell(e) if e else MISSING} "
                f"| `{where.format(algo=algo)}` |"
            )
    return rows


def table(out: Path, opts: Options) -> list[str]:
    return [HEAD, "|---|---|---|---|---|", *table3_rows(out), *table4_rows(out)]


VERSUS = Target(
    "versus",
    "the paper's Tables 3 and 4 beside ours (from the committed runs of those tables)",
    6,
    {"": Part(lambda out, opts: [], table)},
)
