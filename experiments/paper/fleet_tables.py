"""A fleet in E1's arena: RESULTS.md's table from the runs committed in `results/fleet/`
(the command's `--out`), one `python -m experiments.fleet` run per folder at the commit
its `paper.json` names.

A row is one policy of one run's `eval.json` (`ROWS`): the fleet-trained policy of every
run, the baseline (E1's policy) once per fleet size (`k4_12m` evaluated the same
baseline on the same episodes as `k4`), and `k4_e2learner`'s policy evaluated again
under the tracking safety layer (`--total-steps 0 --baseline RUN --shield`, one folder
per speed cap). The rates are over the pooled robot episodes
(tours, collisions) or fleet episodes (all tours, episodes with a robot–robot
collision), from their counts; the tours with their 95 % Wilson interval
(`experiments.stats.wilson_interval`). The training column is the run's own record,
`training.robot_steps` and `training.wall_s` (compilation included); the runs recorded
no end-to-end time. The table makes no run.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from experiments.paper import files
from experiments.paper.targets import Options, Part, Target
from experiments.stats import wilson_interval

DASH = "—"
FLEET, BASELINE = "fleet-trained", "E1's policy"
# A fleet run's policy evaluated again (`--total-steps 0 --baseline RUN --shield`) under
# the tracking safety layer, its estimated speeds capped as the row says.
SHIELDED = "E2's learner's fleet policy under the tracking safety layer"
# The policy's name in eval.json starts with: (the row's text).
POLICY_PREFIX = {FLEET: "shared ", BASELINE: "baseline ", SHIELDED: "shielded baseline "}
# (the run folder in --out, the policy), in the page's order.
ROWS = (
    ("k4", FLEET),
    ("k4_12m", FLEET),
    ("k4_e2learner", FLEET),
    ("k4_e2learner_shield", SHIELDED),
    ("k4_e2learner_shield08", SHIELDED),
    ("k4", BASELINE),
    ("k8", FLEET),
    ("k8", BASELINE),
)
# What a row's policy column says beyond FLEET / BASELINE: the runs with another learner.
LEARNERS = {"k4_e2learner": "E2's learner (64 rows, replay 2M, batch 128, 4 updates, anneal)"}
# Column head -> eval.json's pooled rate.
RATES = {
    "all tours of an episode": "all_tours_completed",
    "robot–robot collisions": "robot_collision",
    "static collisions": "static_collision",
    "episodes with a robot–robot collision": "episodes_with_robot_collision",
}
HEAD = (
    "| robots | policy | training (robot steps, wall-clock) | robot tours [95 %] | "
    + " | ".join(RATES)
    + " |"
)


def policy_of(evaluation: Mapping[str, Any], policy: str) -> Mapping[str, Any]:
    """The results (`pooled`, `shield`) of the one policy of `evaluation` that is `policy`."""
    found = [
        v for name, v in evaluation["policies"].items() if name.startswith(POLICY_PREFIX[policy])
    ]
    if len(found) != 1:
        raise ValueError(f"{len(found)} policies of the kind {policy!r}, not 1")
    return found[0]


def _policy_text(folder: str, policy: str, record: Mapping[str, Any]) -> str:
    if policy == SHIELDED:
        speed = record["shield"]["obstacle_speed"]
        share = record["pooled"]["override_share"]["share"]
        return f"{policy} (speeds capped at {speed:g} m/s; {share * 100:.1f} % of steps overridden)"
    learner = LEARNERS.get(folder) if policy == FLEET else None
    return policy + (f", {learner}" if learner else "")


def tours(rate: Mapping[str, int]) -> str:
    """A rate of eval.json (`count` of `n`) with its 95 % Wilson interval."""
    k, n = rate["count"], rate["n"]
    low, high = wilson_interval(k, n)
    return f"{k / n:.2f} [{low:.2f}, {high:.2f}]"


def training(run: Mapping[str, Any]) -> str:
    wall = f"{run['wall_s']:,.0f}".replace(",", " ")
    return f"{run['robot_steps'] / 1e6:g}M, {wall} s"


def fleet_row(out: Path, folder: str, policy: str) -> str:
    evaluation = files.read_json(out, folder)
    if evaluation is None:
        raise FileNotFoundError(f"{out}: no eval.json of {folder}")
    record = policy_of(evaluation, policy)
    pooled = record["pooled"]
    cells = [
        str(evaluation["robots"]),
        _policy_text(folder, policy, record),
        training(evaluation["training"]) if policy == FLEET else DASH,
        tours(pooled["success"]),
        *(f"{pooled[k]['count'] / pooled[k]['n']:.2f}" for k in RATES.values()),
    ]
    return "| " + " | ".join(cells) + " |"


def fleet_table(out: Path, opts: Options) -> list[str]:
    return [HEAD, "|" + "---|" * (4 + len(RATES)), *(fleet_row(out, *row) for row in ROWS)]


FLEET_TABLE = Target(
    "fleet",
    "a fleet in E1's arena: 4 and 8 robots, fleet-trained and E1's policy (committed runs)",
    1,
    {"": Part(lambda out, opts: [], fleet_table)},
)
