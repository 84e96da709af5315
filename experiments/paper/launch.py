"""Running what a table is missing, by calling the experiment CLIs.

A `Run` is one command of an experiment CLI (`python -m experiments.e1 ...`) whose run
directory is `OUT/<key>`. `run_missing` leaves a finished run alone (its `done` file,
eval.json for most, exists in either layout of `experiments.paper.files`), continues an
interrupted one with the CLI's own `--resume --out DIR` (a run directory that holds the
options file the CLI wrote at its start), and starts the others. Each run is a child
process, so a table's runs share nothing but the compilation cache, as a user's
commands would. `timed` runs also keep the command's end-to-end seconds in `time.txt`,
for the tables that report them.
"""

from __future__ import annotations

import dataclasses
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from experiments.paper import files

# What each CLI writes at a run's start, which `--resume` reads back.
STARTED = ("config.json", "study.json", "ablation.json")


@dataclasses.dataclass(frozen=True)
class Run:
    key: str
    module: str  # "experiments.e1"
    args: tuple[str, ...]
    done: str = "eval.json"
    timed: bool = False
    resumable: bool = True
    # A run that only feeds others (a policy that generalise evaluates) is not needed
    # once those are done.
    needed_for: tuple[str, ...] = ()


class RunFailed(RuntimeError):
    pass


def is_done(out: Path, run: Run) -> bool:
    return files.find(out, run.key, run.done) is not None


def is_needed(out: Path, run: Run, runs: Sequence[Run]) -> bool:
    if is_done(out, run):
        return False
    users = [r for r in runs if r.key in run.needed_for]
    return not users or not all(is_done(out, r) for r in users)


def command_of(out: Path, run: Run, quick: bool) -> list[str]:
    """The CLI command that makes or continues `run` in `out / run.key`."""
    where = out / run.key
    base = [sys.executable, "-m", run.module]
    if run.resumable and any((where / name).is_file() for name in STARTED):
        return [*base, "--resume", "--out", str(where), "--no-progress"]
    quick_flag = ["--quick"] if quick else []
    return [*base, *run.args, *quick_flag, "--out", str(where), "--no-progress"]


def _fresh(where: Path, run: Run) -> None:
    """A run that cannot resume starts again from an empty directory."""
    if where.is_dir() and not run.resumable:
        shutil.rmtree(where)


def run_one(out: Path, run: Run, quick: bool, log=print) -> None:
    where = out / run.key
    command = command_of(out, run, quick)
    if "--resume" not in command:
        _fresh(where, run)
    log("$ " + " ".join(["python", *command[1:]]))
    start = time.perf_counter()
    code = subprocess.run(command).returncode
    seconds = time.perf_counter() - start
    if code != 0 or not is_done(out, run):
        raise RunFailed(
            f"{run.key}: `{' '.join(command[1:])}` failed (exit {code}); "
            "run the table's command again to continue it"
        )
    files.write_made(where, ["python", *command[1:]])
    if run.timed:
        (where / "time.txt").write_text(f"{seconds:.1f}\n")


def run_missing(out: Path, runs: Sequence[Run], quick: bool, log=print) -> int:
    """Makes every run of `runs` that `out` lacks; returns how many ran."""
    todo = [r for r in runs if is_needed(out, r, runs)]
    for i, run in enumerate(todo, 1):
        log(f"[{i}/{len(todo)}] {run.key}")
        run_one(out, run, quick, log)
    return len(todo)
