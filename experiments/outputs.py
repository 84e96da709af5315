"""Reading finished runs back: find run directories, load their files, curves over seeds.

The work lives in `experiments.run_dirs` (discovery, `Run`, evaluation episodes),
`experiments.run_groups` (pooling, labels, colours) and `experiments.run_tables`
(curves and tables); this module keeps their names together for the notebooks.

What the notebooks (`notebooks/*.ipynb`) share. Host-side numpy, the standard library
and `nddqn_jax.presets` only (no pandas, no JAX): nothing here trains or evaluates. A
*run directory* is one that holds a `config.json`, as `python -m experiments.grid|e1|e2
--out DIR` writes it (see `experiments/pipeline.py`); runs live under `runs/<experiment>/<time>/`.

Where a notebook takes its runs from, first match wins:
1. the value in its top cell (a run directory, a parent of several, or a glob);
2. the environment variable `NDDQN_RUN_DIR` (same forms);
3. the newest run under `runs/` of the repository (by the time its config was written).
A place that holds no run raises `RunNotFoundError` (a `FileNotFoundError`) that
names the place and the command that makes a run.

*Pooling*: seeds of several runs are pooled into one curve or table row only when the
runs share env, algorithm (legacy names such as "-PER" count as today's "no-per"),
budget (`run.total_env_steps` of config.json), `--quick` and env overrides (`pool_key`);
`group_runs` splits any set of runs into such groups and labels each with what tells
it from the others ("NDDQN · grid20 · 300k steps"), smoke runs always marked "quick".

*Seed bands*: the seeds of one run are trained together, so their chunks line up;
curves of several runs (or seeds that stopped early) are aligned by chunk index and
padded with NaN. The band statistics and the plot of a band (`band`, `plot_band`) are
in `experiments.curves`.

*Steps to a return threshold* and *final return*: `experiments.stats`' definitions, the
same as the ablation runner's (first chunk whose 5-chunk moving mean return reaches
the threshold; episode-weighted mean return over the last 10 % of chunks); a seed that
never reaches the threshold counts as "not reached", never as the budget.
"""

from experiments.run_dirs import (
    _HOW_TO,
    DEFAULT_ROOT,
    ENV_VAR,
    FIG_ENV_VAR,
    OUTCOMES,
    REPO_ROOT,
    Run,
    RunNotFoundError,
    _is_run,
    _json_nan,
    _parse,
    _runs_below,
    _written_at,
    best_episode,
    describe,
    eval_outcome,
    eval_trajectory,
    find_runs,
    load_runs,
    make_eval_env,
    read_csv,
    resolve_run,
    scene_drawing,
    select_runs,
)
from experiments.run_groups import (
    _LINESTYLES,
    COLOURS,
    PoolKey,
    RunGroup,
    _overrides_text,
    colour_of,
    describe_groups,
    display_name,
    figure_dir,
    group_by,
    group_runs,
    pool_key,
    steps_text,
)
from experiments.run_tables import (
    _per_seed,
    episode_curves,
    eval_values,
    final_returns,
    final_values,
    greedy_curves,
    history,
    markdown_table,
    seed_curves,
    steps_to_threshold,
    study_threshold,
    summary_row,
)

__all__ = [
    "COLOURS",
    "DEFAULT_ROOT",
    "ENV_VAR",
    "FIG_ENV_VAR",
    "OUTCOMES",
    "PoolKey",
    "REPO_ROOT",
    "Run",
    "RunGroup",
    "RunNotFoundError",
    "_HOW_TO",
    "_LINESTYLES",
    "_is_run",
    "_json_nan",
    "_overrides_text",
    "_parse",
    "_per_seed",
    "_runs_below",
    "_written_at",
    "best_episode",
    "colour_of",
    "describe",
    "describe_groups",
    "display_name",
    "episode_curves",
    "eval_outcome",
    "eval_trajectory",
    "eval_values",
    "figure_dir",
    "final_returns",
    "final_values",
    "find_runs",
    "greedy_curves",
    "group_by",
    "group_runs",
    "history",
    "load_runs",
    "make_eval_env",
    "markdown_table",
    "pool_key",
    "read_csv",
    "resolve_run",
    "scene_drawing",
    "seed_curves",
    "select_runs",
    "steps_text",
    "steps_to_threshold",
    "study_threshold",
    "summary_row",
]
