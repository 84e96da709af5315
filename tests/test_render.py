"""envs/render.py: top-down PNGs of grid maps and box/circle scenes."""

from __future__ import annotations

import matplotlib.colors
import matplotlib.image
import numpy as np
import pytest

from envs import maps, render


def _pixels(path):
    image = matplotlib.image.imread(str(path))
    assert image.ndim == 3 and image.shape[0] > 200 and image.shape[1] > 200
    return image[..., :3]


def test_grid_map_with_labelled_trajectories(tmp_path):
    occ = maps.load_layout("grid10").occupancy
    line = np.column_stack([np.linspace(1.5, 8.5, 20), np.linspace(1.5, 8.5, 20), np.zeros(20)])
    out = render.render_topdown(
        tmp_path / "sub" / "grid10.png",
        occupancy=occ,
        start=(1.5, 1.5),
        targets=[(8.5, 8.5)],
        trajectories={"NDDQN": line, "PPO": line[:, :2] + 0.3, "other": line[:, :2] - 0.3},
        goal_radius=0.5,
        title="grid10",
    )
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rgb = _pixels(out)
    # Obstacles are black; the NDDQN line is matplotlib's tab:blue (31, 119, 180).
    assert (rgb.sum(axis=-1) < 0.1).mean() > 0.02
    blue = np.array([31, 119, 180]) / 255
    assert (np.abs(rgb - blue).max(axis=-1) < 0.05).sum() > 50


def test_boxes_circles_and_named_points(tmp_path):
    boxes = [render.Box(3.0, 3.0, 2.0, 1.0), render.Box(8.0, 6.0, 1.0, 2.5, yaw=0.5)]
    circles = [render.Circle(5.0, 9.0, 0.25)]
    points = {f"P{k}": (1.0 + k, 10.0 - k) for k in range(1, 7)}
    path = render.first_episode_path(
        (1.0, 1.0), np.array([[2, 1, 0], [3, 2, 0], [1, 1, 0]]), np.array([0, 1, 0])
    )
    np.testing.assert_array_equal(path, [[1, 1], [2, 1], [3, 2]])
    out = render.render_topdown(
        tmp_path / "e1.png",
        boxes=boxes,
        circles=circles,
        start=(1.0, 1.0),
        targets=points,
        trajectories={"DQN": path},
        extent=(0.0, 12.0, 0.0, 12.0),
    )
    rgb = _pixels(out)
    assert (rgb.sum(axis=-1) < 0.1).mean() > 0.005  # the black boxes are drawn


def test_bad_trajectory_shape_raises(tmp_path):
    with pytest.raises(ValueError, match="\\[T, 2\\+\\]"):
        render.render_topdown(tmp_path / "x.png", trajectories={"bad": np.zeros(5)})


def _capture_figures(monkeypatch):
    """Every matplotlib Figure `envs.render` makes, for looking at its artists."""
    made = []
    original = render._figure

    def figure(size_inches):
        made.append(original(size_inches))
        return made[-1]

    monkeypatch.setattr(render, "_figure", figure)
    return made


def _count(rgb, colour, tol=0.06):
    target = np.array(matplotlib.colors.to_rgb(colour))
    return int((np.abs(rgb - target).max(axis=-1) < tol).sum())


def test_overlapping_paths_stay_visible(tmp_path):
    # Two seeds on exactly the same cells: the one drawn first must still show.
    occ = maps.load_layout("grid10").occupancy
    line = np.column_stack([np.linspace(1.5, 8.5, 30), np.full(30, 1.5)])
    colours = {"seed 0": "tab:blue", "seed 1": "tab:orange"}
    out = render.render_topdown(
        tmp_path / "same.png", occupancy=occ, trajectories={"seed 0": line, "seed 1": line},
        colours=colours,
    )  # fmt: skip
    rgb = _pixels(out)
    # Far more than the legend's swatch (a few dozen pixels) of each colour.
    assert _count(rgb, "tab:blue") > 400 and _count(rgb, "tab:orange") > 400
    styles = render.trajectory_styles(["a", "b", "c"])
    assert len({(s["linestyle"], s["linewidth"]) for s in styles.values()}) == 3


def test_path_colours_never_equal_the_start_and_goal_markers(tmp_path, monkeypatch):
    made = _capture_figures(monkeypatch)
    line = np.column_stack([np.linspace(1.5, 8.5, 5), np.linspace(1.5, 8.5, 5)])
    scene = dict(
        occupancy=maps.load_layout("grid10").occupancy,
        start=(1.5, 1.5),
        targets=[(8.5, 8.5)],
        goal_radius=0.5,
    )

    def drawn(trajectories, colours=None):
        render.render_topdown(
            tmp_path / "p.png", trajectories=trajectories, colours=colours, **scene
        )
        (ax,) = made[-1].axes
        markers = [ln.get_color() for ln in ax.lines if ln.get_gid() in ("start", "goal")]
        paths = [ln.get_color() for ln in ax.lines if ln.get_label() in trajectories]
        assert len(markers) == 2 and len(paths) == len(trajectories)
        return markers, paths

    # Eight unnamed seeds (the colour cycle) and the paper's three algorithms.
    seeds = {f"seed {k}": line + 0.1 * k for k in range(8)}
    markers, paths = drawn({**seeds, "NDDQN": line, "DQN": line, "PPO": line})
    for colour in paths:
        assert not any(matplotlib.colors.same_color(colour, m) for m in markers), colour
    # A caller asking for a marker's colour gets another one.
    asked = {f"wants marker {k}": line for k in range(len(markers))}
    _, paths = drawn(asked, dict(zip(asked, markers, strict=True)))
    for colour in paths:
        assert not any(matplotlib.colors.same_color(colour, m) for m in markers), colour


def test_path_legend_is_outside_the_map(tmp_path, monkeypatch):
    made = _capture_figures(monkeypatch)
    line = np.column_stack([np.linspace(1.5, 8.5, 5), np.linspace(1.5, 8.5, 5)])
    render.render_topdown(
        tmp_path / "p.png",
        occupancy=maps.load_layout("grid10").occupancy,
        trajectories={f"ep {k} (success)": line for k in range(8)},
    )
    fig = made[-1]
    (ax,) = fig.axes
    legend = ax.get_legend().get_window_extent()
    assert legend.x0 >= ax.get_window_extent().x1  # right of the map, not on it


class _Result:
    def __init__(self, history):
        self.history = history


class _GridEnv:
    def scene_drawing(self):
        return {"occupancy": maps.load_layout("grid10").occupancy, "start": (1.5, 1.5)}


def test_write_figures_success_panel_names_its_threshold(tmp_path, monkeypatch):
    report = pytest.importorskip("experiments.report")
    made = _capture_figures(monkeypatch)
    history = [
        {"seed": s, "chunk": c, "env_steps": 100 * c, "mean_return": 4000.0 / c,
         "moving_success": min(1.0, 0.2 * c)}
        for s in (0, 1) for c in range(1, 6)
    ]  # fmt: skip
    poses = np.full((2, 4, 3, 3), np.nan)
    poses[:, :3, :, :2] = [[1.5, 1.5], [2.5, 1.5], [3.5, 1.5]]  # both seeds: the same path
    np.savez(tmp_path / "eval_paths.npz", poses=poses, outcome=np.array([[0, 1, 0], [1, 0, 0]]))
    report.write_figures(tmp_path, _GridEnv(), _Result(history), {"threshold": 0.9}, "no-per")
    curves, paths = made
    ax_ret, ax_succ = curves.axes
    assert "return" in ax_ret.get_ylabel() and "success" in ax_succ.get_ylabel()
    legend_texts = [t.get_text() for legend in curves.legends for t in legend.get_texts()]
    assert "success threshold 0.9" in legend_texts
    assert "−PER" in ax_ret.get_title()
    (ax,) = paths.axes
    seeds = [ln for ln in ax.lines if ln.get_label().startswith("seed")]
    assert [ln.get_label() for ln in seeds] == ["seed 0 (success)", "seed 1 (collision)"]
    assert seeds[0].get_linewidth() > seeds[1].get_linewidth()  # the first shows around the second
    (start,) = [ln for ln in ax.lines if ln.get_gid() == "start"]
    for line in seeds:
        assert not matplotlib.colors.same_color(line.get_color(), start.get_color())
    assert (tmp_path / "reward_curve.png").is_file() and (tmp_path / "paths.png").is_file()


def test_the_start_is_a_green_triangle_not_a_dark_square(tmp_path, monkeypatch):
    """A small black square reads as an obstacle cell on the grid maps."""
    made = _capture_figures(monkeypatch)
    render.render_topdown(
        tmp_path / "p.png", occupancy=maps.load_layout("grid10").occupancy, start=(1.5, 1.5)
    )
    (ax,) = made[-1].axes
    (start,) = [ln for ln in ax.lines if ln.get_gid() == "start"]
    assert start.get_marker() == "^"
    red, green, blue = matplotlib.colors.to_rgb(start.get_color())
    assert green > 0.6 and green > red and green > blue  # green, nothing like an obstacle
    assert "S" in [text.get_text() for text in ax.texts]


def test_write_figures_shows_the_greedy_evaluations_beside_training_success(tmp_path, monkeypatch):
    report = pytest.importorskip("experiments.report")
    made = _capture_figures(monkeypatch)
    history = [
        {"seed": s, "chunk": c, "env_steps": 100 * c, "mean_return": 1.0, "moving_success": 0.1 * c}
        for s in (0, 1) for c in range(1, 6)
    ]  # fmt: skip
    (tmp_path / "greedy.csv").write_text(
        "chunk,seed,env_steps,success_rate\n"
        + "".join(f"{c},{s},{100 * c},{0.2 * c}\n" for c in (5, 2) for s in (0, 1))
    )  # chunk 5 before chunk 2: drawn in chunk order
    poses = np.full((2, 4, 1, 3), np.nan)
    poses[:, :3, 0, :2] = [[1.5, 1.5], [2.5, 1.5], [3.5, 1.5]]
    np.savez(tmp_path / "eval_paths.npz", poses=poses, outcome=np.array([[0], [1]]))
    report.write_figures(tmp_path, _GridEnv(), _Result(history), {"threshold": 0.9}, "nddqn")
    curves = made[0]
    _, ax_succ = curves.axes
    greedy = [ln for ln in ax_succ.lines if ln.get_linestyle() == ":"]
    assert len(greedy) == 2  # one per seed
    for line in greedy:
        assert list(line.get_xdata()) == [200.0, 500.0]
        assert np.allclose(line.get_ydata(), [0.4, 1.0])
    legend_texts = [t.get_text() for legend in curves.legends for t in legend.get_texts()]
    assert "greedy evaluations (greedy.csv)" in legend_texts
