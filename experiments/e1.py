"""`python -m experiments.e1`: train NDDQN on scene E1, evaluate the waypoint tour.

Training samples random goals in E1's free space (the paper "persists in generating
new target endpoints") and stops once the policy is trusted, the step budget a cap:
every 5 chunks a greedy evaluation runs 32 tours from jittered start poses and 32
random 7-goal episodes, and training stops when every seed passes the stop rule
(`--stop-when`, `experiments.defaults.E1_STOP`) twice in a row; `--stop-when none`
trains the whole budget. The final evaluation then runs the fixed tour
S -> P1 -> ... -> P6 -> S greedily. Convergence is reported as the first point after
which the moving success rate over the last 100 training episodes stays at or above
the threshold (0.6 here; see `experiments.defaults.E1`).
"""

from __future__ import annotations

from experiments.common import main
from experiments.defaults import E1 as DEFAULTS


def cli(argv: list[str] | None = None) -> int:
    return main(DEFAULTS, __doc__, argv)


if __name__ == "__main__":
    raise SystemExit(cli())
