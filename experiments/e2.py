"""`python -m experiments.e2`: train NDDQN on E2 (E1 + two moving cylinders), evaluate the tour.

The same experiment as `experiments.e1` (training on random goals, greedy evaluation
of the tour S -> P1 -> ... -> P6 -> S, convergence reporting) on scene E2, whose two
moving cylinders start at random free positions every episode. Its defaults
(`experiments.defaults.E2`) are the robot, training distribution and learner chosen for
E2; `--preset paper` gives the paper's robot and budget instead (5 rays, 1 s actions,
one range frame, 400 000 steps, the paper's learner, E2's own movers). Options given on
the command line win over either.
"""

from __future__ import annotations

import argparse

from experiments.common import main
from experiments.defaults import E2 as DEFAULTS
from experiments.defaults import E2_PRESETS


def _add_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--preset",
        default="default",
        choices=sorted(E2_PRESETS),
        help="default: the E2 defaults (docs/usage.md); paper: the paper's robot and budget",
    )


def _resolve(args: argparse.Namespace, given: set[str]):
    return E2_PRESETS[args.preset]


def cli(argv: list[str] | None = None) -> int:
    return main(DEFAULTS, __doc__, argv, add_options=_add_options, resolve=_resolve)


if __name__ == "__main__":
    raise SystemExit(cli())
