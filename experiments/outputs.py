"""Reading finished runs back: find run directories, load their files, curves over seeds.

What the notebooks (`notebooks/*.ipynb`) share. Host-side numpy, the standard library
and `nddqn_jax.presets` only (no pandas, no JAX): nothing here trains or evaluates. A
*run directory* is one that holds a `config.json`, as `python -m experiments.grid|e1|e2
--out DIR` writes it (see `experiments/common.py`); runs live under `runs/<experiment>/<time>/`.

Where a notebook takes its runs from, first match wins:
1. the value in its top cell (a run directory, a parent of several, or a glob);
2. the environment variable `NDDQN_RUN_DIR` (same forms);
3. the newest run under `runs/` of the repository (by the time its config was written).
A place that holds no run raises `RunNotFoundError` (a `FileNotFoundError`) that
names the place and the command that makes a run.

*Pooling*: seeds of several runs are pooled into one curve or table row only when the
runs share env, algorithm (legacy names such as "-PER" count as today's "no-per"),
budget (`run.total_env_steps` of config.json), `--quick` and env overrides (`pool_key`);
`group_runs` splits any set of runs into such groups and labels each with what tells
it from the others ("NDDQN · grid20 · 300k steps"), smoke runs always marked "quick".

*Seed bands*: the seeds of one run are trained together, so their chunks line up;
curves of several runs (or seeds that stopped early) are aligned by chunk index and
padded with NaN. The band statistics and the plot of a band (`band`, `plot_band`) are
in `experiments.curves`.

*Steps to a return threshold* and *final return*: `experiments.stats`' definitions, the
same as the ablation runner's (first chunk whose 5-chunk moving mean return reaches
the threshold; episode-weighted mean return over the last 10 % of chunks); a seed that
never reaches the threshold counts as "not reached", never as the budget.
"""

from __future__ import annotations

import csv
import dataclasses
import glob
import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from envs.outcomes import NAMES as outcome_names
from envs.outcomes import Outcome
from experiments import stats
from experiments.curves import align, moving_average
from nddqn_jax import presets

ENV_VAR = "NDDQN_RUN_DIR"
FIG_ENV_VAR = "NDDQN_FIG_DIR"
REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_ROOT = REPO_ROOT / "runs"
OUTCOMES = outcome_names  # index = eval outcome code (envs.outcomes)
_HOW_TO = "make one with e.g. `python -m experiments.grid --quick`"


class RunNotFoundError(FileNotFoundError):
    """No run directory (one with a config.json) where one was asked for."""


# -- finding runs -----------------------------------------------------------------


def _is_run(path: Path) -> bool:
    return (path / "config.json").is_file()


def _runs_below(path: Path) -> list[Path]:
    """Run directories at or below `path`, not descending into a run's own folders."""
    if _is_run(path):
        return [path]
    found = []
    for config in path.rglob("config.json"):
        run = config.parent
        if not any(_is_run(parent) for parent in run.parents if path in parent.parents):
            found.append(run)
    return found


def _written_at(run: Path) -> float:
    return (run / "config.json").stat().st_mtime


def find_runs(spec: str | os.PathLike | Sequence[str | os.PathLike] | None = None) -> list[Path]:
    """All run directories named by `spec`, oldest first.

    `spec`: a run directory, a parent directory (every run below it), a glob pattern
    (`"runs/ablation/*"`), or a list of those. `None` reads `NDDQN_RUN_DIR` and, if it
    is unset or empty, means every run under the repository's `runs/`.
    Raises RunNotFoundError when nothing named holds a run.
    """
    if spec is None:
        spec = os.environ.get(ENV_VAR) or str(DEFAULT_ROOT)
    specs = [spec] if isinstance(spec, str | os.PathLike) else list(spec)
    if not specs:
        raise RunNotFoundError(f"no run directory given; {_HOW_TO}")
    runs: list[Path] = []
    for item in specs:
        text = os.fspath(item)
        matches = sorted(glob.glob(text)) if glob.has_magic(text) else [text]
        for match in matches:
            path = Path(match)
            if path.is_dir():
                runs.extend(_runs_below(path))
    unique = sorted({run.resolve() for run in runs}, key=lambda r: (_written_at(r), str(r)))
    if not unique:
        where = ", ".join(os.fspath(s) for s in specs)
        raise RunNotFoundError(
            f"no run found in {where} (a run directory holds config.json, metrics.csv, "
            f"eval.json ...); {_HOW_TO}, or set {ENV_VAR} to a run directory"
        )
    return unique


def resolve_run(spec: str | os.PathLike | Sequence[str | os.PathLike] | None = None) -> Path:
    """One run directory: `spec` itself if it is a run, else the newest run it names.

    Same `spec` forms and errors as `find_runs`.
    """
    return find_runs(spec)[-1]


# -- reading files ----------------------------------------------------------------


def _parse(value: str) -> float | str:
    if value == "":
        return math.nan
    try:
        return float(value)
    except ValueError:
        return value


def read_csv(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Columns of a CSV file: name -> [R] array (float64 where every cell is a number
    or empty, empty cells NaN; otherwise str). A header-only file gives [0] arrays."""
    path = Path(path)
    if not path.is_file():
        raise RunNotFoundError(f"{path} is missing: was the run finished?")
    with path.open(newline="") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None:
            raise ValueError(f"{path} is empty (no header)")
        rows = [row for row in reader if row]
    columns = {}
    for j, name in enumerate(header):
        cells = [_parse(row[j]) if j < len(row) else math.nan for row in rows]
        numeric = all(isinstance(c, float) for c in cells)
        columns[name] = np.array(cells, dtype=float if numeric else str)
    return columns


def _json_nan(tree):
    """JSON null -> NaN (eval.json writes NaN as null)."""
    if isinstance(tree, dict):
        return {k: _json_nan(v) for k, v in tree.items()}
    if isinstance(tree, list):
        return [_json_nan(v) for v in tree]
    return math.nan if tree is None else tree


@dataclasses.dataclass(frozen=True)
class Run:
    """A finished run directory; its files are read lazily, once each."""

    path: Path

    def __post_init__(self):
        if not _is_run(Path(self.path)):
            raise RunNotFoundError(f"{self.path} is not a run directory (no config.json)")
        object.__setattr__(self, "path", Path(self.path))

    @cached_property
    def config(self) -> dict[str, Any]:
        return json.loads((self.path / "config.json").read_text())

    @property
    def algo(self) -> str:
        return str(self.config.get("algo", "?"))

    @property
    def env_name(self) -> str:
        return str(self.config.get("env", "?"))

    @property
    def reward(self) -> str:
        """The reward preset it trained with; runs written before config.json recorded one
        trained with what is now the "progress" preset."""
        config = self.config
        overrides = config.get("env_overrides") or {}
        return str(overrides.get("reward") or config.get("reward") or "progress")

    @property
    def label(self) -> str:
        """`algo on env`, e.g. "nddqn on grid10"."""
        return f"{self.algo} on {self.env_name}"

    @cached_property
    def metrics(self) -> dict[str, np.ndarray]:
        """metrics.csv: one row per chunk and seed."""
        return read_csv(self.path / "metrics.csv")

    @cached_property
    def episodes(self) -> dict[str, np.ndarray]:
        """episodes.csv: one row per finished training episode."""
        return read_csv(self.path / "episodes.csv")

    @cached_property
    def greedy(self) -> dict[str, np.ndarray] | None:
        """greedy.csv (greedy evaluations during training), or None when the run has none."""
        path = self.path / "greedy.csv"
        return read_csv(path) if path.is_file() else None

    @cached_property
    def evaluation(self) -> dict[str, Any]:
        """eval.json, nulls read back as NaN (converged_at entries stay None)."""
        path = self.path / "eval.json"
        if not path.is_file():
            raise RunNotFoundError(f"{path} is missing: was the run evaluated?")
        data = json.loads(path.read_text())
        converged = data.get("converged_at")
        data = _json_nan(data)
        data["converged_at"] = converged
        return data

    @cached_property
    def eval_paths(self) -> dict[str, np.ndarray]:
        """eval_paths.npz: poses [S, T+1, N, 3] (NaN after an episode ends), outcome [S, N]."""
        path = self.path / "eval_paths.npz"
        if not path.is_file():
            raise RunNotFoundError(f"{path} is missing: was the run evaluated?")
        with np.load(path) as data:
            return {key: data[key] for key in data.files}

    @property
    def seeds(self) -> list[int]:
        """The seeds of the run, as metrics.csv numbers them."""
        return sorted({int(s) for s in self.metrics["seed"]})


def load_runs(spec=None) -> list[Run]:
    """`Run`s of every run directory `spec` names (see `find_runs`)."""
    return [Run(path) for path in find_runs(spec)]


def select_runs(spec=None, default: str | os.PathLike | None = None) -> list[Run]:
    """What a notebook's top cell names: `spec`, else `$NDDQN_RUN_DIR`, else a default.

    The default, without `default`: the newest run under the repository's `runs/`.
    With `default` (a directory such as `runs/ablation`): every run below the newest
    entry of that directory (one invocation of a runner that writes several runs).
    Raises RunNotFoundError with the places looked at when there is nothing to read.
    """
    if spec is None:
        spec = os.environ.get(ENV_VAR) or None
    if spec is not None:
        return load_runs(spec)
    if default is None:
        return [Run(resolve_run(str(DEFAULT_ROOT)))]
    parent = Path(default)
    parent = parent if parent.is_absolute() else REPO_ROOT / parent
    entries = [e for e in parent.iterdir() if e.is_dir()] if parent.is_dir() else []
    for entry in sorted(entries, key=lambda e: e.stat().st_mtime, reverse=True):
        runs = _runs_below(entry)
        if runs:
            return load_runs([str(r) for r in runs])
    raise RunNotFoundError(
        f"no run found in {parent} and {ENV_VAR} is not set; {_HOW_TO}, "
        f"or set {ENV_VAR} (or the notebook's top cell) to run directories or a glob"
    )


def describe(runs: Iterable[Run]) -> str:
    """A Markdown table of runs: directory, experiment, env, algo, seeds, env steps."""
    lines = [
        "| run | experiment | env | algo | seeds | env steps | quick |",
        "|---|---|---|---|---|---|---|",
    ]
    for run in runs:
        steps = run.metrics["env_steps"]
        last = int(np.nanmax(steps)) if steps.size else 0
        lines.append(
            f"| {run.path} | {run.config.get('experiment', '?')} | {run.env_name} | {run.algo} "
            f"| {len(run.seeds)} | {last} | {bool(run.config.get('quick', False))} |"
        )
    return "\n".join(lines) + "\n"


def display_name(algo: str) -> str:
    """The paper's label of an algorithm ("nddqn" -> "NDDQN", "no-per" -> "−PER").

    Runs written under the legacy names ("-N-step", "-PER", "-DQL") get the same labels
    (`nddqn_jax.presets.label`); an unknown name is returned unchanged."""
    return presets.label(algo)


# The paper's colours (as envs.render.PAPER_COLOURS) and fixed ones for the ablations, so
# a configuration keeps its colour across figures. Keyed by display label.
COLOURS = {
    presets.LABELS["nddqn"]: "tab:blue",
    presets.LABELS["dqn"]: "gold",
    presets.LABELS["ppo"]: "tab:red",
    presets.LABELS["no-nstep"]: "tab:green",
    presets.LABELS["no-per"]: "tab:purple",
    presets.LABELS["no-double"]: "tab:orange",
}


def colour_of(name: str) -> str | None:
    """Matplotlib colour of an algorithm (its label, preset name or legacy name); None
    (matplotlib's cycle) if unknown."""
    return COLOURS.get(name) or COLOURS.get(display_name(name))


def figure_dir(runs: Sequence[Run], override: str | os.PathLike | None = None) -> Path:
    """Where a notebook saves its figures (created): `override`, else `$NDDQN_FIG_DIR`,
    else `figures/` in the deepest directory that holds all of `runs`."""
    target = override or os.environ.get(FIG_ENV_VAR)
    if not target:
        if not runs:
            raise RunNotFoundError("no runs, so no default figure directory")
        target = Path(os.path.commonpath([str(run.path) for run in runs])) / "figures"
    path = Path(target)
    path.mkdir(parents=True, exist_ok=True)
    return path


def group_by(runs: Iterable[Run], key: str = "algo") -> dict[str, list[Run]]:
    """Runs grouped by a config.json field (default "algo"), in first-seen order."""
    groups: dict[str, list[Run]] = {}
    for run in runs:
        groups.setdefault(str(run.config.get(key, "?")), []).append(run)
    return groups


# -- which runs may be pooled ------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class PoolKey:
    """What runs must share for their seeds to be pooled into one curve or table row.

    Attributes:
      env: config.json's `env`.
      algo: its `algo`, as today's preset name (legacy names mapped, `presets.canonical`).
      budget: the env-step budget per seed (`run.total_env_steps`); None if not recorded.
      quick: whether it was a `--quick` smoke run.
      env_overrides: config.json's `env_overrides` (e.g. a `--map` file) as sorted JSON,
        "" when there are none.
    """

    env: str
    algo: str
    budget: int | None
    quick: bool
    env_overrides: str = ""


def pool_key(run: Run) -> PoolKey:
    """The `PoolKey` of a run, from its config.json."""
    config = run.config
    budget = (config.get("run") or {}).get("total_env_steps")
    overrides = dict(config.get("env_overrides") or {})
    # The reward preset: config.json's `reward`; runs written before it was recorded
    # trained with what is now the "progress" preset. The default ("shaped") is not
    # shown; any other joins the overrides, so runs of different rewards never pool.
    overrides.pop("reward", None)
    reward = run.reward
    if reward != "shaped":
        overrides["reward"] = reward
    return PoolKey(
        env=run.env_name,
        algo=presets.canonical(run.algo),
        budget=None if budget is None else int(budget),
        quick=bool(config.get("quick", False)),
        env_overrides=json.dumps(overrides, sort_keys=True) if overrides else "",
    )


def steps_text(steps: int | None) -> str:
    """A budget for a label: 4096 -> "4096 steps", 300000 -> "300k steps", None -> "? steps"."""
    if steps is None:
        return "? steps"
    if steps < 10_000:
        return f"{steps} steps"
    if steps < 1_000_000:
        return f"{steps / 1e3:.3g}k steps"
    return f"{steps / 1e6:.3g}M steps"


def _overrides_text(text: str) -> str:
    if not text:
        return "default env"
    parts = []
    for key, value in json.loads(text).items():
        if key == "map_path":
            parts.append(f"map {Path(str(value)).name}")
        else:
            parts.append(f"{key}={value}")
    return ", ".join(parts)


@dataclasses.dataclass(frozen=True)
class RunGroup:
    """Runs whose seeds are pooled: all share one `PoolKey`.

    Attributes:
      key: the shared `PoolKey`.
      runs: the runs, oldest first.
      label: the algorithm's display label, then " · "-separated whatever tells this
        group from the others it was grouped with (env, budget, env overrides), then
        "quick" for smoke runs (always shown), e.g. "NDDQN · grid20 · 300k steps".
      linestyle: matplotlib line style; groups of the same algorithm (one colour) get
        different ones.
    """

    key: PoolKey
    runs: tuple[Run, ...]
    label: str
    linestyle: str = "-"

    @property
    def name(self) -> str:
        """The algorithm's display label ("NDDQN")."""
        return display_name(self.key.algo)

    @property
    def colour(self) -> str | None:
        return colour_of(self.key.algo)

    @property
    def seeds(self) -> int:
        return sum(len(run.seeds) for run in self.runs)


_LINESTYLES = ("-", "--", "-.", ":")


def group_runs(runs: Iterable[Run], order: Sequence[str] | None = None) -> list[RunGroup]:
    """Split runs into groups that may be pooled (one `PoolKey` each), labelled.

    Runs of different env, algorithm, budget, `--quick` or env overrides are never
    pooled. Groups are sorted by algorithm in `order` (preset or legacy names; default
    `nddqn_jax.presets.LABELS`' order), others after them, then by first appearance.
    A label names what differs among the returned groups (see `RunGroup.label`), so
    labels are unique.
    """
    runs = list(runs)
    keyed: dict[PoolKey, list[Run]] = {}
    for run in runs:
        keyed.setdefault(pool_key(run), []).append(run)
    keys = list(keyed)
    ranking = [presets.canonical(a) for a in (order if order is not None else presets.LABELS)]

    def rank(key: PoolKey) -> int:
        return ranking.index(key.algo) if key.algo in ranking else len(ranking)

    keys.sort(key=rank)  # stable: first appearance within an algorithm
    differs = {
        field: len({getattr(k, field) for k in keys}) > 1
        for field in ("env", "budget", "env_overrides")
    }
    groups, per_algo = [], {}
    for key in keys:
        parts = [display_name(key.algo)]
        if differs["env"]:
            parts.append(key.env)
        if differs["budget"]:
            parts.append(steps_text(key.budget))
        if differs["env_overrides"]:
            parts.append(_overrides_text(key.env_overrides))
        if key.quick:
            parts.append("quick")
        index = per_algo.setdefault(key.algo, 0)
        per_algo[key.algo] += 1
        groups.append(
            RunGroup(
                key=key,
                runs=tuple(keyed[key]),
                label=" · ".join(parts),
                linestyle=_LINESTYLES[index % len(_LINESTYLES)],
            )
        )
    return groups


def describe_groups(groups: Iterable[RunGroup]) -> str:
    """A Markdown table of `group_runs`' groups: label, env, algo, budget, quick, runs, seeds."""
    lines = [
        "| group | env | algo | budget | quick | runs | seeds |",
        "|---|---|---|---|---|---|---|",
    ]
    for group in groups:
        key = group.key
        budget = "?" if key.budget is None else str(key.budget)
        env = key.env + (f" ({_overrides_text(key.env_overrides)})" if key.env_overrides else "")
        lines.append(
            f"| {group.label} | {env} | {key.algo} | {budget} | {key.quick} | "
            f"{len(group.runs)} | {group.seeds} |"
        )
    return "\n".join(lines) + "\n"


# -- curves over seeds ------------------------------------------------------------


def seed_curves(
    runs: Run | Sequence[Run], y: str = "mean_return", x: str = "env_steps"
) -> tuple[np.ndarray, np.ndarray]:
    """Per-seed training curves from metrics.csv, aligned by chunk.

    Returns `x [K]` (the mean of `x` over the seeds at each chunk) and `values [S, K]`
    (one row per seed of every run, NaN where a seed has no such chunk).
    """
    runs = [runs] if isinstance(runs, Run) else list(runs)
    xs, ys = [], []
    for run in runs:
        metrics = run.metrics
        if y not in metrics:
            raise KeyError(f"{run.path / 'metrics.csv'} has no column {y!r}")
        for seed in run.seeds:
            rows = metrics["seed"] == seed
            order = np.argsort(metrics["chunk"][rows], kind="stable")
            xs.append(metrics[x][rows][order].astype(float))
            ys.append(metrics[y][rows][order].astype(float))
    return align(xs, ys)


def greedy_curves(
    runs: Run | Sequence[Run], y: str = "success_rate", x: str = "env_steps"
) -> tuple[np.ndarray, np.ndarray] | None:
    """Per-seed curves of the greedy evaluations during training (greedy.csv), aligned
    by evaluation: `x [K]` and `values [S, K]` as `seed_curves`; None when none of
    `runs` has a greedy.csv (runs without one add no rows)."""
    runs = [runs] if isinstance(runs, Run) else list(runs)
    xs, ys = [], []
    for run in runs:
        greedy = run.greedy
        if greedy is None:
            continue
        for seed in sorted({int(s) for s in greedy["seed"]}):
            rows = greedy["seed"] == seed
            order = np.argsort(greedy["chunk"][rows], kind="stable")
            xs.append(greedy[x][rows][order].astype(float))
            ys.append(greedy[y][rows][order].astype(float))
    return align(xs, ys) if ys else None


def episode_curves(
    runs: Run | Sequence[Run], y: str = "return", window: int = 20
) -> tuple[np.ndarray, np.ndarray]:
    """Per-seed moving averages over training episodes from episodes.csv.

    `y` is a numeric column ("return", "length") or "success" (1 for an episode whose
    outcome is success). Returns `episode [E]` (1-based) and `values [S, E]`, NaN
    past a seed's last episode.
    """
    runs = [runs] if isinstance(runs, Run) else list(runs)
    ys = []
    for run in runs:
        episodes = run.episodes
        for seed in run.seeds:
            rows = episodes["seed"] == seed
            order = np.argsort(episodes["episode"][rows], kind="stable")
            if y == "success":
                raw = (episodes["outcome"][rows][order] == "success").astype(float)
            else:
                raw = episodes[y][rows][order].astype(float)
            ys.append(moving_average(raw, window) if raw.size else raw)
    xs = [np.arange(1, len(v) + 1, dtype=float) for v in ys]
    return align(xs, ys)


# -- tables -----------------------------------------------------------------------


def history(run: Run) -> list[dict[str, Any]]:
    """metrics.csv as the training loop's history rows (what `experiments.stats` reads)."""
    metrics = run.metrics
    keys = [k for k in ("chunk", "seed", "env_steps", "episodes", "mean_return") if k in metrics]
    return [{k: metrics[k][i].item() for k in keys} for i in range(len(metrics["chunk"]))]


def _per_seed(runs: Run | Sequence[Run], fn) -> list[float]:
    runs = [runs] if isinstance(runs, Run) else list(runs)
    out = []
    for run in runs:
        rows = history(run)
        out.extend(fn(rows, seed) for seed in run.seeds)
    return out


def steps_to_threshold(runs: Run | Sequence[Run], threshold: float) -> list[float]:
    """Per seed: `experiments.stats.steps_to_threshold` (the first chunk whose moving mean
    return reaches `threshold`, the definition of the ablation runner); NaN for "not
    reached"."""

    def steps(rows, seed):
        found = stats.steps_to_threshold(rows, seed, threshold)
        return math.nan if found is None else float(found)

    return _per_seed(runs, steps)


def final_returns(runs: Run | Sequence[Run]) -> list[float]:
    """Per seed: `experiments.stats.final_return` (episode-weighted, last 10 % of chunks)."""
    return _per_seed(runs, stats.final_return)


def final_values(runs: Run | Sequence[Run], y: str = "mean_return", last: int = 1) -> list[float]:
    """Per seed: the mean of `y` over its last `last` chunks of metrics.csv."""
    _, values = seed_curves(runs, y)
    out = []
    for row in values:
        row = row[np.isfinite(row)]
        out.append(float(np.mean(row[-last:])) if row.size else math.nan)
    return out


def eval_values(runs: Run | Sequence[Run], key: str) -> list[float]:
    """Per seed: an eval.json per-seed metric (e.g. "success_rate", "mean_return")."""
    runs = [runs] if isinstance(runs, Run) else list(runs)
    return [float(m.get(key, math.nan)) for run in runs for m in run.evaluation["per_seed"]]


def study_threshold(runs: Sequence[Run]) -> float:
    """The return threshold of the ablation study that wrote `runs`.

    Read from the `ablation.json` beside the runs (one threshold for all of them);
    runs without one get the ablation runner's default for their env.
    """
    from experiments.defaults import default_return_threshold

    found = set()
    for run in runs:
        study = run.path.parent / "ablation.json"
        if study.is_file():
            found.add(float(json.loads(study.read_text())["return_threshold"]))
        else:
            found.add(default_return_threshold(run.env_name, run.reward))
    if len(found) != 1:
        raise ValueError(
            f"the runs come from studies with different return thresholds {sorted(found)}; "
            "set RETURN_THRESHOLD"
        )
    return found.pop()


def summary_row(runs: Sequence[Run], return_threshold: float, last: int = 1) -> dict[str, Any]:
    """One configuration's Table 5 row: per-seed values over all seeds of `runs`.

    Final return and steps to threshold are `experiments.stats`' definitions (those of
    the ablation runner); final train success is the moving success rate averaged over
    the last `last` chunks; eval values come from eval.json."""
    runs = list(runs)
    steps = steps_to_threshold(runs, return_threshold)
    return {
        "seeds": sum(len(run.seeds) for run in runs),
        "final_return": final_returns(runs),
        "final_success": final_values(runs, "moving_success", last),
        "eval_return": eval_values(runs, "mean_return"),
        "eval_success": eval_values(runs, "success_rate"),
        "steps_to_threshold": steps,
        "reached": int(np.sum(np.isfinite(steps))),
        "env_steps": max(float(np.nanmax(run.metrics["env_steps"])) for run in runs),
    }


def markdown_table(rows: Mapping[str, Mapping[str, Any]], return_threshold: float) -> str:
    """The ablation table (one `summary_row` per configuration) as Markdown.

    Every cell is mean ± 95 % confidence interval over seeds (`experiments.stats`, the
    same formatter as the runner's tables); steps count only the seeds that reached the
    threshold and say how many did not.
    """
    lines = [
        "| configuration | seeds | final return | final train success | eval return | "
        f"eval success | steps to return ≥ {return_threshold:g} |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, row in rows.items():
        steps = [None if not math.isfinite(v) else int(v) for v in row["steps_to_threshold"]]
        lines.append(
            f"| {name} | {row['seeds']} | {stats.format_values(row['final_return'])} | "
            f"{stats.format_values(row['final_success'], decimals=2)} | "
            f"{stats.format_values(row['eval_return'])} | "
            f"{stats.format_values(row['eval_success'], decimals=2)} | "
            f"{stats.summarize_steps(steps).text()} |"
        )
    return "\n".join(lines) + "\n"


# -- evaluation paths ---------------------------------------------------------------


def eval_trajectory(run: Run, seed_index: int = 0, episode: int = 0) -> np.ndarray:
    """Positions `[T', 2]` of one greedy evaluation episode (NaN padding dropped)."""
    poses = run.eval_paths["poses"]
    if not (0 <= seed_index < poses.shape[0]) or not (0 <= episode < poses.shape[2]):
        raise IndexError(
            f"{run.path} has {poses.shape[0]} seed(s) x {poses.shape[2]} evaluation "
            f"episode(s); asked for seed index {seed_index}, episode {episode}"
        )
    track = poses[seed_index, :, episode, :2]
    return track[np.all(np.isfinite(track), axis=1)]


def eval_outcome(run: Run, seed_index: int = 0, episode: int = 0) -> str:
    """ "success", "collision", "timeout" or "unfinished" for one evaluation episode."""
    return OUTCOMES[int(run.eval_paths["outcome"][seed_index, episode])]


def best_episode(run: Run, seed_index: int = 0) -> int:
    """Index of the seed's first successful evaluation episode (0 if none succeeded)."""
    hits = np.flatnonzero(run.eval_paths["outcome"][seed_index] == Outcome.SUCCESS)
    return int(hits[0]) if hits.size else 0


def make_eval_env(run: Run):
    """The run's evaluation env, rebuilt from config.json (no training; MJX scenes
    take some seconds to build)."""
    import envs

    config = run.config
    overrides = {**config.get("env_overrides", {}), **config.get("eval_env_overrides", {})}
    return envs.make(config.get("eval_env") or config["env"], **overrides)


def scene_drawing(run: Run) -> dict[str, Any]:
    """`envs.render.render_topdown` keyword arguments that draw the run's scene."""
    env = make_eval_env(run)
    return env.scene_drawing() if hasattr(env, "scene_drawing") else {}
