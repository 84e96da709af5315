"""What each experiment fixes, in one registry: its env, budget and evaluation defaults.

`experiment_defaults(env)` is the one place that maps an env to the settings its
experiment trains with (`python -m experiments.e1`, `e2`, `grid --size N`; the
ablation and the benchmarks reuse them). The experiment modules only name their
entry here and call `experiments.common.main`. `generalise_defaults(env)` does the same
for `python -m experiments.generalise`, per env family (the generated scenes, the
grid pools), built from the E1 and grid entries, not copies of them.
"""

from __future__ import annotations

import dataclasses
from typing import Any

# `--algo all`: the algorithms of the paper's Tables 3-4, trained in turn.
COMPARED_ALGOS = ("nddqn", "dqn", "ppo")
# `--quick`: a tiny smoke-test budget (any size given explicitly on the command line wins).
QUICK = {"total_steps": 4_096, "num_envs": 8, "iterations_per_chunk": 64, "eval_episodes": 8}
# PPO's discount in the experiments (`experiments.agent_options.agent_config` says why); the
# DQN family keeps the paper's 0.95.
PPO_GAMMA = 0.99
# Env-step budgets per seed of the grid maps (Table 3). grid30 needs twice grid20's per
# cell to reach its target on every seed (RESULTS.md, "Table 3 under the shaped reward").
GRID_BUDGETS = {10: 100_000, 20: 300_000, 30: 1_200_000}
# Convergence on the grids: the moving training success (last 100 episodes) stays >= 0.75.
# Training starts anywhere on the map with epsilon-greedy exploration, so training success
# levels off below 1 even when the greedy policy reaches the target from the map's start.
# The full budget is trained either way, so every seed and algorithm is compared at equal
# env steps.
GRID_THRESHOLD = 0.75
# Default return thresholds of the ablation's "steps to threshold", per reward preset and
# env family, on the logged task return (the reward without its shaping term). Grid maps
# have one target worth +100 and a crash costs -100. Under the paper's rewards (`paper`,
# `progress`) the safe-step bonuses add up to more than the target, so a moving mean >= 100
# needs most episodes to reach it; under `shaped` a success returns 100 less a few
# unsafe-band entries, so >= 50 needs about three episodes in four to succeed. E1/E2
# training episodes chain 7 random goals: 350 is half of their goal rewards. Not tuned
# on learning curves.
DEFAULT_RETURN_THRESHOLDS = {
    "shaped": {"grid": 50.0, "e1": 350.0, "e2": 350.0},
    "paper": {"grid": 100.0, "e1": 350.0, "e2": 350.0},
    "progress": {"grid": 100.0, "e1": 350.0, "e2": 350.0},
}


@dataclasses.dataclass(frozen=True)
class ExperimentDefaults:
    """What an experiment module fixes: its env and its default budget."""

    name: str
    env: str
    total_steps: int
    num_envs: int = 16
    eval_episodes: int = 50
    threshold: float = 0.9
    stop_at_threshold: bool = True
    agent_overrides: tuple[tuple[str, Any], ...] = ()
    train_env_overrides: tuple[tuple[str, Any], ...] = ()
    eval_env_overrides: tuple[tuple[str, Any], ...] = ()
    # The main evaluation's env when it is not the training env (None: the same).
    eval_env: str | None = None
    # Further named evaluations (`Section`s): eval.json gets one section each.
    sections: tuple[Section, ...] = ()
    # The robot options (`experiments.robot_options.OPTIONS`, as argparse dests) this
    # experiment uses on its own scenes when the command line leaves them out.
    robot_options: tuple[tuple[str, Any], ...] = ()
    # The greedy evaluation during training and its stop rule (`eval_every`,
    # `eval_batch`, `stop_when`, as the command line spells them) on its own scenes when
    # the command line leaves them out (`experiments.config.from_args`).
    greedy: tuple[tuple[str, Any], ...] = ()
    # The DQN family's learner options (`experiments.agent_options.LEARNER_OPTIONS`) on its
    # own scenes when the command line leaves them out (`from_args`; PPO keeps its own).
    learner: tuple[tuple[str, Any], ...] = ()


@dataclasses.dataclass(frozen=True)
class Section:
    """A named evaluation of eval.json beyond the main one: `episodes` per seed of env
    `env` (None: the training env) with `overrides` on top of the run's own (mode,
    robot), from the fixed evaluation key (`experiments.report.evaluate_sections`)."""

    name: str
    env: str | None
    overrides: tuple[tuple[str, Any], ...]
    episodes: int


# The MJX scene experiments (e1, e2, generalise) sense with 17 front rays (11.25 degrees
# apart) instead of the paper's 5 (45 degrees apart): the one robot option of the E2
# ablation that lifted the tour, and it lifts E1's random goals and scene-random's
# zero-shot tour too (RESULTS.md, "E2 ablation", "E1 with 17 front rays").
# `--rays 5` gives the paper's robot.
SCENE_ROBOT = (("rays", 17),)
# E1 stops when its policy is trusted, the budget a cap: a greedy evaluation every 5
# chunks (20 000 env steps) of 32 tours from start poses jittered by up to 0.3 m and 0.5
# rad, and 32 random 7-goal episodes, stopping once every seed completes >= 95 % of those
# tours and reaches >= 98 % of its random goals, twice in a row (`nddqn_jax.greedy`;
# docs/training.md). Jittered starts, because a rule on the fixed-start tour alone stopped
# at policies that fail from a slightly moved start (RESULTS.md, "E1's stop rule").
# `--stop-when none` trains the whole budget.
E1_STOP = (
    ("eval_every", 5),
    ("eval_batch", 32),
    ("eval_jitter", True),
    ("stop_when", "success=0.95,goals_per_leg=0.98,consecutive=2"),
)
# E1's learner: 2 gradient updates per iteration of 16 env steps (8 replayed samples per
# env step) instead of the experiments' 4: the fastest configuration to the stop rule, at
# the same policies (RESULTS.md, "E1: the fastest configuration to the stop rule").
# `--updates-per-iteration 4` gives the learner of every other experiment back.
E1_LEARNER = (("updates_per_iteration", 2),)
E1 = ExperimentDefaults(
    name="e1",
    env="e1",
    total_steps=400_000,
    eval_episodes=100,
    # A training episode chains 7 random goals, so even a policy that tours perfectly
    # when greedy sees a share of its training episodes fail through exploration; 0.6
    # marks the jump of the learning curve. Train the whole budget rather than stopping
    # there.
    threshold=0.6,
    stop_at_threshold=False,
    train_env_overrides=(("task", "random-goals"),),
    eval_env_overrides=(("task", "tour"),),
    robot_options=SCENE_ROBOT,
    greedy=E1_STOP,
    learner=E1_LEARNER,
)
# E2 keeps E1's robot (17 rays) with a sixth action that stands still for the interval
# (`--action-set paper-stop`: waiting for a mover to pass is an escape the paper's five
# turning actions lack; it lifts the tour and the random goals at 3.2M and at 12.8M env
# steps, RESULTS.md, "E2 on today's defaults"; `--action-set paper` gives the five back),
# and trains its whole budget at scale: 12.8M env steps over
# 64 envs, among 6 bouncing movers instead of the scene's 2 (encounters are rare with
# two), with a replay of 2M transitions so that rare encounters stay long enough to be
# learned from, and a larger batch. 2 gradient updates per iteration of 64 env steps
# (4 samples per env step) tour and reach random goals as well as 4 over the same 4
# seeds and train in about 0.6 of the time, which is what brings one seed within 20
# minutes end to end. A greedy evaluation every 50 chunks (800 000 env
# steps) records the learning curve (greedy.csv); there is no stop rule. Adam's rate
# anneals linearly from 5e-4 to 5e-5 over the budget, so the late updates refine the
# policy instead of moving it at the early rate. Why these and what they reach:
# RESULTS.md, "E2".
E2_LEARNER = (
    ("updates_per_iteration", 2),
    ("batch_size", 128),
    ("capacity", 2_000_000),
    ("learning_rate_end", 5e-5),
)
E2_GREEDY = (("eval_every", 50), ("eval_batch", 32))
E2 = dataclasses.replace(
    E1,
    name="e2",
    env="e2",
    total_steps=12_800_000,
    num_envs=64,
    robot_options=(*SCENE_ROBOT, ("action_set", "paper-stop"), ("train_movers", 6)),
    greedy=E2_GREEDY,
    learner=E2_LEARNER,
)
# `python -m experiments.e2 --preset paper`: the paper's robot and budget on E2 (5 rays,
# 1 s actions, one range frame, 400 000 env steps over 16 envs, the paper's learner,
# training among E2's own two movers): the row the paper's E2 figure compares with.
E2_PAPER = dataclasses.replace(
    E1, name="e2", env="e2", greedy=(), learner=(), robot_options=(), total_steps=400_000
)
E2_PRESETS = {"default": E2, "paper": E2_PAPER}

# `python -m experiments.generalise`: train on generated layouts (`scene-random`, E1's
# training task), evaluate zero-shot. The main evaluation is E1's tour, so that its
# eval.json compares key for key with experiments.e1's; the sections add E2's tour and
# random start/goal pairs on the held-out pool (SPL).
GENERALISE_SECTIONS = (
    Section("e1_tour", "e1", (("task", "tour"),), 100),
    Section("e2_tour", "e2", (("task", "tour"),), 100),
    Section("held_out", None, (("held_out", True), ("task", "random-pairs")), 200),
)
GENERALISE = dataclasses.replace(
    E1,
    name="generalise",
    greedy=(),  # its budget trained whole: the stop rule is E1's, on E1's own tasks
    learner=(),  # E1's learner was chosen on E1's stop rule
    env="scene-random",
    # E1's budget (400k env steps, 16 envs): not yet chosen by measurement on the
    # generated layouts, which may need more.
    eval_env="e1",
    sections=GENERALISE_SECTIONS,
)
GENERALISE_ENVS = ("scene-random", "scene-random-movers")


# The grid maps train from random starts (exploring starts: a random free cell and
# heading, the map's own target; `envs.grid.GridConfig.task`) and are evaluated from the
# map's start. Under the policy-invariant shaping nothing pulls an agent that has never
# reached the target towards it; random starts put it near the target often. Mixing in
# the map's own start (`GridConfig.map_start_fraction`) helps PPO on grid20 but costs
# NDDQN on grid30 its shortest paths, so it is off (docs/reward.md).
GRID_TRAIN_TASK = (("task", "random-starts"),)
GRID_EVAL_TASK = (("task", "fixed"),)
# Every grid map stops when its policy is trusted, the budget a cap: a greedy evaluation
# every few chunks (grid10: 2, 8 000 env steps; grid20 and grid30: 5, 20 000) of 32
# episodes from the map's start under range noise sigma = 0.05 m (the final evaluation's
# middle noise level), and 32 of the training task (random starts to the map's target,
# or random pairs with --train-task random-pairs), stopping once every seed reaches the
# target in >= 90 % of each, twice in a row. The noise keeps the 32 map-start episodes
# distinct; without it the rule stops at policies with longer paths and less robustness
# (RESULTS.md, "grid30: the fastest configuration to a stop rule"). `--stop-when none`
# trains the whole budget.
GRID_RULE = (
    ("eval_batch", 32),
    ("eval_noise", 0.05),
    ("stop_when", "success=0.9,goals_success=0.9,consecutive=2"),
)
GRID_STOPS = {
    10: (("eval_every", 2), *GRID_RULE),
    20: (("eval_every", 5), *GRID_RULE),
    30: (("eval_every", 5), *GRID_RULE),
}
# grid30's learner: 2 gradient updates per iteration of 16 env steps instead of 4, as
# E1's: the same stop and policies in about half the training time (RESULTS.md, "grid30:
# the fastest configuration to a stop rule"). `--updates-per-iteration 4` gives the
# learner of the other grids back.
GRID_LEARNERS = {30: (("updates_per_iteration", 2),)}


def grid_defaults(size: int) -> ExperimentDefaults:
    """`python -m experiments.grid --size N`: the committed N x N map and its budget."""
    if size not in GRID_BUDGETS:
        raise ValueError(f"--size must be one of {sorted(GRID_BUDGETS)}, got {size}")
    return ExperimentDefaults(
        name="grid",
        env=f"grid{size}",
        total_steps=GRID_BUDGETS[size],
        threshold=GRID_THRESHOLD,
        stop_at_threshold=False,
        train_env_overrides=GRID_TRAIN_TASK,
        eval_env_overrides=GRID_EVAL_TASK,
        greedy=GRID_STOPS.get(size, ()),
        learner=GRID_LEARNERS.get(size, ()),
    )


# `python -m experiments.generalise --env gridN-random`: train on the pool of random N x N
# layouts with the grid experiments' task and budget (random starts to each layout's
# target, GRID_BUDGETS[N]), evaluate zero-shot. The main evaluation is the committed
# gridN from its start (as experiments.grid's, so the two eval.json compare key for
# key); the sections repeat it as `fixed_map` (with the A* SPL) and add `held_out`:
# random start/goal pairs on the held-out pool of the same settings, which shares no
# layout with the training pool, nor does either hold gridN (`envs.maps.random_pool`).
# Each held-out layout gets GRID_HELD_OUT_TARGETS random targets (a distance field each,
# on the device: 64 x 4 fields of grid30 are about 90 MB).
GRID_HELD_OUT_TARGETS = 4
GRID_HELD_OUT_EPISODES = 200


def grid_generalise_sections(size: int) -> tuple[Section, ...]:
    """The zero-shot sections of a policy trained on (or for) the N x N grids."""
    return (
        Section("fixed_map", f"grid{size}", GRID_EVAL_TASK, grid_defaults(size).eval_episodes),
        Section(
            "held_out",
            f"grid{size}-random",
            (
                ("held_out", True),
                ("task", "random-pairs"),
                ("num_pair_targets", GRID_HELD_OUT_TARGETS),
            ),
            GRID_HELD_OUT_EPISODES,
        ),
    )


GENERALISE_GRID_ENVS = tuple(f"grid{size}-random" for size in GRID_BUDGETS)


def generalise_defaults(env_name: str) -> ExperimentDefaults:
    """`python -m experiments.generalise --env ENV`: the defaults of the env's family
    (GENERALISE for the generated scenes, the grid experiment's task and budget with
    the grid sections for `gridN-random`); ValueError naming the envs it trains on."""
    if env_name in GENERALISE_ENVS:
        return dataclasses.replace(GENERALISE, env=env_name)  # its robot on either scene
    size = grid_size(env_name)
    if env_name in GENERALISE_GRID_ENVS:
        return dataclasses.replace(
            grid_defaults(size),
            name="generalise",
            env=env_name,
            eval_env=f"grid{size}",
            sections=grid_generalise_sections(size),
            greedy=(),  # the pools train their whole budget: the rule is grid30's own
            learner=(),  # and so is its learner
        )
    names = (*GENERALISE_ENVS, *GENERALISE_GRID_ENVS)
    raise ValueError(
        f"--env: experiments.generalise trains on {', '.join(names[:-1])} or {names[-1]}, "
        f"got {env_name}"
    )


def generalise_family(env_name: str) -> str | None:
    """Which sections of experiments.generalise a policy trained on `env_name` is tested
    on: `gridN` for the N x N grids (`gridN`, `gridN-random`, N in GRID_BUDGETS),
    `scene` for the MJX scenes (every env that is not a grid), None for other grids
    (`grid-file`: no pool of its size)."""
    size = grid_size(env_name)
    if size in GRID_BUDGETS and env_name in (f"grid{size}", f"grid{size}-random"):
        return f"grid{size}"
    return None if env_name.startswith("grid") else "scene"


def grid_size(env_name: str) -> int | None:
    """N of `gridN` or `gridN-...`, or None for other envs."""
    if not env_name.startswith("grid"):
        return None
    size = env_name.removeprefix("grid").split("-")[0]
    return int(size) if size.isdigit() else None


def experiment_defaults(env_name: str) -> ExperimentDefaults:
    """The defaults of the experiment that owns `env_name` (e1, e2 or a grid size).

    Other registered envs get a generic 200k-step budget (grid envs without a size of
    their own, e.g. `grid-file`, the grid10 budget).
    """
    if env_name == "e1":
        return E1
    from envs.layouts import E2_FAMILY  # here: importing envs starts JAX

    if env_name in E2_FAMILY:
        return dataclasses.replace(E2, env=env_name)
    size = grid_size(env_name)
    if size in GRID_BUDGETS and env_name == f"grid{size}":
        return grid_defaults(size)
    if size is not None or env_name.startswith("grid"):
        budget = GRID_BUDGETS.get(size, GRID_BUDGETS[10])
        return ExperimentDefaults(name="grid", env=env_name, total_steps=budget)
    return ExperimentDefaults(name="ablation", env=env_name, total_steps=200_000)


def same_experiment_env(env_name: str, experiment_env: str) -> bool:
    """Whether `env_name` trains and evaluates on the tasks of the experiment whose env
    is `experiment_env`: the same env, or E2 and one of its variants (`e2-static`,
    `e2-patrol`: the same scene and tour, other movers)."""
    from envs.layouts import E2_FAMILY

    return env_name == experiment_env or {env_name, experiment_env} <= set(E2_FAMILY)


def default_return_threshold(env_name: str, reward: str = "shaped") -> float:
    """The documented default return threshold of `env_name` trained with the `reward`
    preset (DEFAULT_RETURN_THRESHOLDS)."""
    if reward not in DEFAULT_RETURN_THRESHOLDS:
        raise ValueError(f"no default return thresholds for reward {reward!r}")
    for prefix, value in DEFAULT_RETURN_THRESHOLDS[reward].items():
        if env_name.startswith(prefix):
            return value
    raise ValueError(f"no default return threshold for env {env_name!r}; pass --return-threshold")
