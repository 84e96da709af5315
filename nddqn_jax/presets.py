"""Names of the algorithms: the DQN presets (the paper's Table 5) and their display labels.

No JAX here, so that the host-side readers (`experiments.outputs`, the notebooks) can
label runs without importing the learner.

Preset names are what a shell and argparse accept (no leading dash): `nddqn` (all three
switches on), `no-nstep`, `no-per`, `no-double` (one switch off each) and `dqn` (all
off). Tables and figures show the paper's labels (`LABELS`). Runs written before the
rename used the paper's labels as names (`-N-step`, `-PER`, `-DQL`); `canonical` maps
those to today's names so old run directories still read.
"""

from __future__ import annotations

from typing import Any

# The paper's Table 5 configurations as switch overrides of the NDDQN defaults.
PRESETS: dict[str, dict[str, Any]] = {
    "nddqn": {},
    "no-nstep": {"n_step": 1},
    "no-per": {"prioritized": False},
    "no-double": {"double": False},
    "dqn": {"double": False, "prioritized": False, "n_step": 1},
}
# (double, prioritized, n_step > 1) -> preset name.
SWITCH_NAMES: dict[tuple[bool, bool, bool], str] = {
    (True, True, True): "nddqn",
    (True, True, False): "no-nstep",
    (True, False, True): "no-per",
    (False, True, True): "no-double",
    (False, False, False): "dqn",
}
# The paper's labels, for tables and figures (U+2212 minus, as the paper prints them).
LABELS: dict[str, str] = {
    "nddqn": "NDDQN",
    "no-nstep": "\u2212N-step",
    "no-per": "\u2212PER",
    "no-double": "\u2212DQL",
    "dqn": "DQN",
    "ppo": "PPO",
}
# Names used before the rename (the paper's labels with an ASCII dash).
LEGACY_NAMES: dict[str, str] = {"-N-step": "no-nstep", "-PER": "no-per", "-DQL": "no-double"}


def canonical(name: str) -> str:
    """Today's name of an algorithm, also for a run written under a legacy name."""
    return LEGACY_NAMES.get(name, name)


def label(name: str) -> str:
    """The paper's label of an algorithm name ("no-per" -> "−PER"); unknown names unchanged."""
    return LABELS.get(canonical(name), name)
