"""The figures of a run's evaluation: reward_curve.png, paths.png and held_out_paths.png."""

from __future__ import annotations

from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np

from envs.outcomes import name as outcome_name
from experiments.eval_metrics import episode_spl

HELD_OUT_FIGURE = "held_out_paths.png"
HELD_OUT_PANELS = 6  # 2 x 3


def held_out_episodes(layouts, count: int = HELD_OUT_PANELS) -> list[int]:
    """The first `count` episodes (their indices) whose layouts all differ: one per
    layout, in episode order; fewer when the episodes use fewer layouts."""
    chosen, seen = [], set()
    for k, layout in enumerate(np.asarray(layouts).tolist()):
        if layout not in seen and len(chosen) < count:
            seen.add(layout)
            chosen.append(k)
    return chosen


class HeldOutFigure(NamedTuple):
    """What `write_held_out_paths` drew: the matplotlib Figure (one axes per panel) and
    the episodes of its panels (indices into the section's episodes)."""

    figure: Any
    episodes: list[int]


def write_held_out_paths(path: Path, env, results) -> HeldOutFigure:
    """held_out_paths.png: the first seed's greedy episodes of a layout pool's
    evaluation `results` (a batched `EvalResult`, [S, ...] leaves, with `layout`), the
    first `HELD_OUT_PANELS` that use distinct layouts (`held_out_episodes`), one panel
    each in a 2 x 3 grid (unused panels removed): the episode's layout
    (`env.scene_drawing(layout)`: boxes and walls, or occupied cells), its start
    (square), its goal (star, with the goal radius), the driven path, the movers'
    tracks where the env has movers; the title names the episode, the layout, the
    outcome and the episode's SPL (n/a without a shortest path)."""
    from envs import render

    first = jax.tree_util.tree_map(lambda x: np.asarray(x)[0], results)  # the first seed
    episodes = held_out_episodes(first.layout)
    spl = np.full(first.outcome.shape, np.nan)
    if first.shortest is not None:
        spl = episode_spl(first.outcome, first.shortest, first.path.path_length)
    fig = render._figure((13.0, 8.6))
    axes = fig.subplots(2, HELD_OUT_PANELS // 2).ravel()
    for ax, k in zip(axes, episodes, strict=False):
        layout = int(first.layout[k])
        track = first.poses[:, k, :2]
        track = track[np.all(np.isfinite(track), axis=1)]
        scene = {
            **env.scene_drawing(layout),
            "start": tuple(float(v) for v in track[0]),
            "targets": {"G": tuple(float(v) for v in first.target[k][:2])},
        }
        if first.movers is not None:
            scene["movers"] = first.movers[:, k]
        score = "n/a" if not np.isfinite(spl[k]) else f"{spl[k]:.2f}"
        outcome = outcome_name(int(first.outcome[k]))
        outcome = {"timeout": "time-out"}.get(outcome, outcome)
        render.draw_topdown(
            ax,
            **scene,
            trajectories={"greedy path": track},
            colours={"greedy path": "tab:blue"},
            legend=False,
            title=f"episode {k}, layout {layout}: {outcome}, SPL {score}",
        )
        ax.title.set_fontsize(9)
    for ax in axes[len(episodes) :]:
        fig.delaxes(ax)
    fig.suptitle(
        "Greedy policy (first seed) on held-out layouts: the first episodes with distinct "
        "layouts (S start, G goal)"
    )
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    return HeldOutFigure(fig, episodes)


def write_figures(out: Path, env, result, evaluation, label: str) -> None:
    """reward_curve.png (training) and paths.png (first evaluation episode per seed).

    reward_curve.png: the chunk mean return (left) beside the moving success rate
    (right; the dashed line is the convergence threshold, named in the legend), one
    line per seed. A run with greedy evaluations during training (`greedy.csv` in
    `out`) also shows their success in the right panel (dotted, a dot per evaluation,
    the seed's colour): the greedy policy the stop rule judged, which the exploring
    training success understates. Read the panels together: a return that falls while
    success rises is a policy that stops collecting per-step reward by circling and
    starts finishing episodes. paths.png: seed k in the same colour as its curves, the
    outcome of the episode in its label; an env with moving obstacles also shows their
    tracks in the first seed's episode (thin grey lines from an open circle).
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
    greedy = _greedy_success(out)
    for k, seed in enumerate(sorted(greedy)):
        steps, success = greedy[seed]
        colour = styles.get(f"seed {seed}", {}).get("color", "0.3")
        label = "greedy evaluations (greedy.csv)" if k == 0 else None
        ax_succ.plot(steps, success, ":", marker="o", ms=3, lw=1, color=colour, label=label)
    threshold = evaluation["threshold"]
    ax_succ.axhline(threshold, color="0.5", ls="--", lw=1, label=f"success threshold {threshold:g}")
    ax_ret.set(xlabel="env steps", ylabel="mean episode return", title=f"{name}: return")
    ax_succ.set(
        xlabel="env steps",
        ylabel="success rate",
        ylim=(-0.02, 1.02),
        title=f"{name}: success (training: last 100 episodes"
        + ("; greedy evaluations dotted)" if greedy else ")"),
    )
    handles, labels = ax_succ.get_legend_handles_labels()
    if len(seeds) > 10:  # ten seeds' entries are unreadable anyway: greedy and threshold only
        handles, labels = handles[-1 - bool(greedy) :], labels[-1 - bool(greedy) :]
    fig.tight_layout()
    # One legend for both panels, right of them (bbox_inches="tight" keeps it).
    fig.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.0, 0.95), fontsize=8)
    fig.savefig(out / "reward_curve.png", dpi=110, bbox_inches="tight")

    with np.load(out / "eval_paths.npz") as data:
        poses, outcome = data["poses"], data["outcome"]  # [S, T+1, N, 3], [S, N]
        # [S, T+1, N, M, 2]: the movers of the first seed's first episode (drawn).
        movers = data["movers"][0, :, 0] if "movers" in data else None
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
        title=f"{name}: first greedy evaluation episode per seed"
        + ("; moving obstacles of the first" if movers is not None and len(seeds) > 1 else ""),
        movers=movers,
        **scene,
    )


def _greedy_success(out: Path) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """seed -> (env steps, success rate) of the run's greedy evaluations during training
    (`out/greedy.csv`, in chunk order); empty when it has none."""
    from experiments.outputs import read_csv

    path = out / "greedy.csv"
    if not path.is_file() or path.stat().st_size == 0:
        return {}
    rows = read_csv(path)
    if not len(rows.get("seed", ())):
        return {}
    curves = {}
    for seed in sorted({int(s) for s in rows["seed"]}):
        mine = rows["seed"] == seed
        order = np.argsort(rows["chunk"][mine], kind="stable")
        curves[seed] = (
            rows["env_steps"][mine][order].astype(float),
            rows["success_rate"][mine][order].astype(float),
        )
    return curves
