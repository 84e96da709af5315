"""Pure-JAX occupancy-grid maps: the brax ``Env`` over the cell geometry.

The geometry (conventions, exact ray-cell ranges, disc collisions, the start and
target cells, the distance-field lookup) is ``envs/grid_geometry.py``: 1 m square
cells, ``occupancy[j, i]`` spanning ``[i, i+1] × [j, j+1]`` (row 0 at y = 0), border
walls included; the robot starts at the centre of the lower-left interior cell
``(1, 1)``, heading at the target, the centre of the upper-right interior cell.
Imports run one way: ``grid_geometry <- planning, lattice_search <- drivable_length <- maps,
map_files <- grid``.

Layouts: ``grid10``, ``grid20``, ``grid30`` are committed, seeded layouts stored in
``envs/maps/`` with their solvability certificate (``fewest_steps`` found by a search
over the robot's own actions, ``envs/lattice_search.py``; ``shortest_length`` from an
8-connected A* on the map inflated by the robot radius, ``envs/planning.py``;
``drivable_length``, the robot's own shortest drivable length, ``envs/drivable_length.py``,
the second SPL reference). Random
mode (``grid10-random``, ...) draws, at every reset, one of ``num_maps`` layouts
generated and checked solvable the same way when the env is built (cached on disk;
``map_seed`` picks the pool). No pool holds the committed layout of its size;
``held_out=True`` gives the held-out pool of the same settings, drawn from a separate
seed stream and sharing no layout with the training pool (``envs.maps.random_pool``). A
pool is used because certifying a layout needs a search that does not fit inside a
jitted step. A user's map file (text or PNG, ``GridConfig.map_path``, env ``grid-file``)
is read, validated and certified by ``envs/map_files.py``, with its own start and target
cells.

Episodes and auto-reset: ``GridEnv`` follows ``brax.envs.base.Env`` (``reset(key)``,
``step(state, action)`` for one env; ``jax.vmap`` them for a batch). The time-out is
inside the env (``RobotConfig.episode_step_limit``) and so is the auto-reset
(``GridConfig.auto_reset``, on by default; turn it off to use brax's own wrappers,
e.g. ``brax.envs.wrappers.training.wrap``, which then own time-outs and resets):
when a step ends an episode it returns ``done = 1``, the step's reward and metrics,
``info["truncation"] = 1`` for a time-out (bootstrap) and 0 for a termination, and
*already* the first observation of a fresh episode (new key, new map in random mode)
in ``obs``. The true last observation of the finished episode, to bootstrap a
time-out from, is ``info["last_obs"]`` (equal to ``obs`` on steps that do not end an
episode), its final pose ``info["last_pose"]`` and its path metrics ``info["path"]``
(a ``robot.PathMetrics``).

Reward distance: with the default reward (``reward.RewardConfig``, ``distance =
"geodesic"``) the env computes, when it is built, one distance field per layout
(``planning.distance_field``: Dijkstra on a 0.1 m lattice over the free space inflated
by the robot radius, about 0.1 s for a 30 x 30 map) and stacks them on the device
(``distance_fields [M, NY, NX]``); the step reads the robot's distance to the target
from it by bilinear interpolation (``field_lookup``). ``distance = "euclidean"``, or
a reward without distance terms, builds no field.

``state.metrics`` holds, per step, f32: ``reward_collision``, ``reward_goal``,
``reward_safety``, ``reward_progress``, ``reward_shaping`` (the parts of
``reward.RewardParts``) and ``success``, ``collision``, ``timeout`` (0/1).
``state.info``: ``robot`` (``RobotState``), ``map`` ([] i32 layout index), ``key``,
``truncation``, ``last_obs``, ``last_pose``, ``path``; in the ``random-pairs`` and
``random-starts`` tasks (``GridConfig.task``) also ``pair`` (target index, within the
layout's targets in a pool), ``start`` (pose), ``target`` and ``shortest`` (the pair's
geodesic length, metres) of the running episode.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

# Safe to import brax here: importing any envs.* module first runs envs/__init__.py,
# whose first line imports envs._quiet.
from brax.envs.base import State

from envs import episode, map_files, maps, planning
from envs import robot as rb
from envs.grid_config import (
    GRID_TASKS,
    GridConfig,
    default_config,
    default_config_fn,
)
from envs.grid_geometry import (
    disc_collides_codes,
    field_lookup,
    pose_ranges,
    start_pose,
    target_point,
    vertex_codes,
)
from envs.reward import potential

__all__ = [
    "GRID_TASKS",
    "GridConfig",
    "GridEnv",
    "default_config",
    "default_config_fn",
    "make_env",
    "make_file_env",
]

# ---------------------------------------------------------------------------
# The env
# ---------------------------------------------------------------------------


def _map_pool(config: GridConfig) -> list:
    """The env's maps: a generated pool, the user's map file, or the committed layout."""
    if config.random_maps:
        return maps.random_pool(
            size=config.size,
            num_maps=config.num_maps,
            seed=config.map_seed,
            density=config.density,
            robot=config.robot,
            held_out=config.held_out,
        )
    if config.map_path is not None:
        return [
            map_files.load_map(
                config.map_path, config.robot, start=config.map_start, target=config.map_target
            )
        ]
    return [maps.load_layout(f"grid{config.size}")]


class GridEnv(episode.RobotEnv):
    """A grid-map path-planning env (module docstring) behind brax's ``Env`` contract.

    ``action_size`` is the number of discrete actions (an int action in
    ``[0, action_size)`` is expected, not a vector); ``observation_size`` is ``O``.
    """

    def __init__(self, config: GridConfig):
        self.config = config
        pool = _map_pool(config)
        self.layouts_info = tuple(pool)
        self.layouts = np.stack([p.occupancy for p in pool]).astype(bool)  # [M, H, W]
        shape = self.layouts.shape[1:]
        if config.map_path is not None:
            self.start_pose = map_files.start_pose(pool[0].start, pool[0].target)
            self.target = map_files.cell_centre(pool[0].target)
        else:
            self.start_pose = start_pose(shape)
            self.target = target_point(shape)
        self._layouts = jnp.asarray(self.layouts)
        self._codes = vertex_codes(self._layouts)
        # The reward's geodesic distance: one field per layout, computed once here.
        self.field_resolution = planning.FIELD_RESOLUTION
        self._set_distance_fields(pool)
        self._start_pose = jnp.asarray(self.start_pose)
        self._target = jnp.asarray(self.target)
        self.pairs = None
        if config.task != "fixed":
            self._set_pairs(pool)
        self.plan_poses = self._certified_plan_poses(pool) if config.plan_start_fraction else None
        # True ranges at the start of every layout: a reset is then a lookup.
        self._start_ranges = jax.jit(
            jax.vmap(lambda m: pose_ranges(self._layouts, config.robot, self._start_pose, m))
        )(jnp.arange(len(pool), dtype=jnp.int32))
        # Randomness is only needed for range noise or for drawing maps or pairs.
        self._needs_key = (
            config.robot.range_noise_std > 0 or len(pool) > 1 or self.pairs is not None
        )

    def _certified_plan_poses(self, pool) -> np.ndarray:
        """``[P, 3]`` f32: the poses of the layout's certified plan before each of its
        actions, from the map's start (``plan_start_fraction``'s starts). ValueError for a
        robot that moves otherwise than the one the plan was certified for."""
        robot = self.config.robot
        if maps.motion_robot(robot) != maps.motion_robot(rb.RobotConfig()):
            raise ValueError(
                "plan_start_fraction needs the default robot's motion (speed, turn rates, "
                "action duration, radius): the layout's plan was certified for it"
            )
        poses = [jnp.asarray(self.start_pose, jnp.float32)]
        for action in pool[0].plan[:-1]:
            v, omega = rb.action_velocity(robot, jnp.asarray(action, jnp.int32))
            poses.append(rb.integrate_arc(poses[-1], v, omega, robot.action_duration))
        return np.asarray(jnp.stack(poses), dtype=np.float32)

    def _set_distance_fields(self, pool) -> None:
        """``distance_fields`` ``[M, NY, NX]`` f32 (and on the device ``_fields``) when the
        reward uses the geodesic distance, else None."""
        config = self.config
        if config.reward.uses_distance and config.reward.distance == "geodesic":
            self.distance_fields = np.stack(
                [
                    planning.distance_field(
                        p.occupancy,
                        self.target,
                        radius=config.robot.radius,
                        resolution=self.field_resolution,
                    )
                    for p in pool
                ]
            )  # [M, NY, NX] f32
            self._fields = jnp.asarray(self.distance_fields)
        else:
            self.distance_fields = None
            self._fields = None

    def _set_pairs(self, pool) -> None:
        """The random start/target tables of a task other than "fixed": ``pairs`` and
        their device copies (``_pair_fields``, ``_pairs``, ``_pair_count``)."""
        config = self.config
        own = config.task == "random-starts"  # the map's own target: its field is known
        tables = [
            planning.random_pairs(
                p.occupancy,
                self.start_pose[:2],
                radius=config.robot.radius,
                num_targets=config.num_pair_targets,
                seed=config.pair_seed,
                min_distance=config.min_pair_distance,
                resolution=self.field_resolution,
                targets=self.target[None] if own else None,
                fields=self.distance_fields[k][None]
                if own and self.distance_fields is not None
                else None,
            )
            for k, p in enumerate(pool)
        ]
        stacked, counts = _stack_pairs(tables)
        # One map: its table; a pool: the tables padded and stacked ([M, ...] leaves).
        self.pairs = tables[0] if len(pool) == 1 else stacked
        # On the device: the fields once, [M * T, NY, NX] (`_pair_field` indexes them).
        self._pair_fields = jnp.asarray(stacked.fields.reshape(-1, *stacked.fields.shape[2:]))
        self._pairs = jax.tree_util.tree_map(jnp.asarray, stacked._replace(fields=None))
        self._pair_count = jnp.asarray(counts)

    # -- introspection ------------------------------------------------------

    @property
    def num_maps(self) -> int:
        return self.layouts.shape[0]

    @property
    def occupancy(self) -> np.ndarray:
        """``[H, W]`` bool of the committed layout (random mode: use ``layouts``)."""
        if self.num_maps != 1:
            raise AttributeError(
                "a random-map env has no single occupancy; use env.layouts [M, H, W] and "
                "state.info['map']"
            )
        return self.layouts[0]

    @property
    def fewest_steps(self) -> int | np.ndarray:
        """Fewest actions to the target found by the lattice search (``[M]`` in random mode)."""
        values = np.asarray([p.fewest_steps for p in self.layouts_info], dtype=np.int32)
        return int(values[0]) if self.num_maps == 1 else values

    @property
    def shortest_length(self) -> float | np.ndarray:
        """Shortest collision-free path length, metres, by A* (``[M]`` in random mode)."""
        values = np.asarray([p.shortest_length for p in self.layouts_info], dtype=np.float64)
        return float(values[0]) if self.num_maps == 1 else values

    @property
    def drivable_length(self) -> float | None:
        """The robot's own shortest drivable length of the map's start and target,
        metres (``envs/drivable_length.py``), the second reference of the main task's
        SPL. None for a pool, a task other than ``"fixed"``, a layout without one, or a
        committed layout under a robot that moves otherwise than the default robot
        its header was computed for (a map file's is computed for the env's robot)."""
        if self.num_maps != 1 or self.config.task != "fixed":
            return None
        layout = self.layouts_info[0]
        value = getattr(layout, "drivable_length", None)
        if value is None:
            return None
        if not isinstance(layout, map_files.FileLayout):
            if maps.motion_robot(self.config.robot) != maps.motion_robot(rb.RobotConfig()):
                return None
        return float(value)

    def scene_drawing(self, map_index: int = 0) -> dict:
        """Keyword arguments of ``envs.render.render_topdown`` that draw this map."""
        return {
            "occupancy": self.layouts[map_index],
            "start": tuple(float(v) for v in self.start_pose[:2]),
            "targets": {"T": tuple(float(v) for v in self.target[:2])},
            "goal_radius": self.config.robot.goal_radius,
        }

    def ranges_at(self, pose: jax.Array, map_index: int | jax.Array = 0) -> jax.Array:
        """True ranges for poses ``[..., 3]`` -> ``[..., S]`` f32 metres."""
        pose = jnp.asarray(pose, dtype=jnp.float32)
        flat = pose.reshape(-1, 3)
        fn = jax.vmap(lambda p: pose_ranges(self._layouts, self.config.robot, p, map_index))
        return fn(flat).reshape(pose.shape[:-1] + (self.config.robot.num_sensors,))

    def collides_at(self, pose: jax.Array, map_index: int | jax.Array = 0) -> jax.Array:
        """Whether the robot disc at poses ``[..., 3]`` (or ``[..., 2]``) collides: ``[...]``."""
        pose = jnp.asarray(pose, dtype=jnp.float32)
        return disc_collides_codes(self._codes, pose[..., :2], self.config.robot.radius, map_index)

    def distance_at(self, pose: jax.Array, map_index: int | jax.Array = 0) -> jax.Array:
        """The reward's distance to the target (metres) at poses ``[..., 3]`` (or
        ``[..., 2]``): the geodesic field's, or the straight line's. ``[...]`` f32."""
        xy = jnp.asarray(pose, dtype=jnp.float32)[..., :2]
        if self._fields is None:
            return rb.target_distance(xy, self._target)
        return field_lookup(self._fields, xy, self.field_resolution, map_index)

    def potential_at(self, pose: jax.Array, map_index: int | jax.Array = 0) -> jax.Array:
        """The reward's potential ``Φ`` of live states at poses ``[..., 3]``: ``[...]`` f32."""
        return potential(self.config.reward, self.distance_at(pose, map_index))

    # -- brax Env contract ----------------------------------------------------

    @property
    def backend(self) -> str:
        return "jax"

    def _ranges_fn(self, map_index):
        return lambda pose: pose_ranges(self._layouts, self.config.robot, pose, map_index)

    def _collides_fn(self, map_index):
        radius = self.config.robot.radius
        return lambda poses: disc_collides_codes(self._codes, poses[:, :2], radius, map_index)

    def _distance_fn(self, map_index, pair=None):
        """``pose [3] -> []``: the reward's distance (None: Euclidean, ``robot``'s default);
        in the random-pairs task, to the target of ``pair`` (its field)."""
        if self._fields is None:
            return None
        if pair is not None:
            fields, index = self._pair_fields, self._pair_field(map_index, pair)
            return lambda pose: field_lookup(fields, pose[:2], self.field_resolution, index)
        return lambda pose: field_lookup(self._fields, pose[:2], self.field_resolution, map_index)

    def _pair_field(self, map_index, pair):
        """Index of the field of target ``pair`` of layout ``map_index`` in ``_pair_fields``."""
        return map_index * self._pairs.targets.shape[1] + pair

    def _draw_pair(self, key: jax.Array, map_index: jax.Array) -> dict:
        """A random-pairs episode's pair on layout ``map_index`` from ``key``: ``{"pair":
        [] i32 target index, "start": [3] pose, "target": [2], "shortest": [] f32 metres}``."""
        target_key, start_key, heading_key = jax.random.split(key, 3)
        pairs = jax.tree_util.tree_map(lambda x: x[map_index], self._pairs)
        count = self._pair_count[map_index]
        pair = jax.random.randint(target_key, (), 0, count, dtype=jnp.int32)
        logits = jnp.where(pairs.valid[pair], 0.0, -jnp.inf)
        start = jax.random.categorical(start_key, logits)
        jitter = self.config.pair_heading_jitter
        turn = jax.random.uniform(heading_key, (), minval=-jitter, maxval=jitter)
        heading = pairs.headings[pair, start] + turn
        pose = jnp.concatenate([pairs.starts[start], heading[None]]).astype(jnp.float32)
        shortest = pairs.shortest[pair, start]
        # random-starts only (checked by the config): some starts at the map's own start
        # or on its certified plan, the shares drawn from one uniform number.
        map_share, plan_share = self.config.map_start_fraction, self.config.plan_start_fraction
        if map_share > 0 or plan_share > 0:
            u = jax.random.uniform(jax.random.fold_in(key, 1))
            field = self._pair_field(map_index, pair)

            def start_at(where, other, pose, shortest):
                there = field_lookup(self._pair_fields, other[:2], self.field_resolution, field)
                return jnp.where(where, other, pose), jnp.where(where, there, shortest)

            if plan_share > 0:
                plan = jnp.asarray(self.plan_poses)
                k = jax.random.randint(jax.random.fold_in(key, 2), (), 0, plan.shape[0])
                on_plan = (u >= map_share) & (u < map_share + plan_share)
                pose, shortest = start_at(on_plan, plan[k], pose, shortest)
            if map_share > 0:
                pose, shortest = start_at(u < map_share, self._start_pose, pose, shortest)
        return {
            "pair": pair,
            "start": pose,
            "target": pairs.targets[pair],
            "shortest": shortest,
        }

    def _new_episode(
        self, key: jax.Array, map_index: jax.Array | int | None = None
    ) -> tuple[rb.RobotState, jax.Array, jax.Array, dict]:
        """A fresh episode from ``key``: (robot state, obs ``[O]``, map index ``[]`` i32,
        the random-pairs task's info entries or ``{}``).

        ``map_index``: the layout (default: drawn from ``key`` in random mode).
        """
        map_key, noise_key = jax.random.split(key)
        if self.pairs is not None:
            if map_index is not None:
                map_index = jnp.asarray(map_index, jnp.int32)
            elif self.num_maps > 1:  # the layout first, then its pair (a key of its own)
                map_key, layout_key = jax.random.split(map_key)
                map_index = jax.random.randint(layout_key, (), 0, self.num_maps, dtype=jnp.int32)
            else:
                map_index = jnp.zeros((), jnp.int32)
            pair = self._draw_pair(map_key, map_index)
            robot_state, obs = rb.robot_reset(
                self.config.robot,
                pair["start"],
                pair["target"],
                noise_key,
                self._ranges_fn(map_index),
                self._distance_fn(map_index, pair["pair"]),
            )
            return robot_state, obs, map_index, pair
        if map_index is not None:
            map_index = jnp.asarray(map_index, jnp.int32)
        elif self.num_maps > 1:
            map_index = jax.random.randint(map_key, (), 0, self.num_maps, dtype=jnp.int32)
        else:
            map_index = jnp.zeros((), jnp.int32)
        ranges = self._start_ranges[map_index]
        robot_state, obs = rb.robot_reset(
            self.config.robot,
            self._start_pose,
            self._target,
            noise_key,
            lambda _: ranges,
            self._distance_fn(map_index),
        )
        return robot_state, obs, map_index, {}

    def reset(self, rng: jax.Array) -> State:
        """Start an episode. ``rng``: a PRNG key. Returns a ``State`` with ``obs [O]`` f32."""
        return self.reset_at(rng)

    def reset_at(self, rng: jax.Array, map_index: jax.Array | int | None = None) -> State:
        """``reset`` on layout ``map_index`` of the pool (default: drawn, in random mode);
        later auto-resets draw as usual."""
        episode_key, carry_key = jax.random.split(rng)
        robot_state, obs, map_index, pair = self._new_episode(episode_key, map_index)
        zero = jnp.zeros((), jnp.float32)
        info = episode.episode_info(
            {},
            robot=robot_state,
            key=carry_key,
            truncated=zero,
            last_obs=obs,
            last_pose=robot_state.pose,
            path=robot_state.metrics,
            map=map_index,
            **pair,
        )
        return State(
            pipeline_state=None,
            obs=obs,
            reward=zero,
            done=zero,
            metrics=episode.zero_metrics(),
            info=info,
        )

    def step(self, state: State, action: jax.Array) -> State:
        """One action for one env; see the module docstring for auto-reset and info."""
        config = self.config
        info = state.info
        map_index = info["map"]
        key = info["key"]
        if self._needs_key:
            key, noise_key, reset_key = jax.random.split(key, 3)
        else:
            noise_key = reset_key = key
        pair = info.get("pair")
        out = rb.robot_step(
            config.robot,
            config.reward,
            info["robot"],
            jnp.asarray(action).astype(jnp.int32),
            self._target if pair is None else info["target"],
            noise_key,
            self._ranges_fn(map_index),
            self._collides_fn(map_index),
            self._distance_fn(map_index, pair),
        )
        done = out.terminated | out.truncated
        metrics = episode.step_metrics(
            out.parts, success=out.reached, collision=out.collided, timeout=out.truncated
        )
        robot_state, obs = out.state, out.obs
        pair_info = {
            key: info[key] for key in ("pair", "start", "target", "shortest") if key in info
        }
        if config.auto_reset:
            fresh_robot, fresh_obs, fresh_map, fresh_pair = self._new_episode(reset_key)
            robot_state, obs, map_index, pair_info = rb.where_done(
                done,
                (fresh_robot, fresh_obs, fresh_map, fresh_pair),
                (robot_state, obs, map_index, pair_info),
            )
        new_info = episode.episode_info(
            info,
            robot=robot_state,
            key=key,
            truncated=out.truncated,
            last_obs=out.obs,
            last_pose=out.state.pose,
            path=out.state.metrics,
            map=map_index,
            **pair_info,
        )
        return state.replace(
            obs=obs,
            reward=out.reward,
            done=done.astype(jnp.float32),
            metrics=metrics,
            info=new_info,
        )


def _stack_pairs(tables: list[planning.PairTable]) -> tuple[planning.PairTable, np.ndarray]:
    """The layouts' pair tables as one with a leading ``[M]`` axis, and ``[M]`` i32 the
    number of targets of each. Targets (with their fields) and starts are padded with
    copies of the last one, the padded pairs marked invalid, so padding is never drawn."""
    num_targets = max(len(t.targets) for t in tables)
    num_starts = max(len(t.starts) for t in tables)

    def pad(x, axis, size, invalid=None):
        extra = size - x.shape[axis]
        if extra == 0:
            return x
        if invalid is not None:
            shape = list(x.shape)
            shape[axis] = extra
            return np.concatenate([x, np.full(shape, invalid, x.dtype)], axis=axis)
        edge = np.take(x, [-1], axis=axis)
        return np.concatenate([x, np.repeat(edge, extra, axis=axis)], axis=axis)

    def padded(t: planning.PairTable) -> planning.PairTable:
        grid = {
            name: pad(pad(getattr(t, name), 0, num_targets), 1, num_starts, invalid)
            for name, invalid in (("shortest", 0.0), ("valid", False), ("headings", 0.0))
        }
        # Padded targets repeat the last one, whose starts are valid: mark them invalid.
        grid["valid"][len(t.targets) :] = False
        return planning.PairTable(
            targets=pad(t.targets, 0, num_targets),
            starts=pad(t.starts, 0, num_starts),
            fields=pad(t.fields, 0, num_targets),
            **grid,
        )

    stacked = [padded(t) for t in tables]
    table = planning.PairTable(*(np.stack(leaves) for leaves in zip(*stacked, strict=True)))
    return table, np.asarray([len(t.targets) for t in tables], np.int32)


def make_env(config: GridConfig) -> GridEnv:
    """Registry factory: ``GridConfig -> GridEnv``."""
    return GridEnv(config)


def make_file_env(config: GridConfig) -> GridEnv:
    """Registry factory of ``grid-file``: needs ``map_path``."""
    if config.map_path is None:
        raise ValueError("env grid-file needs map_path=PATH (a text or PNG map file)")
    return GridEnv(config)
