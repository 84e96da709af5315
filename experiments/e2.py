"""`python -m experiments.e2`: train NDDQN on E2 (E1 + two moving cylinders), evaluate the tour.

The same experiment as `experiments.e1` (training on random goals, greedy evaluation
of the tour S -> P1 -> ... -> P6 -> S, convergence reporting) on scene E2, whose two
moving cylinders start at random free positions every episode. The robot senses with
17 front rays unless `--rays` says otherwise (`--rays 5`: the paper's robot), the one
robot option of the E2 ablation that lifted the tour (RESULTS.md, "E2 ablation under
the shaped reward"; `experiments.defaults.SCENE_ROBOT`).
"""

from __future__ import annotations

from experiments.common import main
from experiments.defaults import E2 as DEFAULTS


def cli(argv: list[str] | None = None) -> int:
    return main(DEFAULTS, __doc__, argv)


if __name__ == "__main__":
    raise SystemExit(cli())
