"""Finding and reading run directories: where a notebook takes its runs from, `Run`
(a run's files, read lazily), its evaluation episodes and its rebuilt evaluation env.

Host-side numpy and the standard library only (no pandas, no JAX).
"""

from __future__ import annotations

import csv
import dataclasses
import glob
import json
import math
import os
from collections.abc import Iterable, Sequence
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from envs.outcomes import NAMES as outcome_names
from envs.outcomes import Outcome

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
