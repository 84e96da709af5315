"""The tables of RESULTS.md beyond the paper's: E1's main job as a user runs it, the
configuration searches of E1 and grid30, grid30's path-length levers, and E2's robot
options.

Their runs are one seed per command (`--seed k`), timed end to end, as a user's
command is; a folder's `flags` (paper.json) are added to every run, which is how one
table form serves the main job and the stop-rule variants it was compared with.
"""

from __future__ import annotations

from pathlib import Path

from experiments.paper import files, grid_tables, scene_tables
from experiments.paper.launch import Run
from experiments.paper.targets import Options, Part, Target
from experiments.search_table import pooled_success


def _seeded(module: str, key: str, seed: int, args: tuple[str, ...], opts: Options) -> Run:
    args = ("--seed", str(seed), "--reward", opts.reward, *args, *opts.flags)
    return Run(key, module, args, timed=True)


E1_MAIN = Target(
    "e1-main",
    "E1 on its defaults, one command per seed, as a user runs it",
    6,
    {
        "": Part(
            lambda out, opts: [
                _seeded("experiments.e1", f"seed{k}", k, (), opts) for k in range(opts.seeds)
            ],
            lambda out, opts: scene_tables.main_job(out, [f"seed{k}" for k in range(opts.seeds)]),
        )
    },
)

# name -> the flags it adds to `python -m experiments.e1 --seed k`. `base` is E1's learner
# before the search (16 envs, 4 updates per iteration, batch 64, learning rate 5e-4);
# `u2` is E1's default since.
E1_CONFIGS = {
    "base": "--updates-per-iteration 4",
    "u2": "--updates-per-iteration 2",
    "u2b128": "--updates-per-iteration 2 --batch-size 128",
    "lr1e3": "--learning-rate 1e-3",
    "u2lr1e3": "--updates-per-iteration 2 --learning-rate 1e-3",
    "u1b256": "--updates-per-iteration 1 --batch-size 256",
    "n32b128": "--num-envs 32 --batch-size 128 --eval-every 3",
    "n64b256": "--num-envs 64 --batch-size 256 --eval-every 1",
    "u1": "--updates-per-iteration 1",
    "u2e3": "--updates-per-iteration 2 --eval-every 3",
    "n32u4": "--num-envs 32 --updates-per-iteration 4 --eval-every 3",
}
E1_SEARCH_HEAD = (
    "| configuration | samples / env step | stopped | env steps | training s "
    "| end to end s | random goals | tour, start jitter | tour, σ = 0.05 m |"
)


def _e1_search_runs(out: Path, opts: Options) -> list[Run]:
    return [
        _seeded("experiments.e1", f"{name}_s{k}", k, tuple(flags.split()), opts)
        for name, flags in E1_CONFIGS.items()
        for k in range(opts.seeds)
    ]


def _e1_search_table(out: Path, opts: Options) -> list[str]:
    lines = [E1_SEARCH_HEAD, "|" + "---|" * 9]
    for name, flags in E1_CONFIGS.items():
        runs = grid_tables.search_runs(out, name, opts.seeds)
        if runs.evals:
            lines.append(grid_tables.e1_search_row(runs, name, flags))
    return lines


E1_SEARCH = Target(
    "e1-search",
    "E1's fastest configuration to its stop rule",
    3,
    {"": Part(_e1_search_runs, _e1_search_table)},
)

# Two stop rules: (A) the map-start batch reaches the target and >= 90 % of the random
# starts do, (B) the same with the map-start batch under range noise, >= 90 % of each.
GRID_RULES = {
    "A": "--eval-batch 32 --stop-when success=1.0,goals_success=0.9,consecutive=2",
    "B": "--eval-batch 32 --eval-noise 0.05 "
    "--stop-when success=0.9,goals_success=0.9,consecutive=2",
}
# name -> the flags it adds to `python -m experiments.grid --size 30 --seed k RULE`; the
# names ending in `_n05` run under rule B, the others under rule A. --eval-every scales
# with --num-envs so that the rule looks about as often in env steps.
GRID_CONFIGS = {
    "base": "--eval-every 5",
    "u2": "--eval-every 5 --updates-per-iteration 2",
    "n32u4": "--eval-every 3 --num-envs 32",
    "lr1e3": "--eval-every 5 --learning-rate 1e-3",
    "u1": "--eval-every 5 --updates-per-iteration 1",
    "u2b128": "--eval-every 5 --updates-per-iteration 2 --batch-size 128",
    "base_n05": "--eval-every 5",
    "u2_n05": "--eval-every 5 --updates-per-iteration 2",
    "n32u4_n05": "--eval-every 3 --num-envs 32",
    "u1_n05": "--eval-every 5 --updates-per-iteration 1",
}
GRID_SEARCH_HEAD = (
    "| rule | configuration | samples / env step | stopped | env steps | training s "
    "| end to end s | reach | SPL | σ = 0.05 m success | random pairs success |"
)


def _rule(name: str) -> str:
    return "B" if name.endswith("_n05") else "A"


def _grid_search_runs(out: Path, opts: Options) -> list[Run]:
    return [
        _seeded(
            "experiments.grid",
            f"{name}_s{k}",
            k,
            ("--size", "30", *flags.split(), *GRID_RULES[_rule(name)].split()),
            opts,
        )
        for name, flags in GRID_CONFIGS.items()
        for k in range(opts.seeds)
    ]


def _grid_search_table(out: Path, opts: Options) -> list[str]:
    lines = [f"- rule {rule}: `{text}`" for rule, text in GRID_RULES.items()]
    lines += ["", GRID_SEARCH_HEAD, "|" + "---|" * 11]
    for name, flags in GRID_CONFIGS.items():
        runs = grid_tables.search_runs(out, name, opts.seeds)
        if runs.evals:
            lines.append(grid_tables.grid_search_row(runs, _rule(name), name, flags))
    return lines


GRID30_SEARCH = Target(
    "grid30-search",
    "grid30's fastest configuration to a stop rule",
    3,
    {"": Part(_grid_search_runs, _grid_search_table)},
)

# key, scene (its movers), frames, control interval (s), sensors, the command's options
E2_ROWS = (
    ("paper", "e2: 2 bouncing at 0.4 m/s", 1, 1.0, "5 front (paper)", "--rays 5"),
    ("frames2", "e2", 2, 1.0, "5 front", "--rays 5 --range-frames 2"),
    ("frames4", "e2", 4, 1.0, "5 front", "--rays 5 --range-frames 4"),
    ("dt05", "e2", 1, 0.5, "5 front", "--rays 5 --action-duration 0.5"),
    ("dt025", "e2", 1, 0.25, "5 front", "--rays 5 --action-duration 0.25"),
    ("rays9", "e2", 1, 1.0, "9 front", "--rays 9"),
    ("17rays", "e2", 1, 1.0, "17 front (E2's default now)", ""),
    ("rays33", "e2", 1, 1.0, "33 front", "--rays 33"),
    ("17rays_f2", "e2", 2, 1.0, "17 front", "--range-frames 2"),
    ("fan360", "e2", 1, 1.0, "16 over 360°", "--rays 16 --fan 360"),
    ("combo", "e2", 4, 0.5, "17 front", "--range-frames 4 --action-duration 0.5"),
    ("stop", "e2", 1, 1.0, "5 front, + stop action", "--rays 5 --action-set paper-stop"),
    ("crowd6", "e2, trained among 6", 1, 1.0, "5 front", "--rays 5 --train-movers 6"),
    ("static", "e2-static: standing still", 1, 1.0, "5 front", "--rays 5 --env e2-static"),
    ("speed01", "e2 at 0.1 m/s", 1, 1.0, "5 front", "--rays 5 --mover-speed 0.1"),
    ("speed02", "e2 at 0.2 m/s", 1, 1.0, "5 front", "--rays 5 --mover-speed 0.2"),
    ("patrol", "e2-patrol: 3 m segments at 0.2 m/s", 1, 1.0, "5 front", "--rays 5 --env e2-patrol"),
)


def _e2_ablation_runs(out: Path, opts: Options) -> list[Run]:
    common = ("--seeds", str(opts.seeds), "--reward", opts.reward, *opts.flags)
    return [Run(row[0], "experiments.e2", (*common, *row[5].split())) for row in E2_ROWS]


E2_ABLATION = Target(
    "e2-ablation",
    "E2's robot options and movers, NDDQN",
    4,
    {
        "": Part(
            _e2_ablation_runs,
            lambda out, opts: scene_tables.ablation_table(out, E2_ROWS, opts.seeds),
        )
    },
)

# grid30's long paths: the levers tried on `python -m experiments.grid --size 30` (its
# defaults: stop rule B, 2 updates per iteration), name -> the flags each adds; every
# configuration is one command of `--seeds N` seeds.
GRID30_PATH_LEVERS = {
    "base": "",
    "rays17": "--rays 17",
    "gamma99": "--gamma 0.99",
    "plan25": "--plan-starts 0.25",
    "lrend": "--learning-rate-end 5e-5",
    "pose": "--observe-pose",
}
GRID30_PATHS_HEAD = (
    "| configuration | env steps per seed | reach | length ÷ drivable, reaching seeds "
    "| SPL (drivable) | SPL (A*) | σ = 0.05 m success | random pairs success |"
)


def _grid30_path_runs(out: Path, opts: Options) -> list[Run]:
    common = ("--size", "30", "--seeds", str(opts.seeds), "--reward", opts.reward, *opts.flags)
    return [
        Run(name, "experiments.grid", (*common, *flags.split()), timed=True)
        for name, flags in GRID30_PATH_LEVERS.items()
    ]


def grid30_paths_row(e: dict, name: str, flags: str) -> str:
    """One configuration's row from its eval.json `e` (every seed of one command)."""
    per = e["per_seed"]
    reached = [m for m in per if m["success_rate"] > 0.5]
    ratios = [m["length_ratio_drivable"] for m in reached]
    noise = scene_tables.section(e, "robustness", "noise_0.05")
    pairs = scene_tables.section(e, "random_pairs")
    cells = [
        f"`{name}` {flags}".strip(),
        f"{e['train_env_steps'] // 1000}k",
        f"{len(reached)}/{len(per)}",
        (f"{sum(ratios) / len(ratios):.2f} ({min(ratios):.2f}–{max(ratios):.2f})"
         if ratios else scene_tables.MISSING),
        f"{sum(m['spl_drivable'] for m in per) / len(per):.3f}",
        f"{sum(m['spl'] for m in per) / len(per):.3f}",
        pooled_success([noise]) if noise else scene_tables.MISSING,
        pooled_success([pairs]) if pairs else scene_tables.MISSING,
    ]  # fmt: skip
    return "| " + " | ".join(cells) + " |"


def _grid30_paths_table(out: Path, opts: Options) -> list[str]:
    lines = [GRID30_PATHS_HEAD, "|" + "---|" * 8]
    for name, flags in GRID30_PATH_LEVERS.items():
        e = files.read_json(out, name)
        if e is not None:
            lines.append(grid30_paths_row(e, name, flags))
    return lines


GRID30_PATHS = Target(
    "grid30-paths",
    "grid30's greedy path lengths under the levers tried on them",
    3,
    {"": Part(_grid30_path_runs, _grid30_paths_table)},
)

# The grid maps on their defaults (every size stops on its rule now) and trained on
# random start/target pairs (`--train-task random-pairs`): name -> the command's options,
# one command of `--seeds N` seeds each.
GRID_TASKS = {
    "grid10": "--size 10",
    "grid20": "--size 20",
    "grid10_pairs": "--size 10 --train-task random-pairs",
    "grid20_pairs": "--size 20 --train-task random-pairs",
    "grid30_pairs": "--size 30 --train-task random-pairs",
}
GRID_TASKS_HEAD = (
    "| `python -m experiments.grid` | stopped | env steps per seed | end to end s | reach "
    "| SPL (A*) | SPL (drivable) | σ = 0.05 m success | random pairs success [95 %] |"
)


def _grid_task_runs(out: Path, opts: Options) -> list[Run]:
    common = ("--seeds", str(opts.seeds), "--reward", opts.reward, *opts.flags)
    return [
        Run(name, "experiments.grid", (*flags.split(), *common), timed=True)
        for name, flags in GRID_TASKS.items()
    ]


def grid_task_row(out: Path, name: str, flags: str) -> str | None:
    e = files.read_json(out, name)
    if e is None:
        return None
    per = e["per_seed"]
    noise = scene_tables.section(e, "robustness", "noise_0.05")
    pairs = scene_tables.section(e, "random_pairs")
    seconds = files.find(out, name, "time.txt")
    if pairs is not None:
        low, high = pairs["pooled"]["success_wilson95"]
        pair_cell = f"{pooled_success([pairs])} [{low:.3f}, {high:.3f}]"
    else:
        pair_cell = scene_tables.MISSING
    cells = [
        f"`{flags}`",
        "yes" if e.get("stopped_by") == "greedy_stop" else "no: the budget",
        f"{e['train_env_steps'] // 1000}k",
        f"{float(seconds.read_text()):.0f}" if seconds else scene_tables.MISSING,
        f"{sum(m['success_rate'] > 0.5 for m in per)}/{len(per)}",
        f"{sum(m['spl'] for m in per) / len(per):.3f}",
        f"{sum(m.get('spl_drivable', 0.0) for m in per) / len(per):.3f}",
        pooled_success([noise]) if noise else scene_tables.MISSING,
        pair_cell,
    ]
    return "| " + " | ".join(cells) + " |"


GRID_TASKS_TARGET = Target(
    "grid-tasks",
    "the grid maps on their stop rules, and trained on random start/target pairs",
    3,
    {
        "": Part(
            _grid_task_runs,
            lambda out, opts: [
                GRID_TASKS_HEAD,
                "|" + "---|" * 9,
                *(r for n, f in GRID_TASKS.items() if (r := grid_task_row(out, n, f))),
            ],
        )
    },
)
