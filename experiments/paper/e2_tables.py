"""E2 on today's defaults: the levers side by side, what the failures share, and the
sensor-only safety layer; RESULTS.md's three tables from the runs committed in
`results/e2/` (the command's `--out`), at the commits its `paper.json` names.

- `levers_table`: one row per arm (`LEVERS`), each the runs it pools (a folder of
  `--seeds 2` and one of `--seed 2` make the default's 3 seeds): tours, random 7-goal
  episodes and their legs pooled over every episode of the pooled runs, with 95 % Wilson
  intervals (`experiments.stats.wilson_interval`), the tours' collisions by class, and
  each run's training seconds. Two rows are other tables' runs, named from `--out`:
  the paper's robot (Table 4's E2 NDDQN) and the privileged look-ahead planner.
- `failures_table`: the shares over the failures that `python -m experiments.failures`
  examined, from the committed `failures/*.md` (they predate its `failures.json`): their
  summary lines, and the one share newer than those, `turned_toward_mover_last_3`, by
  the tool's own `summarise` of the step tables.
- `safety_table`: `python -m experiments.shielded`'s `shield.json` of the default's runs,
  each setting's rows pooled over the runs; the share of tour steps the layer overrode,
  each run's share weighted by its seeds.

The runs were made by the experiment CLIs at the commits named, before this command
existed; the targets tabulate them and make none.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from experiments.paper import files
from experiments.paper.launch import Run
from experiments.paper.scene_tables import COLLISION_KINDS, section
from experiments.paper.targets import Options, Part, Target
from experiments.stats import wilson_interval

DASH = "—"

# The levers: (the arm, what it trained, {run folder in --out: its training seconds'
# text}); a row pools its folders' episodes. `{s}` is the folder's train_wall_s, `{n}`
# its number of seeds and `{seeds}` which they are; a folder with no text trained nothing.
LEVERS: tuple[tuple[str, str, Mapping[str, str]], ...] = (
    (
        "`before_400k`: `python -m experiments.e2` at 2fbcc7e, the defaults before this table",
        "400k steps, 16 envs, E2's 2 movers, replay 50k, batch 64",
        {"levers/before_400k": "{s} s"},
    ),
    (
        "`scale_3m2`: `python -m experiments.e2 --num-envs 64 --updates-per-iteration 4 "
        "--batch-size 128 --total-steps 3200000 --train-movers 6 --replay-capacity 1000000 "
        "--seeds 4` at 5c29c89",
        "3.2M steps, 64 envs, 6 training movers, replay 1M, batch 128, 4 updates per iteration",
        {"levers/scale_3m2": "{s} s ({n} seeds together)"},
    ),
    (
        "`scale_3m2_clutter4` (at 63959e8): the same plus `--train-clutter 4`",
        "as above, plus 4 standing cylinders per episode",
        {"levers/scale_3m2_clutter4": "{s} s ({n} seeds together)"},
    ),
    (
        "`scale_3m2_rate` (at 544cd67): `scale_3m2` plus `--range-rate`",
        "as `scale_3m2`, plus each ray's range rate in the observation",
        {"levers/scale_3m2_rate": "{s} s ({n} seeds together, box shared)"},
    ),
    (
        "`scale_3m2_teacher` (at a0495e9): `scale_3m2` plus `--teacher-weight 1`",
        "as `scale_3m2`, plus the privileged teacher's labels (4 envs per iteration, 2 actions "
        "ahead, margin 5)",
        {"levers/scale_3m2_teacher": "{s} s ({n} seeds together)"},
    ),
    (
        "`scale_3m2_rays33` (at c302363): `scale_3m2` with `--rays 33`",
        "as `scale_3m2`, with 33 front rays (5.6° apart instead of 11.25°)",
        {"levers/scale_3m2_rays33": "{s} s ({n} seeds together)"},
    ),
    (
        "`scale_3m2_stop` (at c580591): `scale_3m2` with `--action-set paper-stop`",
        "as `scale_3m2`, with a sixth action that stands still for the 1 s",
        {"levers/scale_3m2_stop": "{s} s ({n} seeds together)"},
    ),
    (
        "`scale_3m2_cross50` (at c800c01): `scale_3m2_stop` plus `--train-crossing 0.5`",
        "as `scale_3m2_stop`, with half the training episodes starting one mover on a course "
        "across the robot's way to its first target",
        {"levers/scale_3m2_cross50": "{s} s ({n} seeds together)"},
    ),
    (
        "`scale_3m2_nstep5` (at 376e19f): `scale_3m2_stop` with `--n-step 5`",
        "as `scale_3m2_stop`, with 5-step returns instead of 3",
        {"levers/scale_3m2_nstep5": "{s} s ({n} seeds together)"},
    ),
    (
        "`scale_3m2_upi2` (at 3a76f30): `scale_3m2_stop` with `--updates-per-iteration 2`",
        "as `scale_3m2_stop`, with 2 gradient updates per iteration of 64 env steps instead "
        "of 4 (4 samples per env step instead of 8)",
        {"levers/scale_3m2_upi2": "{s} s ({n} seeds together)"},
    ),
    (
        "`scale_3m2_upi2_shield` (at a0c2f23): `scale_3m2_upi2` plus `--train-shield "
        "--train-shield-penalty -10 --train-shield-weight 1 --train-shield-envs 4`",
        "as `scale_3m2_upi2`, acting through the tracking safety layer in training (the 4 "
        "most threatened envs per iteration), 10 less reward where it replaced the "
        "proposed action, and its choices as margin-loss labels (weight 1, margin 5)",
        {"levers/scale_3m2_upi2_shield": "{s} s ({n} seeds together; a CI check beside it)"},
    ),
    (
        "`scale_3m2_dueling` (at 10ea173): `scale_3m2` plus `--dueling`",
        "as `scale_3m2`, with dueling heads (a state value and one advantage per action)",
        {"levers/scale_3m2_dueling": "{s} s ({n} seeds together, box shared)"},
    ),
    (
        "`default_12m8`: `python -m experiments.e2 --seeds 2` and `--seed 2` (at 865fdf3, the "
        "default before the anneal)",
        "12.8M steps, 64 envs, 6 training movers, replay 2M, batch 128, 4 updates per "
        "iteration, Adam's rate constant at 5e-4",
        {
            "levers/default_12m8": "{s} s (seeds {seeds} together)",
            "levers/default_12m8_seed2": "{s} s (seed {seeds} alone)",
        },
    ),
    (
        "`default_12m8_lrend`: `python -m experiments.e2 --seeds 2` and `--seed 2` (at "
        "e136034 as `--learning-rate-end 5e-5`; `--action-set paper` today, the default "
        "before the stop action)",
        "as `default_12m8`, with Adam's rate annealed linearly from 5e-4 to 5e-5 over the "
        "12.8M steps",
        {
            "levers/default_12m8_lrend": "{s} s (seeds {seeds} together)",
            "levers/default_12m8_lrend_seed2": "{s} s (seed {seeds}; both runs shared the box)",
        },
    ),
    (
        "`default_12m8_stop`: `python -m experiments.e2 --seeds 3 --action-set paper-stop` "
        "(at 7c27c7a) and `python -m experiments.e2 --seed 3` (at 1718db7), the default "
        "before 2 updates per iteration",
        "as `default_12m8_lrend`, with a sixth action that stands still for the 1 s",
        {
            "levers/default_12m8_stop": "{s} s (seeds {seeds} together; a CI check beside it)",
            "levers/default_12m8_stop_seed3": "{s} s (seed {seeds} alone)",
        },
    ),
    (
        "**`default_12m8_upi2`: `python -m experiments.e2 --seeds 3 --updates-per-iteration 2` "
        "(at dee37b3) and `python -m experiments.e2 --seed 3 --updates-per-iteration 2` (at "
        "bbcb93a), today's default**",
        "as `default_12m8_stop`, with 2 gradient updates per iteration instead of 4",
        {
            "levers/default_12m8_upi2": "{s} s (seeds {seeds} together; tests beside it for its "
            "first 10 min)",
            "levers/default_12m8_upi2_seed3": "{s} s (seed {seeds} alone)",
        },
    ),
    (
        "`default_25m6_upi1`: `python -m experiments.e2 --seed K --total-steps 25600000 "
        "--updates-per-iteration 1` for K = 0, 1, 2 (at 37dd5ed)",
        "as `default_12m8_upi2`, with twice the env steps at 1 update per iteration: the "
        "same 400 000 gradient updates over twice the data (2 samples per env step "
        "instead of 4)",
        {
            "levers/default_25m6_upi1_seed0": "{s} s (seed {seeds} alone)",
            "levers/default_25m6_upi1_seed1": "{s} s (seed {seeds}; a CI check beside it)",
            "levers/default_25m6_upi1_seed2": "{s} s (seed {seeds} alone)",
        },
    ),
    (
        "`default_12m8_rays33` (at a40bd08): `python -m experiments.e2 --seeds 2 --rays 33` "
        "(`--action-set paper` today)",
        "as `default_12m8_lrend`, with 33 front rays",
        {"levers/default_12m8_rays33": "{s} s (seeds {seeds} together)"},
    ),
    (
        "the paper's robot, `--preset paper` (5 rays, 400k steps; the 6-seed row of \"Table 4, "
        "E2 … the paper's robot\" below, same configuration)",
        "400k steps, 16 envs, E2's 2 movers",
        {"../table4_shaped/e2/nddqn": "{s} s ({n} seeds)"},
    ),
    (
        "the privileged look-ahead planner (`python -m experiments.oracle --env e2`, "
        "`results/oracle_e2_h3/`)",
        "none: it sees the movers",
        {"../oracle_e2_h3": ""},
    ),
)
# Rows whose rates are set in bold: today's default.
LEVERS_BOLD = ("levers/default_12m8_upi2",)
LEVERS_HEAD = (
    "| arm | training | seeds | tour [95 %] | tour per leg | 7 random goals | per leg "
    "| collisions static / mover seen / unseen | training wall-clock |"
)


def _spaced(seconds: float) -> str:
    return f"{seconds:,.0f}".replace(",", " ")


def _seed_text(seeds: Sequence[int]) -> str:
    return f"{seeds[0]}–{seeds[-1]}" if len(seeds) > 1 else str(seeds[0])


def pooled_rate(parts: Sequence[Mapping[str, Any]], legs: bool = False, wilson: bool = True):
    """The rate pooled over `parts` (eval.json's `pooled`, or shield.json rows alike): of
    episodes, or with `legs` of legs, with its 95 % Wilson interval."""
    wins, total = ("legs_reached", "legs_attempted") if legs else ("successes", "episodes")
    k, n = sum(p[wins] for p in parts), sum(p[total] for p in parts)
    if not wilson:
        return f"{k / n:.3f}"
    low, high = wilson_interval(k, n)
    return f"{k / n:.3f} [{low:.3f}, {high:.3f}]"


def _bold(cell: str, bold: bool) -> str:
    return f"**{cell}**" if bold and cell != DASH else cell


def _rates(parts: Sequence[Mapping[str, Any] | None], spec, bold: bool) -> list[str]:
    """One cell per (legs, wilson) of `spec`, pooled over `parts`; all — if one is missing."""
    if any(p is None for p in parts):
        return [DASH] * len(spec)
    return [_bold(pooled_rate(parts, legs, wilson), bold) for legs, wilson in spec]


def _collisions(classes: Sequence[Mapping[str, int]], kinds=COLLISION_KINDS) -> str:
    return " / ".join(str(sum(c[k] for c in classes)) for k in kinds)


def levers_row(out: Path, arm: str, training: str, walls: Mapping[str, str]) -> str:
    """One arm's row over its run folders `walls` (their eval.json) in `out`."""
    evals = {key: files.read_json(out, key) for key in walls}
    missing = [key for key, e in evals.items() if e is None]
    if missing:
        raise FileNotFoundError(f"{out}: no eval.json of {', '.join(missing)}")
    runs = list(evals.values())
    seeds = [len(e["seeds"]) for e in runs if "seeds" in e]
    goals = [section(e, "random_goals", "pooled") for e in runs]
    bold = any(key in LEVERS_BOLD for key in walls)
    wall = "; ".join(
        text.format(s=_spaced(e["train_wall_s"]), n=len(e["seeds"]), seeds=_seed_text(e["seeds"]))
        for text, e in zip(walls.values(), runs, strict=True)
        if text
    )
    cells = [
        arm,
        training,
        str(sum(seeds)) if seeds else DASH,
        *_rates([e["pooled"] for e in runs], ((False, True), (True, True)), bold),
        *_rates(goals, ((False, True), (True, False)), bold),
        _collisions([e["collision_classes"] for e in runs]),
        wall or DASH,
    ]
    return "| " + " | ".join(cells) + " |"


def levers_table(out: Path, opts: Options) -> list[str]:
    return [LEVERS_HEAD, "|" + "---|" * 9, *(levers_row(out, *spec) for spec in LEVERS)]


# The failures: column head -> (the failures' markdown in --out, the run it replayed).
FAILURE_COLUMNS = {
    "before_400k on E2": ("failures/before_400k_e2.md", "levers/before_400k"),
    "before_400k on e2-static": ("failures/before_400k_e2-static.md", "levers/before_400k"),
    "scale_3m2 on E2": ("failures/scale_3m2_e2.md", "levers/scale_3m2"),
}
# Row text -> `experiments.failures.summarise`'s key.
FAILURE_ROWS = {
    "a mover, not a wall, nearest at the collision": "mover_nearest_at_crash",
    "the mover was in the sensor fan in the last 3 steps": "mover_in_fan_last_3",
    "the robot turned in the last 3 steps": "turned_in_last_3",
    "it turned toward the side where the mover was": "turned_toward_mover_last_3",
    "an escape existed 3 steps before the collision": "escape_3_steps_before",
    "… 2 steps before": "escape_2_steps_before",
    "… at the last step": "escape_at_last_step",
    "the robot took a non-escape while an escape existed (last 3 steps)": (
        "took_unsafe_with_escape_last_3"
    ),
}


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def _step(cells: Sequence[str], actions: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """One row of a failure's step table back as `experiments.failures.describe_step`'s
    dict (to the table's precision)."""
    _, beam, mover, _, action, planner, escapes = cells
    seen = None
    if mover:
        where, fan = mover.split(" (")
        surface, bearing = where.split(" @ ")
        seen = {"surface_m": float(surface), "bearing_deg": float(bearing), "in_fan": fan == "yes)"}
    turn = actions[action]["omega"]
    return {
        "nearest_beam_m": float(beam.split(" @ ")[0]),
        "mover": seen,
        "action": actions[action]["index"],
        "turn": (turn > 0) - (turn < 0),
        "planner": actions[planner]["index"],
        "escapes": [] if escapes == "none" else [actions[a]["index"] for a in escapes.split(", ")],
    }


def read_failures(path: Path, actions: Mapping[str, Mapping[str, Any]]):
    """(its summary lines as {key: value}, its failures as `summarise` takes them) of one
    `experiments.failures` markdown; `actions`: the run's actions by name."""
    summary: dict[str, float] = {}
    failures: list[dict[str, Any]] = []
    for line in path.read_text().splitlines():
        if line.startswith("## episode"):
            failures.append({"steps": []})
        elif line.startswith("| ") and not line.startswith(("| what", "| t |")):
            cells = _cells(line)
            if failures:
                failures[-1]["steps"].append(_step(cells, actions))
            else:
                summary[cells[0]] = float(cells[1])
    return summary, failures


def failure_shares(out: Path, md: str, run: str) -> dict[str, Any]:
    """What the failures in `out / md` (replayed from `run`) share: the file's summary
    lines, as the tool wrote them, and the shares they lack, by the tool's `summarise`
    of its step tables (`mover_nearest_at_crash` compares two distances within rounding
    of each other, so it is read, never recomputed)."""
    from experiments.export import action_spec, run_robot
    from experiments.failures import summarise

    robot = run_robot(files.read_json(out, run, "config.json"))
    actions = {a["name"]: a for a in action_spec(robot)}
    lines, failures = read_failures(out / md, actions)
    return {**summarise(failures), **lines}


def failures_table(out: Path, opts: Options) -> list[str]:
    shares = {head: failure_shares(out, *where) for head, where in FAILURE_COLUMNS.items()}
    counts = {s["failures"] for s in shares.values()}
    what = f"the {counts.pop()} failures" if len(counts) == 1 else "the failures"
    lines = [f"| share of {what} | {' | '.join(shares)} |", "|---|" + "---|" * len(shares)]
    for text, key in FAILURE_ROWS.items():
        lines.append(f"| {text} | " + " | ".join(f"{s[key]:.2f}" for s in shares.values()) + " |")
    return lines


# The safety layer: the runs pooled (today's default's 3 seeds), then per row its text
# and the layer's setting, (track, obstacle speed m/s), None for the policy alone.
SAFETY_RUNS = ("levers/default_12m8_lrend", "levers/default_12m8_lrend_seed2")
SAFETY_ROWS: tuple[tuple[str, tuple[bool, float] | None], ...] = (
    ("learned only", None),
    ("one scan, obstacle speed 0", (False, 0.0)),
    ("one scan, obstacle speed 0.4 m/s", (False, 0.4)),
    ("tracking, speeds capped at 0 (a standing world, allowance 0.1 m/s)", (True, 0.0)),
    ("**tracking, speeds capped at 0.4 m/s**", (True, 0.4)),
)
SAFETY_BOLD = ((True, 0.4),)


def shield_row(rows: Sequence[Mapping[str, Any]], setting: tuple[bool, float] | None):
    """The one row of a shield.json section with the layer's `setting`."""
    found = [
        r
        for r in rows
        if (r["shield"] is None and setting is None)
        or (r["shield"] and setting == (r["shield"]["track"], r["shield"]["obstacle_speed"]))
    ]
    if len(found) != 1:
        raise ValueError(f"{len(found)} rows of the safety layer's setting {setting}, not 1")
    return found[0]


def _percent(share: float) -> str:
    return f"{100 * share:.1f} %" if share < 0.1 else f"{100 * share:.0f} %"


# The same table over the 25.6M-step runs (`default_25m6_upi1`, the stop action): the
# tracking layer alone, the setting the table above chose. Today's default's own runs
# have no checkpoints left to evaluate.
SAFETY_SCALE_RUNS = (
    "levers/default_25m6_upi1_seed0",
    "levers/default_25m6_upi1_seed1",
    "levers/default_25m6_upi1_seed2",
)
SAFETY_SCALE_ROWS = (SAFETY_ROWS[0], SAFETY_ROWS[-1])


def safety_table(out: Path, opts: Options) -> list[str]:
    return safety_lines(out, SAFETY_RUNS, SAFETY_ROWS)


def safety_scale_table(out: Path, opts: Options) -> list[str]:
    return safety_lines(out, SAFETY_SCALE_RUNS, SAFETY_SCALE_ROWS)


def arm_name(runs: Sequence[str]) -> str:
    """The name of an arm whose runs are its folders (`levers/x`, `levers/x_seed3`) or
    one folder per seed (`levers/x_seed0`, `levers/x_seed1`, ...): `x`."""
    names = [Path(key).name for key in runs]
    stems = {re.sub(r"_seed\d+$", "", name) for name in names}
    return stems.pop() if len(stems) == 1 else names[0]


def safety_lines(out: Path, runs: Sequence[str], rows) -> list[str]:
    """The safety layer's rows (`rows`: text, setting) over the pooled `runs`."""
    shields = [json.loads(files.find(out, key, "shield.json").read_text()) for key in runs]
    seeds = [len(files.read_json(out, key)["seeds"]) for key in runs]
    lines = [
        f"| `{arm_name(runs)}`, {sum(seeds)} seeds | tour [95 %] | per leg "
        "| 7 random goals [95 %] | per leg | tour collisions static / mover seen "
        "| steps overridden (mean over seeds) |",
        "|---|---|---|---|---|---|---|",
    ]
    for text, setting in rows:
        tours = [shield_row(s["main"], setting) for s in shields]
        goals = [shield_row(s["random_goals"], setting) for s in shields]
        spec = ((False, True), (True, False))
        bold = setting in SAFETY_BOLD
        overridden = DASH
        if setting is not None:
            share = sum(n * r["override_share"] for n, r in zip(seeds, tours, strict=True))
            overridden = _percent(share / sum(seeds))
        cells = [
            text,
            *_rates(tours, spec, bold),
            *_rates(goals, spec, bold),
            _collisions([r["collisions"] for r in tours], COLLISION_KINDS[:2]),
            overridden,
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _none(out: Path, opts: Options) -> list[Run]:
    return []


def _tabulated(name: str, help_text: str, table) -> Target:
    # seeds: today's default's 3 (each row's own seeds come from its runs).
    return Target(name, help_text, 3, {"": Part(_none, table)})


E2_LEVERS = _tabulated("e2-levers", "E2's levers side by side (committed runs)", levers_table)
E2_FAILURES = _tabulated(
    "e2-failures", "what E2's failures have in common (committed replays)", failures_table
)
E2_SAFETY = _tabulated(
    "e2-safety",
    "E2's five-action default under the sensor-only safety layer (committed runs)",
    safety_table,
)
E2_SAFETY_SCALE = _tabulated(
    "e2-safety-scale",
    "E2 at 25.6M steps under the tracking safety layer (committed runs)",
    safety_scale_table,
)
