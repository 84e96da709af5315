"""`python -m experiments.grid --size 10|20|30`: NDDQN (or a baseline) on a grid map.

The budget follows the size (`experiments.defaults.GRID_BUDGETS`); `--env` names
another grid env (e.g. `grid20-random`) and `--map FILE` trains on a map of your own.
Every size stops once its greedy policy is trusted (the budget a cap; `GRID_STOPS`), and
`--size 30` learns with 2 updates per iteration (`GRID_LEARNERS`; docs/training.md).
"""

from __future__ import annotations

import argparse

from experiments.common import main
from experiments.defaults import GRID_BUDGETS, grid_defaults, grid_size
from experiments.options import experiment_help

BUDGETS = GRID_BUDGETS  # older name


def _add_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--size",
        type=int,
        default=10,
        choices=sorted(GRID_BUDGETS),
        help="the committed map's side in cells; sets the default env (gridN) and budget",
    )


def _resolve(args: argparse.Namespace, given: set[str]):
    """The defaults of `--size`, or of the grid env's own size when `--env` names one."""
    size = args.size
    env_size = grid_size(args.env) if args.env is not None else None
    if env_size is not None and env_size in GRID_BUDGETS:
        if "size" in given and env_size != size:
            run = " of the run being resumed" if args.resume else ""
            raise ValueError(f"--size {size} contradicts the env {args.env}{run}")
        size = env_size
    return grid_defaults(size)


def cli(argv: list[str] | None = None) -> int:
    budgets = ", ".join(f"{size}: {steps}" for size, steps in GRID_BUDGETS.items())
    shown = {
        # grid30's greedy rule and learner, the other sizes' where they differ
        **experiment_help(grid_defaults(30)),
        "total_steps": f"default by --size, {budgets}",
        "env": "default grid<size>",
    }
    return main(
        grid_defaults(10),
        __doc__,
        argv,
        add_options=_add_options,
        resolve=_resolve,
        help_defaults=shown,
    )


if __name__ == "__main__":
    raise SystemExit(cli())
