"""Grid layouts as data: the committed ``grid*.txt`` files, their format, and the generator.

A layout file is plain text. ``#``-comment header lines carry ``key: value`` metadata
(``seed``, ``density``, ``fewest_steps``, ``shortest_length`` in metres, optionally
``drivable_length`` in metres, ``plan``: the lattice-search action sequence that
certifies it), then one line per row of cells,
top row (largest y) first so the file looks like the map: ``X`` obstacle, ``.`` free,
``S`` start cell, ``T`` target cell. In memory ``occupancy[j, i]`` has row 0 at y = 0.

``python -m envs.maps`` regenerates the committed layouts (deterministic from their
seeds); random-mode pools are generated the same way and cached on disk. A pool never
holds the committed layout of its size, and a held-out pool (``held_out=True``) never
holds a layout of the training pool with the same settings (``random_pool``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from pathlib import Path

import numpy as np

from envs import drivable_length as drivable
from envs import grid_geometry as geometry
from envs import lattice_search, planning
from envs import robot as rb

MAPS_DIR = Path(__file__).resolve().parent
# Bump when the generator or the certificate changes, to invalidate cached pools.
# 2: pools skip the committed layout of their size (map_seed 0's layout N was gridN).
GENERATOR_VERSION = 2
# The seed stream of held-out pools: their draws use [HELD_OUT_STREAM, seed, attempt],
# which no training pool's [seed, attempt] can equal.
HELD_OUT_STREAM = 9_410_001
# Committed layouts: size -> (seed, obstacle density).
COMMITTED = {10: (10, 0.2), 20: (20, 0.2), 30: (30, 0.2)}


@dataclasses.dataclass(frozen=True)
class GridLayout:
    """One grid layout with its solvability certificate (the E1/E2 scenes' geometry is
    ``envs.layouts.SceneLayout``).

    occupancy: ``[H, W]`` bool (row 0 at y = 0); fewest_steps: lattice-search plan
    length; shortest_length: A* length in metres; plan: the certifying actions;
    drivable_length: the robot's own shortest drivable length in metres
    (``envs/drivable_length.py``), None where it was not computed (random pools,
    layout files written before it existed).
    """

    name: str
    occupancy: np.ndarray
    seed: int
    density: float
    fewest_steps: int
    shortest_length: float
    plan: tuple[int, ...]
    # Keyword-only, so subclasses (map_files.FileLayout) may add fields without defaults.
    drivable_length: float | None = dataclasses.field(default=None, kw_only=True)


# Decimals of the drivable length in a layout header (a tenth of a millimetre).
DRIVABLE_DECIMALS = 4


def committed_names() -> tuple[str, ...]:
    """Names of the layouts stored in this folder, e.g. ``('grid10', 'grid20', 'grid30')``."""
    return tuple(sorted((p.stem for p in MAPS_DIR.glob("grid*.txt")), key=lambda n: int(n[4:])))


def format_layout(layout: GridLayout) -> str:
    """The text form described in the module docstring."""
    occ = layout.occupancy
    shape = occ.shape
    rows = [["X" if cell else "." for cell in row] for row in occ]
    si, sj = geometry.start_cell(shape)
    ti, tj = geometry.target_cell(shape)
    rows[sj][si] = "S"
    rows[tj][ti] = "T"
    header = [
        "# nddqn-jax grid layout (row 0 of the occupancy is the bottom line)",
        f"# name: {layout.name}",
        f"# seed: {layout.seed}",
        f"# density: {layout.density}",
        f"# fewest_steps: {layout.fewest_steps}",
        f"# shortest_length: {layout.shortest_length!r}",
        *(
            []
            if layout.drivable_length is None
            else [f"# drivable_length: {round(layout.drivable_length, DRIVABLE_DECIMALS)!r}"]
        ),
        f"# plan: {' '.join(str(a) for a in layout.plan)}",
    ]
    return "\n".join(header + ["".join(r) for r in reversed(rows)]) + "\n"


def parse_layout(text: str) -> GridLayout:
    """Inverse of ``format_layout``; raises ValueError on a malformed file."""
    meta: dict[str, str] = {}
    lines = []
    for raw in text.splitlines():
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            key, sep, value = line[1:].partition(":")
            if sep:
                meta[key.strip()] = value.strip()
            continue
        lines.append(line)
    if not lines or len({len(r) for r in lines}) != 1:
        raise ValueError("layout rows missing or of unequal length")
    if set("".join(lines)) - set("X.ST"):
        raise ValueError(f"layout cells must be X . S T, got {set(''.join(lines))}")
    occupancy = np.asarray([[c == "X" for c in row] for row in reversed(lines)], dtype=bool)
    for key in ("name", "seed", "density", "fewest_steps", "shortest_length", "plan"):
        if key not in meta:
            raise ValueError(f"layout header lacks '{key}'")
    return GridLayout(
        name=meta["name"],
        occupancy=occupancy,
        seed=int(meta["seed"]),
        density=float(meta["density"]),
        fewest_steps=int(meta["fewest_steps"]),
        shortest_length=float(meta["shortest_length"]),
        plan=tuple(int(a) for a in meta["plan"].split()),
        drivable_length=float(meta["drivable_length"]) if "drivable_length" in meta else None,
    )


def load_layout(name: str) -> GridLayout:
    """A committed layout by name (``'grid10'``); ValueError listing the valid names."""
    path = MAPS_DIR / f"{name}.txt"
    if not path.is_file():
        raise ValueError(f"no committed layout '{name}'; committed: {', '.join(committed_names())}")
    return parse_layout(path.read_text())


def random_occupancy(rng: np.random.Generator, size: int, density: float) -> np.ndarray:
    """``[size, size]`` bool: border walls plus random 1-3 cell blocks covering about
    ``density`` of the interior; the 3×3 corners around start and target stay free so
    the first and last moves are not forced into a wall.
    """
    occ = np.zeros((size, size), dtype=bool)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    keep_free = np.zeros_like(occ)
    keep_free[1:4, 1:4] = True
    keep_free[size - 4 : size - 1, size - 4 : size - 1] = True
    interior = (size - 2) ** 2
    wanted = int(round(density * interior))
    filled = 0
    for _ in range(50 * max(wanted, 1)):
        if filled >= wanted:
            break
        w, h = rng.integers(1, 4), rng.integers(1, 3)
        if rng.random() < 0.5:
            w, h = h, w
        i = rng.integers(1, size - 1 - w + 1)
        j = rng.integers(1, size - 1 - h + 1)
        block = np.zeros_like(occ)
        block[j : j + h, i : i + w] = True
        block &= ~keep_free & ~occ
        occ |= block
        filled += int(block.sum())
    return occ


def motion_robot(robot):
    """The fields of ``robot`` that decide solvability (geometry and motion), the rest
    default: time-outs, sensors, noise and scaling do not change a layout's certificate
    (the search runs to the default 800-step horizon).
    """
    keep = (
        "radius",
        "speed",
        "omegas",
        "speeds",
        "action_duration",
        "num_substeps",
        "goal_radius",
    )
    return rb.RobotConfig(**{name: getattr(robot, name) for name in keep})


# RobotConfig fields newer than the pool fingerprint: left out of it at these values,
# so the cached pools of robots that do not set them keep their names.
_NEWER_FIELDS = {
    "speeds": None, "range_frames": 1, "max_episode_time": None, "range_rate": False,
    "observe_pose": False,
}  # fmt: skip


def _fingerprint_fields(robot) -> dict:
    fields = dataclasses.asdict(robot)
    return {k: v for k, v in fields.items() if k not in _NEWER_FIELDS or v != _NEWER_FIELDS[k]}


def certify(
    name: str, occupancy: np.ndarray, seed: int, density: float, robot
) -> GridLayout | None:
    """Run both planners; a ``GridLayout`` if the robot can solve it, else None."""
    robot = motion_robot(robot)
    shape = occupancy.shape
    result = lattice_search.lattice_search(
        occupancy, geometry.start_pose(shape), geometry.target_point(shape), robot
    )
    if result.fewest_steps is None:
        return None
    length = planning.shortest_path_length(
        occupancy, geometry.start_pose(shape)[:2], geometry.target_point(shape), radius=robot.radius
    )
    if not math.isfinite(length):
        return None
    return GridLayout(name, occupancy, seed, density, result.fewest_steps, length, result.actions)


def solvable_layout(
    name: str,
    size: int,
    seed: int,
    density: float,
    robot,
    *,
    stream: int | None = None,
    exclude: frozenset[bytes] = frozenset(),
) -> GridLayout:
    """The first solvable layout drawn from ``seed`` (attempts use ``[seed, attempt]``,
    or ``[stream, seed, attempt]``) whose occupancy (``occupancy.tobytes()``) is not in
    ``exclude``."""
    for attempt in range(1000):
        entropy = [seed, attempt] if stream is None else [stream, seed, attempt]
        occupancy = random_occupancy(np.random.default_rng(entropy), size, density)
        if occupancy.tobytes() in exclude:
            continue
        layout = certify(name, occupancy, seed, density, robot)
        if layout is not None:
            return layout
    raise RuntimeError(f"no solvable {size}x{size} layout in 1000 attempts at density {density}")


def _cache_dir() -> Path | None:
    """``maps/`` beside the JAX cache: ``$NDDQN_JAX_CACHE_DIR/../maps``, else
    ``$XDG_CACHE_HOME/nddqn-jax/maps``, else ``~/.cache/nddqn-jax/maps``; None if
    ``NDDQN_JAX_CACHE_DIR`` is set empty (caching off). Mirrors ``nddqn_jax.runtime``
    without importing it (``envs`` stands alone).
    """
    override = os.environ.get("NDDQN_JAX_CACHE_DIR")
    if override is not None:
        return Path(override).expanduser().parent / "maps" if override else None
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "nddqn-jax" / "maps"


def committed_occupancy(size: int) -> np.ndarray | None:
    """``[size, size]`` bool of the committed ``grid{size}``, or None if there is none."""
    name = f"grid{size}"
    return load_layout(name).occupancy if name in committed_names() else None


def random_pool(
    *, size: int, num_maps: int, seed: int, density: float, robot, held_out: bool = False
) -> list[GridLayout]:
    """``num_maps`` solvable random layouts; cached as ``.npz`` under the nddqn-jax cache.

    Layout ``k`` is ``solvable_layout(seed=seed * 1_000_003 + k)``, so pools with the
    same seed share their first layouts; a draw equal to the committed layout of this
    size is skipped (without that, pool 0's layout ``size`` would be ``grid{size}``,
    drawn from the same seed), so a policy trained on a pool meets the committed map
    for the first time when it is evaluated there.

    ``held_out``: the held-out pool of these settings: draws from ``HELD_OUT_STREAM``
    (``[HELD_OUT_STREAM, seed * 1_000_003 + k, attempt]``), skipping the committed
    layout and every layout of the training pool with the same arguments, so the two
    pools share no occupancy grid (and, by the separate stream, share none with a
    training pool of another size only by chance). Set ``NDDQN_JAX_CACHE_DIR=`` to
    skip the cache.
    """
    robot = motion_robot(robot)
    key = [GENERATOR_VERSION, size, num_maps, seed, density, _fingerprint_fields(robot)]
    fingerprint = json.dumps(key + (["held-out"] if held_out else []), sort_keys=True)
    digest = hashlib.sha256(fingerprint.encode()).hexdigest()[:16]
    cache = _cache_dir()
    kind = "held-out" if held_out else "random"
    path = cache / f"grid{size}-{kind}-{digest}.npz" if cache is not None else None
    if path is not None and path.is_file():
        try:
            data = np.load(path)
            return [
                GridLayout(
                    f"grid{size}-{kind}-{k}",
                    data["occupancy"][k],
                    int(data["seeds"][k]),
                    density,
                    int(data["fewest_steps"][k]),
                    float(data["shortest_length"][k]),
                    tuple(int(a) for a in data["plans"][k] if a >= 0),
                )
                for k in range(num_maps)
            ]
        except (OSError, KeyError, ValueError, IndexError):
            pass  # a damaged cache file is regenerated below
    committed = committed_occupancy(size)
    exclude = set() if committed is None else {committed.tobytes()}
    if held_out:
        same = {"size": size, "num_maps": num_maps, "seed": seed, "density": density}
        training = random_pool(**same, robot=robot)
        exclude |= {layout.occupancy.tobytes() for layout in training}
    stream = HELD_OUT_STREAM if held_out else None
    pool = [
        solvable_layout(
            f"grid{size}-{kind}-{k}",
            size,
            seed * 1_000_003 + k,
            density,
            robot,
            stream=stream,
            exclude=frozenset(exclude),
        )
        for k in range(num_maps)
    ]
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npz")
        np.savez(
            tmp,
            occupancy=np.stack([p.occupancy for p in pool]),
            seeds=np.asarray([p.seed for p in pool]),
            fewest_steps=np.asarray([p.fewest_steps for p in pool]),
            shortest_length=np.asarray([p.shortest_length for p in pool]),
            plans=_pad_plans([p.plan for p in pool]),
        )
        os.replace(tmp, path)
    return pool


def _pad_plans(plans: list[tuple[int, ...]]) -> np.ndarray:
    """``[M, max_len]`` i32 plans padded with -1."""
    out = np.full((len(plans), max(len(p) for p in plans)), -1, dtype=np.int32)
    for k, plan in enumerate(plans):
        out[k, : len(plan)] = plan
    return out


def write_committed(robot=None) -> list[Path]:
    """Regenerate ``grid10/20/30.txt`` from ``COMMITTED``; returns the paths written."""
    written = []
    for size, (seed, density) in COMMITTED.items():
        config = robot or rb.RobotConfig(distance_scale=float(size))
        layout = with_drivable_length(
            solvable_layout(f"grid{size}", size, seed, density, config), config
        )
        path = MAPS_DIR / f"grid{size}.txt"
        path.write_text(format_layout(layout))
        written.append(path)
    return written


def write_drivable_lengths(robot=None) -> list[Path]:
    """Recompute only the ``drivable_length`` of the committed layouts (every other
    header value and the occupancy as read); returns the paths written."""
    written = []
    for size in COMMITTED:
        path = MAPS_DIR / f"grid{size}.txt"
        config = robot or rb.RobotConfig(distance_scale=float(size))
        layout = with_drivable_length(parse_layout(path.read_text()), config)
        path.write_text(format_layout(layout))
        written.append(path)
    return written


def with_drivable_length(layout: GridLayout, robot) -> GridLayout:
    """``layout`` with its ``drivable_length`` computed for ``robot``'s motion (from the
    committed start pose to the target, ``drivable.drivable_length``), rounded to
    ``DRIVABLE_DECIMALS`` as the header stores it; the other fields unchanged."""
    shape = layout.occupancy.shape
    result = drivable.drivable_length(
        layout.occupancy,
        geometry.start_pose(shape),
        geometry.target_point(shape),
        motion_robot(robot),
    )
    return dataclasses.replace(layout, drivable_length=round(result.length, DRIVABLE_DECIMALS))
