"""Top-down pictures of a scene: obstacles, start, targets and labelled trajectories (PNG).

Scene-agnostic: a scene is given as any mix of an occupancy grid (the grid maps), axis-
aligned or rotated rectangles and circles (the MJX arenas E1/E2 and their moving
cylinders), so the paper's Figs. 7-11 all come from ``render_topdown`` (one map;
``draw_topdown`` draws the same picture on one panel of a larger figure). Uses
matplotlib's Agg backend (no display); host-side only, never inside jitted code.
At the end, the E1/E2 scenes (``envs/mjx/``): ``scene_drawing`` turns an
``envs.layouts.SceneLayout`` into those shapes, ``render_scene`` draws it, and
``rollout_html`` is brax's 3-D HTML viewer of an MJX rollout.

So that a reader can tell every trajectory apart: the start (a green triangle, never a
dark square that reads as an obstacle) and the goals (magenta stars) have colours no
trajectory is given; several trajectories are
drawn with decreasing widths and varied dash patterns (an earlier, wider line shows
around and through a later one on the same cells), each ends in a small dot, and the
legend sits outside the map.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

if TYPE_CHECKING:
    from envs.layouts import SceneLayout

# The paper's colours (Figs. 7-9): NDDQN blue, DQN yellow, PPO red; others cycle.
PAPER_COLOURS = {"NDDQN": "tab:blue", "DQN": "gold", "PPO": "tab:red"}
_CYCLE = (
    "tab:green",
    "tab:purple",
    "tab:orange",
    "tab:brown",
    "tab:cyan",
    "tab:olive",
    "tab:pink",
    "tab:gray",
)
# The start and goal markers: colours that no trajectory gets (`render_topdown` replaces
# a requested colour equal to one of them by a cycle colour).
START_COLOUR = "limegreen"
START_MARKER = "^"
GOAL_COLOUR = "magenta"
MARKER_COLOURS = (START_COLOUR, GOAL_COLOUR)
# Trajectory k of n: dash pattern k mod 4, width falling from 4.5 to 2 (one line: 2).
_DASHES = ("-", "--", "-.", ":")


class Box(NamedTuple):
    """A rectangle: centre ``(x, y)``, full side lengths ``(width, height)``, yaw (rad)."""

    x: float
    y: float
    width: float
    height: float
    yaw: float = 0.0


class Circle(NamedTuple):
    """A disc: centre ``(x, y)`` and radius, metres."""

    x: float
    y: float
    radius: float


def _figure(size_inches: tuple[float, float]):
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    # A bare Figure (no pyplot) never touches a GUI backend or global state.
    return Figure(figsize=size_inches)


def draw_scene(
    ax,
    *,
    occupancy: np.ndarray | None = None,
    boxes: Sequence[Box] = (),
    circles: Sequence[Circle] = (),
    grid_lines: bool = True,
    obstacle_colour: str = "black",
) -> None:
    """Draw obstacles on ``ax``: ``occupancy [H, W]`` bool (row 0 at y = 0, 1 m cells),
    ``boxes``, ``circles``."""
    from matplotlib.patches import Circle as CirclePatch
    from matplotlib.patches import Rectangle

    if occupancy is not None:
        occ = np.asarray(occupancy, dtype=bool)
        height, width = occ.shape
        ax.imshow(
            occ,
            origin="lower",
            extent=(0, width, 0, height),
            cmap="Greys",
            vmin=0,
            vmax=1,
            interpolation="nearest",
        )
        if grid_lines:
            ax.set_xticks(np.arange(width + 1), minor=True)
            ax.set_yticks(np.arange(height + 1), minor=True)
            ax.grid(which="minor", color="0.6", linewidth=0.4)
    for box in boxes:
        # Rectangle anchors at a corner; rotate about the centre.
        corner = np.array([-box.width / 2, -box.height / 2])
        c, s = np.cos(box.yaw), np.sin(box.yaw)
        anchor = np.array([box.x, box.y]) + np.array(
            [c * corner[0] - s * corner[1], s * corner[0] + c * corner[1]]
        )
        ax.add_patch(
            Rectangle(
                tuple(anchor),
                box.width,
                box.height,
                angle=float(np.degrees(box.yaw)),
                color=obstacle_colour,
            )
        )
    for circle in circles:
        # Obstacles look like obstacles (a blue disc would read as an NDDQN path).
        ax.add_patch(
            CirclePatch((circle.x, circle.y), circle.radius, color=obstacle_colour, alpha=0.55)
        )


def render_topdown(
    path: str | os.PathLike,
    *,
    occupancy: np.ndarray | None = None,
    boxes: Sequence[Box] = (),
    circles: Sequence[Circle] = (),
    start: Sequence[float] | None = None,
    targets: Mapping[str, Sequence[float]] | Sequence[Sequence[float]] = (),
    trajectories: Mapping[str, np.ndarray] = {},  # noqa: B006 (read-only)
    movers: np.ndarray | None = None,
    mover_radius: float | None = None,
    colours: Mapping[str, str] | None = None,
    goal_radius: float | None = None,
    extent: tuple[float, float, float, float] | None = None,
    title: str | None = None,
    size_inches: tuple[float, float] = (6.0, 6.0),
    dpi: int = 120,
) -> Path:
    """Save a top-down PNG of a scene with trajectories; returns the path written.

    Args:
      path: output ``.png`` (parent folders are created).
      occupancy, boxes, circles: the obstacles (see ``draw_scene``).
      start: ``(x, y)`` of the start, drawn as a green triangle labelled ``S``.
      targets: ``(x, y)`` points, or a mapping label -> point (``{"P1": (3, 4)}``);
        drawn as magenta stars with their labels.
      trajectories: label -> ``[T, 2+]`` array of positions (extra columns such as θ
        are ignored); drawn as lines (styles: ``trajectory_styles``) ending in a dot,
        named in a legend outside the map.
      movers: ``[T, M, 2]`` centres of M moving obstacles over time (NaN rows, e.g.
        after an episode's end, are dropped): each drawn as a thin line (``gid``
        ``"mover"``), its start an open circle (``"mover-start"``); with
        ``mover_radius``, the obstacle itself at its last position.
      colours: label -> matplotlib colour; default the paper's (NDDQN blue, DQN
        yellow, PPO red), then a cycle; never a start/goal marker colour.
      goal_radius: if given, a circle of this radius around each target.
      extent: ``(xmin, xmax, ymin, ymax)``; default from the occupancy or the data.
      title, size_inches, dpi: figure options.
    """
    fig = _figure(size_inches)
    draw_topdown(
        fig.add_subplot(1, 1, 1),
        occupancy=occupancy,
        boxes=boxes,
        circles=circles,
        start=start,
        targets=targets,
        trajectories=trajectories,
        movers=movers,
        mover_radius=mover_radius,
        colours=colours,
        goal_radius=goal_radius,
        extent=extent,
        title=title,
    )
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi, bbox_inches="tight")
    return out


def draw_topdown(
    ax,
    *,
    occupancy: np.ndarray | None = None,
    boxes: Sequence[Box] = (),
    circles: Sequence[Circle] = (),
    start: Sequence[float] | None = None,
    targets: Mapping[str, Sequence[float]] | Sequence[Sequence[float]] = (),
    trajectories: Mapping[str, np.ndarray] = {},  # noqa: B006 (read-only)
    movers: np.ndarray | None = None,
    mover_radius: float | None = None,
    colours: Mapping[str, str] | None = None,
    goal_radius: float | None = None,
    extent: tuple[float, float, float, float] | None = None,
    title: str | None = None,
    legend: bool = True,
) -> None:
    """``render_topdown``'s picture on the axes ``ax`` (one panel of a larger figure);
    the same arguments, and ``legend=False`` to leave the trajectories' legend out."""
    draw_scene(ax, occupancy=occupancy, boxes=boxes, circles=circles)
    named_targets = (
        dict(targets)
        if isinstance(targets, Mapping)
        else {f"T{k + 1}" if len(targets) > 1 else "T": p for k, p in enumerate(targets)}
    )
    _draw_trajectories(ax, trajectories, colours)
    if movers is not None:
        _draw_movers(ax, np.asarray(movers, dtype=float), mover_radius)
    if start is not None:
        _draw_start(ax, start)
    _draw_targets(ax, named_targets, goal_radius)
    set_extent(ax, extent, occupancy)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if title:
        ax.set_title(title)
    if trajectories and legend:
        # Outside the map, to the right: eight episodes' entries would cover the scene.
        ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, fontsize="small")


def set_extent(ax, extent, occupancy=None) -> None:
    """Limit ``ax`` to ``extent`` ``(xmin, xmax, ymin, ymax)`` (default: a grid's
    ``occupancy [H, W]`` at one cell per metre; neither: matplotlib's own limits) and
    draw it to scale."""
    if extent is None and occupancy is not None:
        height, width = np.asarray(occupancy).shape
        extent = (0.0, float(width), 0.0, float(height))
    if extent is not None:
        ax.set_xlim(extent[0], extent[1])
        ax.set_ylim(extent[2], extent[3])
    ax.set_aspect("equal")


def _draw_trajectories(ax, trajectories: Mapping[str, np.ndarray], colours) -> None:
    """Each trajectory ``[T, 2+]`` as a line in its style, with a dot at its end."""
    palette = dict(PAPER_COLOURS, **(colours or {}))
    styles = trajectory_styles(list(trajectories), palette)
    for k, (label, points) in enumerate(trajectories.items()):
        xy = np.asarray(points, dtype=float)
        if xy.ndim != 2 or xy.shape[1] < 2:
            raise ValueError(f"trajectory '{label}' must be [T, 2+], got shape {xy.shape}")
        style = styles[label]
        ax.plot(xy[:, 0], xy[:, 1], zorder=2 + 0.01 * k, label=label, **style)
        if len(xy):
            ax.plot(
                [xy[-1, 0]],
                [xy[-1, 1]],
                "o",
                color=style["color"],
                markersize=4.5,
                markeredgecolor="black",
                markeredgewidth=0.6,
                zorder=4,
                gid="end",
            )


def _draw_start(ax, start: Sequence[float]) -> None:
    """The start marker, labelled "S"."""
    ax.plot(
        [start[0]],
        [start[1]],
        START_MARKER,
        color=START_COLOUR,
        markeredgecolor="black",
        markeredgewidth=0.8,
        markersize=11,
        zorder=5,
        gid="start",
    )
    ax.annotate("S", (start[0], start[1]), textcoords="offset points", xytext=(6, 6), weight="bold")


def _draw_targets(ax, named_targets: Mapping[str, Sequence[float]], goal_radius) -> None:
    """Each target as a labelled star, with a dashed circle of ``goal_radius`` if given."""
    from matplotlib.patches import Circle as CirclePatch

    for label, point in named_targets.items():
        ax.plot(
            [point[0]],
            [point[1]],
            "*",
            color=GOAL_COLOUR,
            markeredgecolor="black",
            markeredgewidth=0.6,
            markersize=14,
            zorder=5,
            gid="goal",
        )
        ax.annotate(label, (point[0], point[1]), textcoords="offset points", xytext=(6, 6))
        if goal_radius:
            ax.add_patch(
                CirclePatch(tuple(point[:2]), goal_radius, fill=False, color=GOAL_COLOUR, ls="--")
            )


MOVER_COLOUR = "0.35"  # the movers' tracks: grey, like the obstacles they are


def _draw_movers(ax, movers: np.ndarray, radius: float | None) -> None:
    """Each mover's track of ``movers [T, M, 2]`` on ``ax`` (``render_topdown``)."""
    from matplotlib.patches import Circle as CirclePatch

    if movers.ndim != 3 or movers.shape[-1] != 2:
        raise ValueError(f"movers must be [T, M, 2], got shape {movers.shape}")
    for k in range(movers.shape[1]):
        track = movers[:, k]
        track = track[np.all(np.isfinite(track), axis=1)]
        if not len(track):
            continue
        label = "moving obstacles" if k == 0 else None
        ax.plot(*track.T, color=MOVER_COLOUR, lw=0.9, zorder=1.5, gid="mover", label=label)
        ax.plot(*track[0], "o", mfc="none", mec=MOVER_COLOUR, ms=5, zorder=1.6, gid="mover-start")
        if radius:
            ax.add_patch(
                CirclePatch(tuple(track[-1]), radius, color=MOVER_COLOUR, alpha=0.55, zorder=1.4)
            )


def trajectory_styles(
    labels: Sequence[str], colours: Mapping[str, str] | None = None
) -> dict[str, dict]:
    """`ax.plot` keywords (color, linestyle, linewidth) of each trajectory, in drawing order.

    A label's colour is `colours[label]` unless absent or equal to a start/goal marker
    colour, then the next colour of a cycle that has none of them (nor the colours
    given to the other labels). Lines get dash
    patterns in turn and widths that fall from 4.5 to 2, so a line drawn later over the
    same cells leaves the earlier ones visible beside and through it.
    """
    from matplotlib.colors import same_color

    colours = colours or {}
    taken = [colours[label] for label in labels if label in colours]
    free = [c for c in _CYCLE if not any(same_color(c, t) for t in taken)] or list(_CYCLE)
    spare = iter(free * (len(labels) // len(free) + 1))
    n = len(labels)
    widths = np.linspace(4.5, 2.0, n) if n > 1 else [2.0]
    out = {}
    for k, label in enumerate(labels):
        colour = colours.get(label)
        if colour is None or any(same_color(colour, m) for m in MARKER_COLOURS):
            colour = next(spare)
        out[label] = {
            "color": colour,
            "linestyle": _DASHES[k % len(_DASHES)],
            "linewidth": float(widths[k]),
        }
    return out


def first_episode_path(
    start: Sequence[float], last_poses: np.ndarray, dones: np.ndarray
) -> np.ndarray:
    """Positions of one env's first episode: ``[T', 2]`` from ``start`` and per step
    ``last_poses [T, 3]`` (``state.info["last_pose"]``, the pose before any auto-reset)
    and ``dones [T]``; cut after the first done step.
    """
    last_poses = np.asarray(last_poses)
    ends = np.flatnonzero(np.asarray(dones) > 0)
    if ends.size:
        last_poses = last_poses[: ends[0] + 1]
    return np.concatenate([np.asarray(start, dtype=float)[None, :2], last_poses[:, :2]])


# ---------------------------------------------------------------------------
# E1/E2 (the MJX scenes of envs/mjx/): their picture and brax's HTML viewer
# ---------------------------------------------------------------------------


def render_scene(
    path,
    layout: SceneLayout,
    *,
    trajectories=None,
    mover_paths: np.ndarray | None = None,
    goal_radius: float | None = 0.5,
    title: str | None = None,
    **kwargs,
):
    """Top-down PNG of E1/E2 (the paper's Figs. 10-11) through ``render_topdown``.

    Args:
      path: output ``.png``.
      layout: the scene's ``SceneLayout``.
      trajectories: label -> ``[T, 2+]`` robot positions.
      mover_paths: ``[T, M, 2]`` capsule centres over time (E2): drawn as thin lines
        from an open circle, with the capsule at its last position.
      goal_radius, title, kwargs: passed on to ``render_topdown``.
    Returns:
      the ``Path`` written.
    """
    scene = scene_drawing(layout)
    scene["goal_radius"] = goal_radius
    movers = None
    if mover_paths is not None and np.asarray(mover_paths).size:
        movers = np.asarray(mover_paths, dtype=float)
    return render_topdown(
        path,
        trajectories=dict(trajectories or {}),
        movers=movers,
        title=title or layout.name.upper(),
        **scene,
        **kwargs,
    )


def scene_drawing(layout: SceneLayout) -> dict:
    """Keyword arguments of ``render_topdown`` that draw the static E1/E2 scene:
    boxes (obstacles and walls), the start ``S``, the waypoints ``P1..P6``, the extent."""
    size, wall = layout.arena_size, layout.wall_thickness
    boxes = [Box(cx, cy, sx, sy) for cx, cy, sx, sy in layout.boxes]
    boxes += [
        Box(size / 2, -wall / 2, size + 2 * wall, wall),
        Box(size / 2, size + wall / 2, size + 2 * wall, wall),
        Box(-wall / 2, size / 2, wall, size),
        Box(size + wall / 2, size / 2, wall, size),
    ]
    return {
        "boxes": boxes,
        "mover_radius": layout.mover_radius if layout.num_movers else None,
        "start": layout.start,
        "targets": {f"P{k + 1}": p for k, p in enumerate(layout.waypoints)},
        "extent": (-wall - 0.2, size + wall + 0.2, -wall - 0.2, size + wall + 0.2),
        "goal_radius": 0.5,
    }


def rollout_html(
    env, poses: np.ndarray, mover_xy: np.ndarray | None = None, height: int = 480
) -> str:
    """brax's HTML viewer page of a rollout of ``env`` (an ``envs.mjx.env.MjxSceneEnv``):
    ``poses [T, 3]``, ``mover_xy [T, M, 2]``.

    Body poses come from MuJoCo's own ``mj_kinematics`` on ``env.mj_model``, so a
    kinematic-mode rollout (which has no ``mjx.Data``) renders the same way as a
    dynamic one.
    """
    import brax.base
    import mujoco
    from brax.io import html, mjcf

    model = env.mj_model
    data = mujoco.MjData(model)
    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    movers = None if mover_xy is None else np.asarray(mover_xy, dtype=float)
    states = []
    for t, pose in enumerate(poses):
        data.qpos[:3] = pose
        if movers is not None and env.num_movers:
            data.mocap_pos[env.mover_mocap, :2] = movers[t]
            data.mocap_pos[env.mover_mocap, 2] = float(env.geometry.mover_z)
        mujoco.mj_kinematics(model, data)
        x = brax.base.Transform(pos=data.xpos[1:].copy(), rot=data.xquat[1:].copy())
        states.append(_ViewerState(x))
    with warnings.catch_warnings():
        # brax warns that its own System is unmaintained; the viewer still works.
        warnings.simplefilter("ignore", UserWarning)
        system = mjcf.load_model(model)
    return html.render(system, states, height=height)


class _ViewerState(NamedTuple):
    """The one field brax's HTML viewer reads from a state."""

    x: object
