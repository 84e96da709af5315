"""Grouping runs whose seeds may be pooled (`pool_key`, `group_runs`), their labels,
colours and the figure directory."""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Iterable, Sequence
from pathlib import Path

from experiments.run_dirs import FIG_ENV_VAR, Run, RunNotFoundError
from nddqn_jax import presets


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
