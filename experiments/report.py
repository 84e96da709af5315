"""After training: greedy evaluation, eval.json, the figures and summary.md of a run.

Definitions (docs/metrics.md), per evaluation episode: *time* is steps × 1 s; *path length*
the sum of travelled arc lengths; a *turn* a maximal run of steps with ω ≠ 0;
*average curvature* the mean |ω|/v over the steps; *length ratio* the path length
over the shortest collision-free path of the map (A* under the robot's radius; grid
maps only); *SPL* success × shortest / max(path, shortest). Path metrics are
averaged over successful episodes (a crash's short path is not a good path); rates
and returns over all episodes. Across seeds: mean and sample standard deviation.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import jax
import numpy as np

from envs.outcomes import Outcome
from envs.outcomes import name as outcome_name
from experiments import stats
from nddqn_jax.evaluate import make_evaluate
from nddqn_jax.presets import label

# The evaluation metrics, in the order every table shows them.
METRICS = (
    "success_rate",
    "collision_rate",
    "timeout_rate",
    "mean_return",
    "time_s",
    "path_length_m",
    "turns",
    "average_curvature",
    "length_ratio",
    "spl",
)


def _mean(values) -> float:
    values = np.asarray(values, dtype=float)
    return float(np.mean(values)) if values.size else float("nan")


def _nan_to_none(tree):
    if isinstance(tree, dict):
        return {k: _nan_to_none(v) for k, v in tree.items()}
    if isinstance(tree, list | tuple):
        return [_nan_to_none(v) for v in tree]
    if isinstance(tree, float) and not math.isfinite(tree):
        return None
    return tree


def episode_metrics(result, shortest_length: float | None, action_duration: float = 1.0):
    """The metrics of one seed's evaluation (docs/metrics.md); numpy arrays of [N] leaves."""
    outcome = np.asarray(result.outcome)
    success = outcome == Outcome.SUCCESS
    path = result.path
    steps = np.asarray(path.num_steps, dtype=float)
    length = np.asarray(path.path_length, dtype=float)
    turns = np.asarray(path.num_turns, dtype=float)
    curvature = np.where(steps > 0, np.asarray(path.curvature_sum) / np.maximum(steps, 1), 0.0)
    metrics = {
        "episodes": int(outcome.size),
        "success_rate": float(np.mean(success)),
        "collision_rate": float(np.mean(outcome == Outcome.COLLISION)),
        "timeout_rate": float(np.mean(outcome == Outcome.TIMEOUT)),
        "mean_return": _mean(result.episode_return),
        "time_s": _mean(steps[success] * action_duration),
        "path_length_m": _mean(length[success]),
        "turns": _mean(turns[success]),
        "average_curvature": _mean(curvature[success]),
    }
    if shortest_length:
        metrics["length_ratio"] = _mean(length[success] / shortest_length)
        metrics["spl"] = float(
            np.mean(np.where(success, shortest_length / np.maximum(length, shortest_length), 0.0))
        )
    return metrics


def aggregate(per_seed: list[dict[str, float]]) -> dict[str, dict[str, float]]:
    """mean and sample std over seeds of every metric."""
    out = {}
    for key in per_seed[0]:
        values = np.array([m[key] for m in per_seed], dtype=float)
        finite = values[np.isfinite(values)]
        out[key] = {
            "mean": float(np.mean(finite)) if finite.size else float("nan"),
            "std": float(np.std(finite, ddof=1)) if finite.size > 1 else 0.0,
            "n": int(finite.size),
        }
    return out


def _episode_limit(env) -> int:
    """The env's time-out in steps (its robot config's), 800 if it does not say."""
    robot = getattr(getattr(env, "config", None), "robot", None)
    return int(getattr(robot, "max_episode_steps", 800))


def evaluate_and_write(out: Path, agent, env, result, num_episodes: int, run_config):
    """Greedy evaluation of every seed; writes eval.json and eval_paths.npz."""
    max_steps = _episode_limit(env) + 1
    evaluate = make_evaluate(env, agent.greedy_action, num_episodes, max_steps)
    num_seeds = run_config.num_seeds
    keys = np.stack(
        [np.asarray(jax.random.PRNGKey(10_000 + run_config.seed + k)) for k in range(num_seeds)]
    )
    results = jax.device_get(jax.jit(jax.vmap(evaluate))(result.state.params, keys))
    shortest = getattr(env, "shortest_length", None)
    shortest = float(shortest) if np.ndim(shortest) == 0 and shortest else None
    per_seed = []
    for k in range(num_seeds):
        seed_result = jax.tree_util.tree_map(lambda x, k=k: x[k], results)
        per_seed.append(episode_metrics(seed_result, shortest))
    evaluation = {
        "episodes_per_seed": num_episodes,
        "seeds": [run_config.seed + k for k in range(num_seeds)],
        "per_seed": per_seed,
        "aggregate": aggregate(per_seed),
        "converged_at": result.converged_at,
        "threshold": run_config.success_threshold,
        "convergence_definition": (
            f"first chunk after which the moving success rate over the last "
            f"{run_config.success_window} training episodes stays >= "
            f"{run_config.success_threshold} until the end of training"
        ),
        "train_wall_s": result.wall_s,
        "train_env_steps": int(np.max(np.asarray(result.state.env_steps))),
        "shortest_length_m": shortest,
    }
    (out / "eval.json").write_text(json.dumps(_nan_to_none(evaluation), indent=2))
    np.savez_compressed(
        out / "eval_paths.npz", poses=np.asarray(results.poses), outcome=results.outcome
    )
    return evaluation


def write_figures(out: Path, env, result, evaluation, label: str) -> None:
    """reward_curve.png (training) and paths.png (first evaluation episode per seed).

    reward_curve.png: the chunk mean return (left) beside the moving success rate
    (right; the dashed line is the convergence threshold, named in the legend), one
    line per seed. Read them together: a return that falls while success rises is a
    policy that stops collecting per-step reward by circling and starts finishing
    episodes. paths.png: seed k in the same colour as its curves, the outcome of the
    episode in its label.
    """
    from envs import render
    from nddqn_jax.presets import label as display_label

    name = display_label(label)
    history = result.history
    seeds = sorted({row["seed"] for row in history})
    styles = render.trajectory_styles([f"seed {seed}" for seed in seeds])
    fig = render._figure((10.0, 3.6))
    ax_ret, ax_succ = fig.subplots(1, 2)
    for seed in seeds:
        rows = [r for r in history if r["seed"] == seed]
        steps = [r["env_steps"] for r in rows]
        colour = styles[f"seed {seed}"]["color"]
        ax_ret.plot(steps, [r["mean_return"] for r in rows], lw=1, color=colour)
        ax_succ.plot(
            steps, [r["moving_success"] for r in rows], lw=1, color=colour, label=f"seed {seed}"
        )
    threshold = evaluation["threshold"]
    ax_succ.axhline(threshold, color="0.5", ls="--", lw=1, label=f"success threshold {threshold:g}")
    ax_ret.set(xlabel="env steps", ylabel="mean episode return", title=f"{name}: return")
    ax_succ.set(
        xlabel="env steps",
        ylabel="moving success rate",
        ylim=(-0.02, 1.02),
        title=f"{name}: success (last 100 episodes)",
    )
    handles, labels = ax_succ.get_legend_handles_labels()
    if len(seeds) > 10:  # only the threshold: ten seeds' entries are unreadable anyway
        handles, labels = handles[-1:], labels[-1:]
    fig.tight_layout()
    # One legend for both panels, right of them (bbox_inches="tight" keeps it).
    fig.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.0, 0.95), fontsize=8)
    fig.savefig(out / "reward_curve.png", dpi=110, bbox_inches="tight")

    with np.load(out / "eval_paths.npz") as data:
        poses, outcome = data["poses"], data["outcome"]  # [S, T+1, N, 3], [S, N]
    trajectories, colours = {}, {}
    for k, seed in enumerate(seeds[:5]):
        track = poses[k, :, 0, :2]
        key = f"seed {seed} ({outcome_name(int(outcome[k, 0]))})"
        trajectories[key] = track[np.all(np.isfinite(track), axis=1)]
        colours[key] = styles[f"seed {seed}"]["color"]
    scene = env.scene_drawing() if hasattr(env, "scene_drawing") else {}
    render.render_topdown(
        out / "paths.png",
        trajectories=trajectories,
        colours=colours,
        title=f"{name}: first greedy evaluation episode per seed",
        **scene,
    )


def write_summary(out: Path, algo: str, env_name: str, result, evaluation, run_config) -> str:
    """summary.md of a run (mean ± sample std over seeds); returns its text."""
    agg = evaluation["aggregate"]

    def cell(key: str, digits: int = 3) -> str:
        if key not in agg or not math.isfinite(agg[key]["mean"]):
            return "n/a"
        m, s = agg[key]["mean"], agg[key]["std"]
        return f"{m:.{digits}g} ± {s:.{digits}g}" if agg[key]["n"] > 1 else f"{m:.{digits}g}"

    lines = [
        f"# {label(algo)} on {env_name}",
        "",
        f"Seeds {evaluation['seeds']}; {evaluation['train_env_steps']} env steps per seed in "
        f"{result.wall_s:.1f} s wall-clock; greedy evaluation over "
        f"{evaluation['episodes_per_seed']} episodes per seed (mean ± std over seeds).",
        "",
        "| metric | value |",
        "|---|---|",
    ]
    for key in METRICS:
        if key in agg:
            lines.append(f"| {key} | {cell(key)} |")
    lines.append("")
    lines.append(f"Convergence: {evaluation['convergence_definition']}.")
    for seed, conv in zip(evaluation["seeds"], evaluation["converged_at"], strict=True):
        if conv is None:
            lines.append(f"- seed {seed}: not reached")
        else:
            lines.append(
                f"- seed {seed}: {conv['env_steps']} env steps, {conv['total_episodes']} "
                f"episodes, {conv['wall_s']:.1f} s"
            )
    text = "\n".join(lines) + "\n"
    (out / "summary.md").write_text(text)
    return text


def write_comparison(run_dir: Path, algos: list[str], env_name: str) -> str:
    """comparison.md from `run_dir/<algo>/eval.json` of each algorithm; returns it.

    Every metric is mean ± 95 % CI over seeds of the per-seed greedy evaluation; the
    env steps per seed and the wall-clock of each algorithm's training are listed so
    that the rows can be read at equal env steps.
    """
    run_dir = Path(run_dir)
    evaluations = {}
    for algo in algos:
        path = run_dir / algo / "eval.json"
        if not path.is_file():
            raise FileNotFoundError(f"{path} is missing: did the {algo} run finish?")
        evaluations[algo] = json.loads(path.read_text())

    def value(metrics: dict[str, Any], key: str) -> float:
        v = metrics.get(key)
        return math.nan if v is None else float(v)

    present = [
        key for key in METRICS if any(key in m for e in evaluations.values() for m in e["per_seed"])
    ]
    steps = sorted({e["train_env_steps"] for e in evaluations.values()})
    lines = [
        f"# NDDQN vs baselines on {env_name}",
        "",
        "Greedy evaluation of every seed after training; mean ± 95 % confidence interval "
        "over seeds (Student t, n - 1 degrees of freedom; path metrics over successful "
        "episodes only, `[k of n finite]` when some seeds had none). "
        + (
            f"Every algorithm trained for the same {steps[0]} env steps per seed."
            if len(steps) == 1
            else f"The env-step budgets per seed differ ({steps}; PPO rounds up to whole "
            f"rollouts), by {100 * (steps[-1] / steps[0] - 1):.1f} % at most."
        ),
        "",
        "| metric | " + " | ".join(label(a) for a in algos) + " |",
        "|---|" + "---|" * len(algos),
    ]
    for key in present:
        cells = [
            stats.format_values([value(m, key) for m in evaluations[a]["per_seed"]]) for a in algos
        ]
        lines.append(f"| {key} | " + " | ".join(cells) + " |")
    conv_cells = []
    for a in algos:
        conv = evaluations[a].get("converged_at") or []
        conv_cells.append(
            stats.summarize_steps(None if c is None else c["env_steps"] for c in conv).text()
        )
    lines.append("| convergence (env steps) | " + " | ".join(conv_cells) + " |")
    lines.append("| seeds | " + " | ".join(str(len(evaluations[a]["seeds"])) for a in algos) + " |")
    lines.append(
        "| env steps per seed | "
        + " | ".join(str(evaluations[a]["train_env_steps"]) for a in algos)
        + " |"
    )
    lines.append(
        "| training wall-clock (s, all seeds) | "
        + " | ".join(f"{evaluations[a]['train_wall_s']:.1f}" for a in algos)
        + " |"
    )
    definition = next(iter(evaluations.values())).get("convergence_definition", "")
    lines += [
        "",
        f"Convergence: {definition}; mean ± CI over the seeds that converged, the others "
        "counted as not reached.",
        "Wall-clock is the training time of all seeds of one algorithm trained together "
        "(compilation included), on this machine.",
    ]
    text = "\n".join(lines) + "\n"
    (run_dir / "comparison.md").write_text(text)
    return text
