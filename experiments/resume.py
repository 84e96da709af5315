"""`--resume --out DIR`: the options a run was started with, read back from its own file.

A run directory records the options that shape it: a single run's `config.json`
(its `cli` entry), a study's `study.json` (`--algo all`), a sweep's `sweep.json`, the
ablation's `ablation.json`. `read_saved_options` finds and reads the first of those a
command writes; `resume_options` puts the saved values in place of the parsed ones,
and an option given on the command line that contradicts them is a one-line error
naming it. `saved_run_options(args, given, experiment)` is the one function through
which an experiment (`experiments.config.from_command_line`) reads a run back.

Every committed run's config.json has a `cli` entry. Runs written before an option
existed lack its key there, and `saved_options` fills it in as those runs trained:
the robot options with None (the env's own robot), the learner options with what the
run's `agent` entry records, the greedy options left to the command line (none given:
no evaluations during training, since a resumed run never gets the experiment's rule).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from experiments import robot_options
from experiments.agent_options import LEARNER_OPTIONS
from experiments.cli import option_name

# What an experiment's `--resume --out DIR` reads, the first that DIR holds.
RUN_FILES = ("sweep.json", "study.json", "config.json")


def read_saved_options(out: Path, files: Iterable[str]) -> tuple[Path, dict[str, Any]]:
    """(path, contents) of the first of `files` in run directory `out`."""
    if not out.is_dir():
        raise FileNotFoundError(f"--resume: {out} is not a directory")
    for name in files:
        path = out / name
        if path.is_file():
            try:
                return path, json.loads(path.read_text())
            except json.JSONDecodeError as err:
                raise ValueError(f"--resume: {path} is not valid JSON ({err})") from None
    raise FileNotFoundError(
        f"--resume: {out} holds no {' or '.join(files)}, so it is not a run this command wrote"
    )


def resume_options(
    args: argparse.Namespace,
    given: set[str],
    saved: Mapping[str, Any],
    where: Path,
    may_change: Iterable[str] = (),
) -> argparse.Namespace:
    """`args` with the run-shaping options replaced by the `saved` ones.

    An option in `given` (written on the command line) whose value differs from the
    saved one raises ValueError naming it, unless it is in `may_change`.
    """
    may_change = set(may_change)
    values = vars(args).copy()
    for dest, saved_value in saved.items():
        if dest in given and dest not in may_change and values.get(dest) != saved_value:
            raise ValueError(
                f"{option_name(dest)} {_show(values.get(dest))} contradicts the run in {where} "
                f"({_show(saved_value)}); leave it out to continue the run with its own options"
            )
        if dest not in given or dest not in may_change:
            values[dest] = saved_value
    return argparse.Namespace(**values)


def _show(value: Any) -> str:
    if isinstance(value, list | tuple):
        return " ".join(map(str, value))
    return str(value)


def saved_run_options(
    args: argparse.Namespace, given: set[str], experiment: str
) -> argparse.Namespace:
    """`args` of `--resume --out DIR` with the options the run in DIR was started with.

    ValueError (one line) without `--out`, for one combination of a sweep (the sweep is
    resumed as a whole), for a run another experiment wrote, and for an option given on
    the command line that contradicts the run's."""
    if not args.out:
        raise ValueError("--resume needs --out <run directory>")
    out = Path(args.out)
    where, saved = read_saved_options(out, RUN_FILES)
    if where.name == "config.json" and "sweep" in saved:
        raise ValueError(
            f"--resume: {args.out} is part of the sweep in {out.parent}; "
            f"resume the whole sweep with --resume --out {out.parent}"
        )
    written_by = saved.get("experiment")
    if written_by not in (None, experiment):
        raise ValueError(
            f"--resume: {where} was written by python -m experiments.{written_by}; "
            "resume it with that command"
        )
    if "cli" not in saved:
        raise ValueError(
            f"--resume: {where} records no command-line options (its 'cli' entry), so "
            "it cannot be resumed"
        )
    return resume_options(args, given, saved_options(saved), out)


def saved_options(saved: dict[str, Any]) -> dict[str, Any]:
    """The run options (`experiments.config.RUN_OPTIONS`) a run was started with, from
    its config.json, study.json or sweep.json `saved` (see the module docstring)."""
    return {
        **dict.fromkeys(robot_options.OPTIONS),
        **saved_learner(saved),
        **saved["cli"],
    }


def saved_learner(saved: dict[str, Any]) -> dict[str, Any]:
    """The learner options of a DQN-family run's config.json (its "agent"); None for PPO
    and for the files that record no agent (study.json, sweep.json)."""
    agent = saved.get("agent", {})
    if saved.get("algo") == "ppo" or "updates_per_iteration" not in agent:
        return dict.fromkeys(LEARNER_OPTIONS)
    # Runs written before --replay-capacity trained with the capacity their agent records.
    return {name: agent.get(name) for name in LEARNER_OPTIONS}
