"""User grid maps from a file: a text occupancy grid or a PNG image, validated and certified.

Text maps use the format of the committed layouts (``envs/maps/*.txt``): one line
per row of cells, top row (largest y) first so the file looks like the map, ``X``
obstacle, ``.`` free, ``S`` the start cell and ``T`` the target cell (exactly one
each). Blank lines and ``#`` comment lines are skipped (so a committed layout's
header is accepted and ignored); leading and trailing spaces of a row are dropped.

PNG maps: one pixel is one 1 m cell, the top pixel row the top of the map. Colours
are read as floats in [0, 1] (``matplotlib.image.imread``) and composited onto white
by their alpha, so transparent pixels are free. A pixel is an obstacle when its
luminance ``0.299 R + 0.587 G + 0.114 B`` is below ``DARK_THRESHOLD`` (0.5), free
otherwise. A *red* pixel (R >= 0.7, G <= 0.3, B <= 0.3) marks the start cell and a
*green* pixel (G >= 0.5, R <= 0.3, B <= 0.3) the target cell; both are free.

For either format ``start=(i, j)`` / ``target=(i, j)`` arguments replace the marks:
cell coordinates as in ``occupancy[j, i]`` (column ``i`` from the left, row ``j``
from the bottom, 0-based). A file map needs no border walls: outside the map counts
as occupied. The robot starts at the centre of the start cell heading at the
target's centre, as on the committed maps.

Every map is checked: each side between ``MIN_SIDE`` and ``MAX_SIDE`` cells, a
single start and target on free cells, and a plan found by the robot's own lattice
search (``lattice_search.lattice_search``, for the robot's disc and within its episode
time-out) plus a finite A* length (``planning.shortest_path_length``); its
``drivable_length`` (``envs/drivable_length.py``, for the given robot's motion) is
computed too. Any problem raises a one-line ``ValueError`` that starts with the file
name and says why.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import numpy as np

from envs import drivable_length, lattice_search, maps, planning
from envs import robot as rb

MIN_SIDE = 3
MAX_SIDE = 100
DARK_THRESHOLD = 0.5
TEXT_CELLS = "X.ST"

Cell = tuple[int, int]


@dataclasses.dataclass(frozen=True)
class FileLayout(maps.GridLayout):
    """A ``maps.GridLayout`` read from a file, with its own start and target cells.

    ``start``, ``target``: ``(i, j)`` cells; ``path``: the file; ``seed`` is -1 and
    ``density`` the occupied fraction of all cells.
    """

    start: Cell
    target: Cell
    path: str


def _fail(path: Path, reason: str) -> ValueError:
    return ValueError(f"map file {path}: {reason}")


def _cells_text(path: Path) -> tuple[np.ndarray, list[Cell], list[Cell]]:
    """``([H, W] bool occupancy, start cells, target cells)`` of a text map."""
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise _fail(path, "is not a UTF-8 text map (PNG maps need a .png name)") from None
    rows: list[tuple[int, str]] = []  # (file line number, cells)
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if line and not line.startswith("#"):
            rows.append((number, line))
    if not rows:
        raise _fail(path, "has no map rows (expected lines of X . S T)")
    for row, (number, line) in enumerate(rows, start=1):
        for column, char in enumerate(line, start=1):
            if char not in TEXT_CELLS:
                raise _fail(
                    path,
                    f"unknown character {char!r} at row {row}, column {column} (line {number}); "
                    "cells must be X (obstacle), . (free), S (start) or T (target)",
                )
    width = len(rows[0][1])
    for row, (number, line) in enumerate(rows, start=1):
        if len(line) != width:
            raise _fail(
                path,
                f"row {row} (line {number}) has {len(line)} cells but row 1 has {width}; "
                "the map must be rectangular",
            )
    _check_size(path, len(rows), width)
    grid_rows = [line for _, line in reversed(rows)]  # row 0 at y = 0
    chars = np.asarray([list(line) for line in grid_rows])
    occupancy = chars == "X"
    starts = [(int(i), int(j)) for j, i in zip(*np.nonzero(chars == "S"), strict=True)]
    targets = [(int(i), int(j)) for j, i in zip(*np.nonzero(chars == "T"), strict=True)]
    return occupancy, starts, targets


def _cells_png(path: Path) -> tuple[np.ndarray, list[Cell], list[Cell]]:
    """``([H, W] bool occupancy, start cells, target cells)`` of a PNG map."""
    import matplotlib.image

    try:
        image = np.asarray(matplotlib.image.imread(path, format="png"))
    except Exception as err:  # Pillow and matplotlib raise many kinds on bad data
        reason = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise _fail(path, f"is not a readable PNG image ({reason})") from None
    if np.issubdtype(image.dtype, np.integer):
        image = image / np.iinfo(image.dtype).max
    image = image.astype(np.float64)
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=-1)
    if image.ndim != 3 or image.shape[-1] not in (1, 2, 3, 4):
        raise _fail(path, f"has an unsupported pixel layout of shape {image.shape}")
    channels = image.shape[-1]
    if channels in (1, 2):  # grey, grey + alpha
        image = np.concatenate([np.repeat(image[..., :1], 3, -1), image[..., 1:]], axis=-1)
    if image.shape[-1] == 4:  # composite onto white: transparent is free
        alpha = image[..., 3:4]
        image = image[..., :3] * alpha + (1.0 - alpha)
    height, width = image.shape[:2]
    _check_size(path, height, width)
    image = image[::-1]  # row 0 at y = 0
    red, green, blue = image[..., 0], image[..., 1], image[..., 2]
    luminance = 0.299 * red + 0.587 * green + 0.114 * blue
    is_start = (red >= 0.7) & (green <= 0.3) & (blue <= 0.3)
    is_target = (green >= 0.5) & (red <= 0.3) & (blue <= 0.3)
    occupancy = (luminance < DARK_THRESHOLD) & ~is_start & ~is_target
    starts = [(int(i), int(j)) for j, i in zip(*np.nonzero(is_start), strict=True)]
    targets = [(int(i), int(j)) for j, i in zip(*np.nonzero(is_target), strict=True)]
    return occupancy, starts, targets


def _check_size(path: Path, height: int, width: int) -> None:
    if not (MIN_SIDE <= height <= MAX_SIDE and MIN_SIDE <= width <= MAX_SIDE):
        raise _fail(
            path,
            f"map is {height}x{width} cells (rows x columns); each side must be "
            f"{MIN_SIDE} to {MAX_SIDE} cells",
        )


def _one_cell(path: Path, what: str, mark: str, found: list[Cell], given) -> Cell:
    """The start (or target) cell: the argument if given, else the single mark."""
    if given is not None:
        try:
            i, j = (int(v) for v in given)
        except (TypeError, ValueError):
            raise _fail(path, f"{what} must be a pair of ints (i, j), got {given!r}") from None
        return (i, j)
    if not found:
        raise _fail(path, f"has no {what} cell; mark one with {mark} or pass {what}=(i, j)")
    if len(found) > 1:
        shown = ", ".join(f"({i}, {j})" for i, j in found[:4])
        more = ", ..." if len(found) > 4 else ""
        raise _fail(
            path, f"has {len(found)} {what} cells at (i, j) = {shown}{more}; mark one with {mark}"
        )
    return found[0]


def _check_cell(path: Path, what: str, cell: Cell, occupancy: np.ndarray) -> None:
    height, width = occupancy.shape
    i, j = cell
    if not (0 <= i < width and 0 <= j < height):
        raise _fail(path, f"{what} cell (i, j) = ({i}, {j}) is outside the {height}x{width} map")
    if occupancy[j, i]:
        raise _fail(path, f"{what} cell (i, j) = ({i}, {j}) is an obstacle")


def read_cells(
    path: str | os.PathLike, *, start: Cell | None = None, target: Cell | None = None
) -> tuple[np.ndarray, Cell, Cell]:
    """``([H, W] bool occupancy, start (i, j), target (i, j))`` of a map file, validated
    except for reachability (module docstring). ``.png`` files are images, others text.
    """
    path = Path(path)
    if not path.is_file():
        raise _fail(path, "not found" if not path.exists() else "is not a regular file")
    is_png = path.suffix.lower() == ".png"
    occupancy, starts, targets = (_cells_png if is_png else _cells_text)(path)
    start_mark, target_mark = ("a red pixel", "a green pixel") if is_png else ("'S'", "'T'")
    start_cell = _one_cell(path, "start", start_mark, starts, start)
    target_cell = _one_cell(path, "target", target_mark, targets, target)
    _check_cell(path, "start", start_cell, occupancy)
    _check_cell(path, "target", target_cell, occupancy)
    if start_cell == target_cell:
        raise _fail(path, f"start and target are the same cell {start_cell}")
    return occupancy, start_cell, target_cell


def cell_centre(cell: Cell) -> np.ndarray:
    """``[2]`` f32 centre of cell ``(i, j)``."""
    return np.asarray([cell[0] + 0.5, cell[1] + 0.5], dtype=np.float32)


def start_pose(start: Cell, target: Cell) -> np.ndarray:
    """``[3]`` f32: centre of ``start`` heading at the centre of ``target``."""
    heading = math.atan2(target[1] - start[1], target[0] - start[0])
    return np.asarray([start[0] + 0.5, start[1] + 0.5, heading], dtype=np.float32)


def load_map(
    path: str | os.PathLike,
    robot=None,
    *,
    start: Cell | None = None,
    target: Cell | None = None,
) -> FileLayout:
    """A validated, certified ``FileLayout`` from a text or PNG map file.

    Args:
      path: the file (``.png``: an image; anything else: text).
      robot: the ``RobotConfig`` whose disc and motion must reach the target
        (default: ``RobotConfig()``); its ``episode_step_limit`` bounds the search.
      start, target: ``(i, j)`` cells replacing the file's marks.
    Raises:
      ValueError: one line naming the file and the reason.
    """
    robot = rb.RobotConfig() if robot is None else robot
    path = Path(path)
    occupancy, start_cell, target_cell = read_cells(path, start=start, target=target)
    motion = dataclasses.replace(
        maps.motion_robot(robot), max_episode_steps=robot.episode_step_limit
    )
    pose = start_pose(start_cell, target_cell)
    goal = cell_centre(target_cell)
    unreachable = (
        f"target {target_cell} is unreachable from start {start_cell} for the robot's disc "
        f"(radius {robot.radius} m) within {robot.episode_step_limit} steps"
    )
    length = planning.shortest_path_length(occupancy, pose[:2], goal, radius=robot.radius)
    if not math.isfinite(length):
        raise _fail(path, unreachable)
    result = lattice_search.lattice_search(occupancy, pose, goal, motion)
    if result.fewest_steps is None:
        raise _fail(path, unreachable)
    try:
        drivable = drivable_length.drivable_length(occupancy, pose, goal, motion)
    except ValueError as err:
        raise _fail(path, f"no drivable length: {err}") from None
    return FileLayout(
        name=path.stem,
        occupancy=occupancy,
        seed=-1,
        density=float(occupancy.mean()),
        fewest_steps=result.fewest_steps,
        shortest_length=length,
        plan=result.actions,
        start=start_cell,
        target=target_cell,
        path=str(path),
        drivable_length=round(drivable.length, maps.DRIVABLE_DECIMALS),
    )
