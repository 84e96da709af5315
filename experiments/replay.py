"""`python -m experiments.replay RUN_DIR [--out DIR] [--seed K] [--episodes N] [--format F]`.

Replays a run's greedy evaluation episodes (`eval_paths.npz`: poses `[S, T+1, N, 3]`,
NaN after an episode's end, and the outcomes) in the run's evaluation env, rebuilt
from `config.json` as `experiments.outputs.make_eval_env` does:

- `gif` (default): an animated top-down view (`envs.render.draw_scene`: the map or the
  arena, the start, the targets), the path so far, the robot's disc and heading and
  its range beams, one frame per step (matplotlib's animation with the Pillow writer);
- `mp4`: the same through ffmpeg (only where `ffmpeg` is on the PATH);
- `html`: MJX scenes (E1/E2) only, brax's 3-D viewer (`envs.render.rollout_html`);
  the page loads the viewer's script from a CDN, so it needs a network to display.

One file per episode, `<out>/replay_seed<K>_ep<E>.<format>` (`--out` default
`RUN_DIR/replays`). E2's moving cylinders come from eval_paths.npz's `movers` (runs
evaluated before it recorded them show none). What it does not record is not drawn:
for a random-map pool (`grid*-random`), which map an episode had (its first map is
drawn).

A fleet run (`python -m experiments.fleet`: config.json's env `e1-fleet`, or a
directory holding `fleet_paths.npz` without config.json, as a baseline-only run
writes) replays its recorded fleet episodes instead (`experiments.fleet_figures`):
every robot a disc with its heading in its own colour and its path so far, one file
per fleet episode (`--episodes`, from the first of the recorded ones), gif or mp4.
Errors are one line `error: ...` and exit code 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from envs.outcomes import name as outcome_name
from experiments import cli

FORMATS = ("gif", "mp4", "html")


def build_parser() -> argparse.ArgumentParser:
    p = cli.Parser(
        prog="python -m experiments.replay",
        description="Animate a run's greedy evaluation episodes (GIF, MP4, or brax's HTML "
        "viewer for the MJX scenes).",
    )
    p.add_argument(
        "run_dir",
        help="a run directory (holds config.json and eval_paths.npz), or a folder of runs "
        "such as runs/e1 (its newest run)",
    )
    p.add_argument("--out", default=None, help="output directory (default RUN_DIR/replays)")
    p.add_argument(
        "--seed", type=int, default=None, help="which of the run's seeds (default: first)"
    )
    p.add_argument(
        "--episodes", type=int, default=1, help="how many evaluation episodes, from the first"
    )
    p.add_argument("--format", default="gif", help="gif, mp4 or html (MJX scenes)")
    p.add_argument("--fps", type=float, default=8.0, help="frames per second (gif, mp4)")
    p.add_argument(
        "--stride",
        type=int,
        default=1,
        help="draw every k-th step (the last one always): a GIF takes about 0.1 s per frame "
        "to draw, so a long episode draws faster with --stride 4",
    )
    p.add_argument("--no-rays", action="store_true", help="do not draw the range beams")
    return p


def episode_poses(poses: np.ndarray, seed_index: int, episode: int) -> np.ndarray:
    """`[T'+1, 3]` poses of one evaluation episode: the start, then after each step."""
    track = np.asarray(poses[seed_index, :, episode, :], dtype=float)
    return track[np.all(np.isfinite(track), axis=1)]


def frame_indices(num_poses: int, stride: int) -> list[int]:
    """The poses drawn: every `stride`-th one and always the last."""
    frames = list(range(0, num_poses, stride))
    if frames[-1] != num_poses - 1:
        frames.append(num_poses - 1)
    return frames


def beam_ranges(env, poses: np.ndarray) -> np.ndarray | None:
    """True ranges `[..., S]` at poses `[..., 3]` (NaN poses give NaN), or None if the
    env has no `ranges_at`. One jitted call for all of them."""
    ranges_at = getattr(env, "ranges_at", None)
    if ranges_at is None:
        return None
    import jax
    import jax.numpy as jnp

    poses = np.asarray(poses, dtype=np.float32)
    finite = np.all(np.isfinite(poses), axis=-1)
    flat = np.where(finite[..., None], poses, 0.0).reshape(-1, 3)
    ranges = np.asarray(jax.jit(lambda p: ranges_at(p))(jnp.asarray(flat)), dtype=float)
    ranges = ranges.reshape(*poses.shape[:-1], -1)
    ranges[~finite] = np.nan
    return ranges


def animate(
    path: Path,
    env,
    poses: np.ndarray,
    *,
    title: str,
    fmt: str = "gif",
    fps: float = 8.0,
    stride: int = 1,
    ranges: np.ndarray | None = None,
    movers: np.ndarray | None = None,
    dpi: int = 80,
) -> int:
    """Write one episode's top-down animation; returns the number of frames.

    `poses [T+1, 3]`; `ranges [T+1, S]` (`beam_ranges`) draws the range beams;
    `movers [T+1, M, 2]` the moving obstacles (E2) at each step."""
    from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Circle

    from envs import render

    scene = dict(env.scene_drawing()) if hasattr(env, "scene_drawing") else {}
    robot = env.config.robot
    fig = render._figure((6.0, 6.0))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    render.draw_scene(
        ax,
        occupancy=scene.get("occupancy"),
        boxes=scene.get("boxes", ()),
        circles=scene.get("circles", ()),
    )
    start = scene.get("start")
    if start is not None:
        ax.plot([start[0]], [start[1]], render.START_MARKER, color=render.START_COLOUR,
                markeredgecolor="black", markeredgewidth=0.8, markersize=11, zorder=5)  # fmt: skip
        ax.annotate("S", (start[0], start[1]), textcoords="offset points", xytext=(6, 6),
                    weight="bold")  # fmt: skip
    targets = scene.get("targets", {})
    targets = (
        targets if isinstance(targets, dict) else {f"T{k + 1}": p for k, p in enumerate(targets)}
    )
    goal_radius = scene.get("goal_radius")
    for label, point in targets.items():
        ax.plot([point[0]], [point[1]], "*", color=render.GOAL_COLOUR, markeredgecolor="black",
                markeredgewidth=0.6, markersize=14, zorder=5)  # fmt: skip
        ax.annotate(label, (point[0], point[1]), textcoords="offset points", xytext=(6, 6))
        if goal_radius:
            ax.add_patch(Circle(tuple(point[:2]), goal_radius, fill=False, color=render.GOAL_COLOUR,
                                ls="--"))  # fmt: skip
    extent = scene.get("extent")
    if extent is None and scene.get("occupancy") is not None:
        height, width = np.asarray(scene["occupancy"]).shape
        extent = (0.0, float(width), 0.0, float(height))
    if extent is None:
        lo, hi = poses[:, :2].min(axis=0) - 1.0, poses[:, :2].max(axis=0) + 1.0
        extent = (lo[0], hi[0], lo[1], hi[1])
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")

    angles = np.asarray(robot.sensor_angles, dtype=float)
    (trail,) = ax.plot([], [], "-", color="tab:blue", lw=2, zorder=3)
    body = Circle((poses[0, 0], poses[0, 1]), robot.radius, color="tab:blue", alpha=0.8, zorder=6)
    ax.add_patch(body)
    (heading,) = ax.plot([], [], "-", color="white", lw=2, zorder=7)
    beams = LineCollection([], colors="tab:orange", linewidths=1.0, alpha=0.8, zorder=4)
    ax.add_collection(beams)
    text = ax.set_title(title)
    layout = getattr(getattr(env, "config", None), "layout", None)
    mover_radius = float(getattr(layout, "mover_radius", 0.25))
    mover_patches = []
    for m in range(0 if movers is None else movers.shape[1]):
        patch = Circle(tuple(movers[0, m]), mover_radius, color="0.35", alpha=0.8, zorder=5)
        ax.add_patch(patch)
        mover_patches.append(patch)
    frames = frame_indices(len(poses), stride)
    steps = len(poses) - 1

    def update(t: int):
        x, y, theta = poses[t]
        trail.set_data(poses[: t + 1, 0], poses[: t + 1, 1])
        body.center = (x, y)
        heading.set_data(
            [x, x + robot.radius * np.cos(theta)], [y, y + robot.radius * np.sin(theta)]
        )
        if ranges is not None:
            world = theta + angles
            ends = np.stack([x + ranges[t] * np.cos(world), y + ranges[t] * np.sin(world)], axis=1)
            beams.set_segments([[(x, y), tuple(end)] for end in ends])
        for m, patch in enumerate(mover_patches):
            if np.all(np.isfinite(movers[t, m])):
                patch.center = tuple(movers[t, m])
        text.set_text(f"{title}\nstep {t}/{steps}")
        return trail, body, heading, beams, text, *mover_patches

    animation = FuncAnimation(fig, update, frames=frames, interval=1000.0 / fps, blit=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = PillowWriter(fps=fps) if fmt == "gif" else FFMpegWriter(fps=fps)
    animation.save(str(path), writer=writer, dpi=dpi)
    return len(frames)


def replay(args) -> list[Path]:
    """Write the replays `args` asks for; returns the files written."""
    from experiments import outputs
    from experiments.export import read_run, run_seeds

    fmt = str(args.format).lower()
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {args.format!r}; choose gif, mp4 or html")
    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    if args.stride < 1:
        raise ValueError(f"--stride must be >= 1, got {args.stride}")
    if not args.fps > 0:
        raise ValueError(f"--fps must be > 0, got {args.fps}")
    from experiments import fleet_figures, fleet_paths

    given = Path(args.run_dir)
    if (given / fleet_paths.FILE).is_file() and not (given / "config.json").is_file():
        return fleet_figures.replay_fleet(args, given)
    run_dir, config = read_run(args.run_dir)
    if run_dir != Path(args.run_dir):
        print(f"the newest run in {args.run_dir}: {run_dir}")
    if config.get("experiment") == "fleet" or str(config.get("env", "")).endswith("-fleet"):
        return fleet_figures.replay_fleet(args, run_dir)
    paths_file = run_dir / "eval_paths.npz"
    if not paths_file.is_file():
        raise FileNotFoundError(
            f"{run_dir} has no eval_paths.npz (written by the evaluation after training)"
        )
    seeds = run_seeds(config)
    seed = seeds[0] if args.seed is None else args.seed
    if seed not in seeds:
        raise ValueError(
            f"--seed {seed} is not a seed of {run_dir} (its seeds: {', '.join(map(str, seeds))})"
        )
    if fmt == "mp4":
        from matplotlib.animation import FFMpegWriter

        if not FFMpegWriter.isAvailable():
            raise ValueError("--format mp4 needs ffmpeg on the PATH; use --format gif")
    if fmt == "html" and not str(config["env"]).startswith(("e1", "e2")):
        raise ValueError(
            f"--format html is brax's viewer of the MJX scenes (e1, e2); {config['env']} "
            "replays as gif or mp4"
        )
    with np.load(paths_file) as data:
        poses, outcome = data["poses"], data["outcome"]
        movers = data["movers"] if "movers" in data else None  # [S, T+1, N, M, 2] (E2)
    k = seeds.index(seed)
    if k >= poses.shape[0]:
        raise ValueError(
            f"{paths_file} holds {poses.shape[0]} seed(s), config.json lists {len(seeds)}"
        )
    count = min(args.episodes, poses.shape[2])
    run = outputs.Run(run_dir)
    env = outputs.make_eval_env(run)
    if str(config["env"]).endswith("-random"):
        import warnings

        warnings.warn(
            "eval_paths.npz does not record which map of the random pool an episode had; "
            "the pool's first map is drawn",
            stacklevel=2,
        )
    ranges = None if args.no_rays or fmt == "html" else beam_ranges(env, poses[k, :, :count])
    out_dir = Path(args.out) if args.out else run_dir / "replays"
    out_dir.mkdir(parents=True, exist_ok=True)
    from nddqn_jax.presets import label

    written = []
    for episode in range(count):
        track = episode_poses(poses, k, episode)
        beams = None if ranges is None else ranges[: len(track), episode]
        result = outcome_name(int(outcome[k, episode]))
        path = out_dir / f"replay_seed{seed}_ep{episode + 1}.{fmt}"
        if fmt == "html":
            from envs.render import rollout_html

            mover_xy = None if movers is None else movers[k, : len(track), episode]
            path.write_text(rollout_html(env, track, mover_xy))
            frames = len(track)
        else:
            title = (
                f"{label(str(config.get('algo', '?')))} on {config['env']} · seed {seed} · "
                f"episode {episode + 1}: {result}"
            )
            mover_xy = None if movers is None else movers[k, : len(track), episode]
            frames = animate(
                path, env, track, title=title, fmt=fmt, fps=args.fps, stride=args.stride,
                ranges=beams, movers=mover_xy,
            )  # fmt: skip
        print(f"wrote {path} ({frames} frames, {len(track) - 1} steps, {result})")
        written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    from experiments import cli

    args = build_parser().parse_args(argv)

    def body(_session: Any) -> int:
        replay(args)
        return 0

    return cli.run_cli("python -m experiments.replay", body)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
