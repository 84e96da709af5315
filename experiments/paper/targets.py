"""The paper's tables, each as the runs it needs and the markdown it is written as.

A `Target` has parts (Table 5 has a grid10 and an E1 study, with the page's words
between them); each part is a list of `launch.Run` and a function from the `--out`
folder to the table's lines. `--quick` keeps the smallest part's first run per table
(one algorithm, one seed, the CLIs' own `--quick` budget): a smoke test of the whole
path from the CLIs to the markdown, not a result.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

from experiments.paper import grid_tables, scene_tables, study_tables
from experiments.paper.launch import Run

ALGOS = tuple(grid_tables.ALGOS)
PAPER_ROBOT = ("--rays", "5")
# The paper's Table 4 learner: the whole budget, the DQN family at 4 updates per iteration.
WHOLE_BUDGET = ("--stop-when", "none")
TABLE4_LEARNER = ("--updates-per-iteration", "4")


@dataclasses.dataclass(frozen=True)
class Options:
    seeds: int
    reward: str = "shaped"
    quick: bool = False
    flags: tuple[str, ...] = ()  # added to every run (recorded in paper.json)
    thresholds: Mapping[str, float] = dataclasses.field(default_factory=dict)
    # Where generalise finds the trained policies it evaluates: {"e1": DIR, ...}.
    sources: Mapping[str, Path] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class Part:
    runs: Callable[[Path, Options], list[Run]]
    table: Callable[[Path, Options], list[str]]


@dataclasses.dataclass(frozen=True)
class Target:
    name: str
    help: str
    seeds: int
    parts: Mapping[str, Part]
    quick_part: str = ""  # the part whose first run `--quick` makes (default: the first)


def _common(opts: Options) -> tuple[str, ...]:
    return ("--seeds", str(opts.seeds), "--reward", opts.reward, *opts.flags)


def _algos(opts: Options) -> tuple[str, ...]:
    return ALGOS[:1] if opts.quick else ALGOS


def _learner(algo: str) -> tuple[str, ...]:
    return () if algo == "ppo" else TABLE4_LEARNER


# Table 3 ---------------------------------------------------------------------------


def _grid_run(size: int, algo: str, opts: Options) -> Run:
    # Table 3 is the grids' whole budget at 4 updates per iteration (the rows as made),
    # whatever stop rule and learner `experiments.grid` defaults to for a size.
    args = ("--size", str(size), "--algo", algo, *WHOLE_BUDGET, *_learner(algo), *_common(opts))
    return Run(f"grid{size}/{algo}", "experiments.grid", args)


def _table3_runs(out: Path, opts: Options) -> list[Run]:
    sizes = (10,) if opts.quick else (10, 20, 30)
    return [_grid_run(n, a, opts) for n in sizes for a in _algos(opts)]


TABLE3 = Target(
    "table3",
    "the grid maps: NDDQN, DQN, PPO on 10×10, 20×20, 30×30",
    6,
    {"": Part(_table3_runs, lambda out, opts: grid_tables.table3(out, (10, 20, 30)))},
)

# Table 4 (E1 and E2) and E1 with 17 rays -------------------------------------------


def _scene_run(env: str, key: str, algo: str, opts: Options, extra: Sequence[str]) -> Run:
    args = ("--algo", algo, *_common(opts), *extra)
    return Run(key, f"experiments.{env}", args)


def _e1_run(key: str, algo: str, opts: Options, rays: str = "5") -> Run:
    extra = ("--rays", rays, *WHOLE_BUDGET, *_learner(algo))
    return _scene_run("e1", key, algo, opts, extra)


def _columns(folder: str) -> dict[str, str]:
    return {label: f"{folder}/{algo}" for algo, label in grid_tables.ALGOS.items()}


TABLE4 = Target(
    "table4",
    "E1: NDDQN, DQN, PPO with the paper's robot, the whole budget",
    6,
    {
        "": Part(
            lambda out, opts: [_e1_run(f"e1/{a}", a, opts) for a in _algos(opts)],
            lambda out, opts: scene_tables.algorithm_table(out, _columns("e1")),
        )
    },
)

RAYS_COLUMNS = {
    "5 front rays (the paper's; Table 4 above)": "e1/nddqn",
    "17 front rays": "e1_17rays/nddqn",
}
E1_RAYS = Target(
    "e1-rays",
    "E1 NDDQN with the paper's 5 front rays against 17, the whole budget",
    6,
    {
        "": Part(
            lambda out, opts: (
                [_e1_run("e1/nddqn", "nddqn", opts)]
                + ([] if opts.quick else [_e1_run("e1_17rays/nddqn", "nddqn", opts, "17")])
            ),
            lambda out, opts: scene_tables.algorithm_table(out, RAYS_COLUMNS),
        )
    },
)


def _e2_part(folder: str, extra: tuple[str, ...]) -> Part:
    return Part(
        lambda out, opts: [_scene_run("e2", f"{folder}/{a}", a, opts, extra) for a in _algos(opts)],
        lambda out, opts: scene_tables.algorithm_table(out, _columns(folder)),
    )


E2 = Target(
    "e2",
    "E2: NDDQN, DQN, PPO among two moving capsules (the paper's robot; 17 rays)",
    6,
    {"e2": _e2_part("e2", PAPER_ROBOT), "e2_17rays": _e2_part("e2_17rays", ())},
)

# Table 5 ---------------------------------------------------------------------------


def _study_part(env: str, extra: tuple[str, ...]) -> Part:
    key = f"{env}_ablation"

    def runs(out: Path, opts: Options) -> list[Run]:
        smoke = ("--configs", "nddqn") if opts.quick else ()
        args = ("--env", env, *_common(opts), *extra, *smoke)
        return [Run(key, "experiments.ablation", args, done="ablation.csv")]

    def table(out: Path, opts: Options) -> list[str]:
        if not (out / key / "ablation.csv").is_file():
            return ["(no runs yet)"]
        return study_tables.table5(out, key, env.startswith("grid"), opts.thresholds.get(key))

    return Part(runs, table)


TABLE5 = Target(
    "table5",
    "the ablation (NDDQN, −N-step, −PER, −DQL, DQN) on grid10 and E1",
    10,
    {
        "grid10": _study_part("grid10", ()),
        "e1": _study_part("e1", ("--total-steps", "400000")),
    },
)


# Generalisation ----------------------------------------------------------------------

SCENE_TRAINED = {
    "e1": "E1 (fixed boxes)",
    "e2": "E2 (E1 + 2 movers)",
    "e2-train6": "E2 among 6 movers (`--train-movers 6`)",
    "scene-random": "scene-random, 5 rays (the paper's robot)",
    "scene-random-17rays": "scene-random, 17 rays (today's default)",
}
# Probes run for NDDQN only: their other algorithms are not rows.
NDDQN_ONLY = {"e2-train6"}
SCENE_SECTIONS = ("e1_tour", "e2_tour", "held_out")
GRID_SECTIONS = ("fixed_map", "held_out")
SCENE_HEAD = (
    "| trained on | algorithm | seeds | E1 tour | E2 tour | held-out layouts, random pairs "
    "| held-out SPL |"
)
GRID_HEAD = (
    "| trained on | algorithm | seeds | the committed map | held-out pool, random pairs "
    "| held-out SPL |"
)


def _policy(group: str, key: str, out: Path, opts: Options, make: Run):
    """(the run directory of a policy to evaluate, the run that trains it or None).

    A policy comes from `opts.sources[group]` (another table's folder, under `all`)
    when given, else from this table's own `policies/` folder, trained here."""
    if group in opts.sources:
        return opts.sources[group] / key, None
    return out / "policies" / key, dataclasses.replace(make, key=f"policies/{key}")


def _evaluate(key: str, policy: Path, source: Run | None) -> list[Run]:
    evaluation = Run(key, "experiments.generalise", ("--policy-from", str(policy)), resumable=False)
    if source is None:
        return [evaluation]
    return [dataclasses.replace(source, needed_for=(key,)), evaluation]


def _scene_generalise_runs(out: Path, opts: Options) -> list[Run]:
    runs: list[Run] = []
    for algo in _algos(opts):
        pool = ("--algo", algo, *_common(opts))
        runs.append(Run(f"scene-random_{algo}", "experiments.generalise", (*pool, *PAPER_ROBOT)))
        runs.append(Run(f"scene-random-17rays_{algo}", "experiments.generalise", pool))
        e1 = _policy("e1", f"e1/{algo}", out, opts, _e1_run("", algo, opts))
        e2 = _policy("e2", f"e2/{algo}", out, opts, _scene_run("e2", "", algo, opts, PAPER_ROBOT))
        runs += _evaluate(f"e1_{algo}", *e1) + _evaluate(f"e2_{algo}", *e2)
    crowd = Run(
        "",
        "experiments.e2",
        ("--algo", "nddqn", *_common(opts), *PAPER_ROBOT, "--train-movers", "6"),
    )
    runs += _evaluate(
        "e2-train6_nddqn",
        out / "policies" / "e2-train6",
        dataclasses.replace(crowd, key="policies/e2-train6"),
    )
    return runs


def _grid_generalise_runs(out: Path, opts: Options) -> list[Run]:
    runs: list[Run] = []
    for size in (10,) if opts.quick else (10, 20, 30):
        for algo in _algos(opts):
            pool = ("--env", f"grid{size}-random", "--algo", algo, *_common(opts))
            runs.append(Run(f"grid{size}-random_{algo}", "experiments.generalise", pool))
            fixed = _policy("grid", f"grid{size}/{algo}", out, opts, _grid_run(size, algo, opts))
            runs += _evaluate(f"grid{size}_{algo}", *fixed)
    return runs


def _scene_generalise_table(out: Path, opts: Options) -> list[str]:
    rows = [
        study_tables.generalise_row(out, f"{trained}_{algo}", name, algo, SCENE_SECTIONS)
        for trained, name in SCENE_TRAINED.items()
        for algo in (("nddqn",) if trained in NDDQN_ONLY else ALGOS)
    ]
    return [SCENE_HEAD, "|" + "---|" * 7, *rows]


def _grid_generalise_table(out: Path, opts: Options) -> list[str]:
    rows = []
    for size in (10, 20, 30):
        for trained, name in (
            (f"grid{size}", f"grid{size} (the committed map)"),
            (f"grid{size}-random", f"grid{size}-random pool"),
        ):
            rows += [
                study_tables.generalise_row(out, f"{trained}_{a}", name, a, GRID_SECTIONS)
                for a in ALGOS
            ]
    return [GRID_HEAD, "|" + "---|" * 6, *rows]


GENERALISE = Target(
    "generalise",
    "trained on one scene or map, or on a pool; evaluated on held-out layouts",
    6,
    {
        "scenes": Part(_scene_generalise_runs, _scene_generalise_table),
        "grids": Part(_grid_generalise_runs, _grid_generalise_table),
    },
    quick_part="grids",
)


def all_runs(target: Target, out: Path, opts: Options, parts: Sequence[str]) -> list[Run]:
    """The runs of `parts`; under --quick, the first run of the quick part (or of the first)."""
    if opts.quick:
        name = target.quick_part if target.quick_part in parts else parts[0]
        return target.parts[name].runs(out, opts)[:1]
    runs: list[Run] = []
    for name in parts:
        runs += target.parts[name].runs(out, opts)
    return runs


def keys_of(runs: Sequence[Run]) -> list[str]:
    return [r.key for r in runs]
