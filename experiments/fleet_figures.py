"""Pictures of recorded fleet episodes (`fleet_paths.npz`): the paths figure and the replay.

- `write_paths_figure`: `fleet_paths.png`, one panel per recorded fleet episode of a
  seed. The scene (`envs.render.draw_scene`: E1's boxes and walls, the tour's points
  as stars), each robot's path in its own colour, its start (a triangle) and end (a
  dot; a cross where a robot–robot collision ended it, a diamond for a wall or box),
  and *time marks*: a small dot with the step's number every `every` steps (10 by
  default) on each path, so marks with the same number show where the robots were at
  the same time (`time_marks` computes them).
- `animate_fleet`: one fleet episode as an animation (GIF through matplotlib's Pillow
  writer, or MP4 through ffmpeg): every robot a disc with its heading in its own
  colour, its path so far, the step in the title; a robot whose first episode has
  ended shows its end marker and stays there, faded. No range beams are drawn.
- `replay_fleet`: what `python -m experiments.replay` does for a fleet run.

Host-side matplotlib (Agg, no pyplot); the arrays are those of `experiments.fleet_paths`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from envs.outcomes import Outcome
from envs.outcomes import name as outcome_name
from experiments import fleet_paths

TIME_MARK_STEPS = 10  # a time mark every this many steps
# Robot k's colour: tab10 without its pink and green (close to the goal's magenta and
# the start's lime green); robots beyond the ninth repeat them with dashed paths.
COLOURS = (
    "tab:blue",
    "tab:orange",
    "tab:red",
    "tab:purple",
    "tab:brown",
    "tab:cyan",
    "tab:olive",
    "tab:gray",
    "navy",
)
ROBOT_COLLISION_MARKER = "X"
STATIC_COLLISION_MARKER = "D"


def robot_style(robot: int) -> dict[str, Any]:
    """`ax.plot` keywords (color, linestyle) of robot `robot`'s path."""
    return {
        "color": COLOURS[robot % len(COLOURS)],
        "linestyle": "-" if robot < len(COLOURS) else "--",
    }


def time_marks(
    poses: np.ndarray, every: int = TIME_MARK_STEPS
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each robot's time marks in one fleet episode, `poses [T+1, K, 3]`: a list of K
    `(steps [M] int, xy [M, 2])`, the steps `every, 2 every, ...` at which the robot's
    recorded pose is finite (its first episode still ran) and its position then."""
    if every < 1:
        raise ValueError(f"time marks need every >= 1 steps, got {every}")
    poses = np.asarray(poses, dtype=float)
    steps = np.arange(every, poses.shape[0], every)
    marks = []
    for k in range(poses.shape[1]):
        finite = np.all(np.isfinite(poses[steps, k]), axis=-1)
        marks.append((steps[finite], poses[steps[finite], k, :2]))
    return marks


def end_marker(outcome: int, robot_collision: bool) -> str:
    """The marker of a robot's end: a cross for a robot–robot collision, a diamond for a
    collision with the scene, a dot otherwise (success, time-out, unfinished)."""
    if int(outcome) != Outcome.COLLISION:
        return "o"
    return ROBOT_COLLISION_MARKER if robot_collision else STATIC_COLLISION_MARKER


def draw_scene(ax, drawing: dict[str, Any]) -> None:
    """E1's scene on `ax` from `env.scene_drawing()`: obstacles, the tour's points (its
    start `S` among them: each robot starts at its own point) and the extent."""
    from envs import render

    render.draw_scene(
        ax,
        occupancy=drawing.get("occupancy"),
        boxes=drawing.get("boxes", ()),
        circles=drawing.get("circles", ()),
    )
    targets = drawing.get("targets", {})
    if not isinstance(targets, dict):
        targets = {f"T{k + 1}": p for k, p in enumerate(targets)}
    if drawing.get("start") is not None:
        targets = {"S": drawing["start"], **targets}
    render._draw_targets(ax, targets, drawing.get("goal_radius"))
    render.set_extent(ax, drawing.get("extent"), drawing.get("occupancy"))
    ax.set_aspect("equal")


def draw_fleet_episode(
    ax,
    poses: np.ndarray,
    outcome: np.ndarray,
    robot_collision: np.ndarray,
    every: int = TIME_MARK_STEPS,
) -> None:
    """Every robot's path of one fleet episode (`poses [T+1, K, 3]`, `outcome` and
    `robot_collision` `[K]`) with its start, end and time marks, on a drawn scene."""
    marks = time_marks(poses, every)
    for k in range(poses.shape[1]):
        track = fleet_paths.robot_track(poses, k)
        if not len(track):
            continue
        style = robot_style(k)
        colour = style["color"]
        ax.plot(track[:, 0], track[:, 1], lw=1.6, zorder=3, label=f"robot {k}", **style)
        ax.plot(*track[0, :2], "^", color=colour, mec="black", mew=0.7, ms=8, zorder=6)
        marker = end_marker(outcome[k], robot_collision[k])
        size = 7 if marker == "o" else 10
        ax.plot(*track[-1, :2], marker, color=colour, mec="black", mew=0.8, ms=size, zorder=7)
        steps, xy = marks[k]
        ax.plot(xy[:, 0], xy[:, 1], "o", color=colour, mec="black", mew=0.4, ms=3.5, zorder=5)
        for step, (x, y) in zip(steps, xy, strict=True):
            ax.annotate(str(int(step)), (x, y), textcoords="offset points", xytext=(3, 3),
                        fontsize=6, color=colour, zorder=8)  # fmt: skip


def _legend_handles(num_robots: int, every: int) -> list:
    from matplotlib.lines import Line2D

    handles = [
        Line2D([], [], lw=1.6, label=f"robot {k}", **robot_style(k)) for k in range(num_robots)
    ]
    grey = {"color": "0.6", "mec": "black", "ls": "none"}
    handles += [
        Line2D([], [], marker="^", ms=8, label="start", **grey),
        Line2D([], [], marker="o", ms=7, label="end (success, time-out)", **grey),
        Line2D([], [], marker=ROBOT_COLLISION_MARKER, ms=9, label="robot–robot collision", **grey),
        Line2D([], [], marker=STATIC_COLLISION_MARKER, ms=8, label="wall/box collision", **grey),
        Line2D([], [], marker="o", ms=3.5, label=f"every {every} steps (step no.)", **grey),
    ]
    return handles


def write_paths_figure(
    path: Path,
    env,
    paths: dict[str, Any],
    seed_index: int = 0,
    every: int = TIME_MARK_STEPS,
) -> Path:
    """`fleet_paths.png`: one panel per recorded fleet episode of seed `seed_index`
    (`fleet_paths.read`'s `paths`) on `env`'s scene; returns the file."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from envs import render

    poses = paths["poses"][seed_index]  # [T+1, E, K, 3]
    count, num_robots = poses.shape[1], poses.shape[2]
    cols = min(count, 2)
    rows = -(-count // cols)
    fig = render._figure((5.2 * cols + 2.6, 5.2 * rows + 0.6))
    FigureCanvasAgg(fig)
    drawing = dict(env.scene_drawing())
    seed = int(paths["seeds"][seed_index])
    for e in range(count):
        ax = fig.add_subplot(rows, cols, e + 1)
        draw_scene(ax, drawing)
        outcome = paths["outcome"][seed_index, e]
        draw_fleet_episode(ax, poses[:, e], outcome, paths["robot_collision"][seed_index, e], every)
        done = ", ".join(outcome_name(int(o)) for o in outcome)
        ax.set_title(f"fleet episode {e + 1}: {done}", fontsize=8)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    fig.suptitle(
        f"{paths['policy']}, seed {seed}: {num_robots} robots on {paths['env']}", fontsize=9
    )
    fig.legend(handles=_legend_handles(num_robots, every), loc="center right", fontsize=7)
    fig.subplots_adjust(right=1 - 2.4 / (5.2 * cols + 2.6), top=1 - 0.5 / (5.2 * rows + 0.6))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def frame_indices(num_poses: int, stride: int) -> list[int]:
    """The time rows drawn: every `stride`-th one and always the last."""
    frames = list(range(0, num_poses, stride))
    if frames[-1] != num_poses - 1:
        frames.append(num_poses - 1)
    return frames


def animate_fleet(
    path: Path,
    env,
    poses: np.ndarray,
    outcome: np.ndarray,
    robot_collision: np.ndarray,
    *,
    title: str,
    fmt: str = "gif",
    fps: float = 8.0,
    stride: int = 1,
    dpi: int = 80,
) -> int:
    """Write one fleet episode's animation (`poses [T+1, K, 3]`, trailing all-NaN rows
    allowed; `outcome`, `robot_collision` `[K]`); returns the number of frames."""
    from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.patches import Circle

    from envs import render

    radius = env.config.robot.radius
    num_robots = poses.shape[1]
    tracks = [fleet_paths.robot_track(poses, k) for k in range(num_robots)]
    length = max(len(t) for t in tracks)
    fig = render._figure((6.0, 6.0))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    draw_scene(ax, dict(env.scene_drawing()))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    trails, bodies, headings, ends = [], [], [], []
    for k, track in enumerate(tracks):
        style = robot_style(k)
        (trail,) = ax.plot([], [], lw=1.6, zorder=3, **style)
        body = Circle(tuple(track[0, :2]), radius, color=style["color"], alpha=0.85, zorder=6)
        ax.add_patch(body)
        (heading,) = ax.plot([], [], "-", color="white", lw=1.8, zorder=7)
        marker = end_marker(outcome[k], robot_collision[k])
        (end,) = ax.plot([], [], marker, color=style["color"], mec="black", ms=9, zorder=8)
        trails.append(trail)
        bodies.append(body)
        headings.append(heading)
        ends.append(end)
    text = ax.set_title(title, fontsize=8)
    frames = frame_indices(length, stride)

    def update(t: int):
        for k, track in enumerate(tracks):
            i = min(t, len(track) - 1)
            x, y, theta = track[i]
            trails[k].set_data(track[: i + 1, 0], track[: i + 1, 1])
            bodies[k].center = (x, y)
            headings[k].set_data([x, x + radius * np.cos(theta)], [y, y + radius * np.sin(theta)])
            ended = int(outcome[k]) != Outcome.UNFINISHED
            bodies[k].set_alpha(0.35 if ended and t > len(track) - 1 else 0.85)
            mark = ended and t >= len(track) - 1
            ends[k].set_data([x] if mark else [], [y] if mark else [])
        text.set_text(f"{title}\nstep {t}/{length - 1}")
        return (*trails, *bodies, *headings, *ends, text)

    animation = FuncAnimation(fig, update, frames=frames, interval=1000.0 / fps, blit=False)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = PillowWriter(fps=fps) if fmt == "gif" else FFMpegWriter(fps=fps)
    animation.save(str(path), writer=writer, dpi=dpi)
    return len(frames)


def replay_fleet(args, run_dir: Path) -> list[Path]:
    """`python -m experiments.replay` on a fleet run: one animation per recorded fleet
    episode asked for (`args.seed`, `args.episodes`, `args.format` gif or mp4,
    `args.fps`, `args.stride`, `args.out`); returns the files written."""
    fmt = str(args.format).lower()
    if fmt == "html":
        raise ValueError("--format html shows one robot; a fleet run replays as gif or mp4")
    paths = fleet_paths.read(run_dir)
    seeds = [int(s) for s in paths["seeds"]]
    seed = seeds[0] if args.seed is None else args.seed
    if seed not in seeds:
        raise ValueError(
            f"--seed {seed} is not a recorded seed of {run_dir} (its seeds: "
            f"{', '.join(map(str, seeds))})"
        )
    k = seeds.index(seed)
    poses = paths["poses"][k]  # [T+1, E, K, 3]
    count = min(args.episodes, poses.shape[1])
    env = fleet_paths.make_env(paths)
    out_dir = Path(args.out) if args.out else Path(run_dir) / "replays"
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for e in range(count):
        outcome = paths["outcome"][k, e]
        results = ", ".join(outcome_name(int(o)) for o in outcome)
        title = f"{paths['policy']} · seed {seed} · fleet episode {e + 1}: {results}"
        path = out_dir / f"replay_seed{seed}_ep{e + 1}.{fmt}"
        frames = animate_fleet(
            path, env, poses[:, e], outcome, paths["robot_collision"][k, e], title=title,
            fmt=fmt, fps=args.fps, stride=args.stride,
        )  # fmt: skip
        print(f"wrote {path} ({frames} frames, {poses.shape[2]} robots: {results})")
        written.append(path)
    return written
