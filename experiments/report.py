"""After training: greedy evaluation, eval.json, the figures and summary.md of a run.

The work lives in `experiments.eval_metrics` (numpy metrics, collision classes),
`experiments.eval_runs` (the evaluations, eval.json), `experiments.eval_figures`
(reward_curve.png, paths.png, held_out_paths.png), `experiments.eval_tables`
(summary.md, comparison.md) and `envs.jitter` (the jittered start); this module
keeps their names together for the pipeline, the CLIs and the tests.

The metrics' definitions: `experiments.eval_metrics` and docs/metrics.md.
"""

from envs.jitter import jittered_reset
from experiments.eval_figures import (
    HELD_OUT_FIGURE,
    HELD_OUT_PANELS,
    HeldOutFigure,
    _greedy_success,
    held_out_episodes,
    write_figures,
    write_held_out_paths,
)
from experiments.eval_metrics import (
    COLLISION_CLASSES,
    METRICS,
    SEEN_STEPS,
    _mean,
    _nan_to_none,
    aggregate,
    classify_collisions,
    episode_metrics,
    episode_spl,
    pooled,
)
from experiments.eval_runs import (
    EVAL_KEY,
    JITTER,
    NOISE_STDS,
    RANDOM_GOAL_EPISODES,
    RANDOM_PAIR_EPISODES,
    _action_duration,
    _collision_section,
    _episode_limit,
    _evaluator,
    _per_seed_metrics,
    _pool,
    _section,
    _seed_keys,
    episode_limit,
    evaluate_and_write,
    evaluate_sections,
    scene_shortest,
    single_drivable,
    single_shortest,
    stop_section,
)
from experiments.eval_tables import (
    _section_row,
    _sections_markdown,
    _wilson_text,
    sections_table,
    write_comparison,
    write_summary,
)

__all__ = [
    "COLLISION_CLASSES",
    "EVAL_KEY",
    "HELD_OUT_FIGURE",
    "HELD_OUT_PANELS",
    "JITTER",
    "METRICS",
    "NOISE_STDS",
    "RANDOM_GOAL_EPISODES",
    "RANDOM_PAIR_EPISODES",
    "SEEN_STEPS",
    "HeldOutFigure",
    "_action_duration",
    "_collision_section",
    "_episode_limit",
    "_evaluator",
    "_greedy_success",
    "_mean",
    "_nan_to_none",
    "_per_seed_metrics",
    "_pool",
    "_section",
    "_section_row",
    "_sections_markdown",
    "_seed_keys",
    "_wilson_text",
    "aggregate",
    "classify_collisions",
    "episode_limit",
    "episode_metrics",
    "episode_spl",
    "evaluate_and_write",
    "evaluate_sections",
    "held_out_episodes",
    "jittered_reset",
    "pooled",
    "scene_shortest",
    "sections_table",
    "single_drivable",
    "single_shortest",
    "stop_section",
    "write_comparison",
    "write_figures",
    "write_held_out_paths",
    "write_summary",
]
