"""``scene-random``: an E1-like MJX scene whose boxes change every episode.

Each episode (every reset, auto-resets included) draws one layout from a pool of
layouts generated and certified on the host when the env is built
(``envs/scene_pool.py``: 8-16 boxes of 0.5-2.5 m a side in the 12 m arena, every
passage at least ``clearance`` wide, starts and goals 1 m from obstacles in one
connected free region), cached on disk; ``layout_seed`` picks the pool and
``held_out=True`` draws it from a separate random stream that training pools never
use (default sizes: 512 training layouts, 128 held-out ones). ``scene-random-movers``
adds E2's two bouncing capsules.

The env is ``envs.mjx.env.MjxSceneEnv`` on an MJCF with ``max_boxes`` box geoms
(unused ones parked outside the arena). Its ``_scene(k)`` gathers layout ``k`` of the
pool into the parent's ``SceneArrays``: the exact clearance's boxes, the movers'
bounce boxes, the goal and mover point tables, and an ``mjx.Model`` whose
``geom_pos``, ``geom_size`` and ``geom_rbound`` are the layout's (the batched-model
pattern: under ``vmap`` every env steps its own model, no Python loop). The parent's
step and reset take that value as an argument, so they run unchanged on any layout.
``info["layout"]`` is the running episode's layout index.

- ``kinematic`` mode: exact arcs; ranges are an exact 2-D ray cast against the
  layout's boxes, the arena walls and the capsules (``cast_ranges``: the sensors
  sit at the robot's centre height, where every obstacle is a vertical prism);
  collisions the exact sphere-box test of E1's kinematic mode.
- ``dynamic`` mode: ``mjx.step`` physics on the episode's model; ranges are
  ``mjx.ray`` casts on it, as in E1's dynamic mode.

Tasks: ``random-goals`` (training, E1's: a random start and ``num_goals`` random
goals) and ``random-pairs`` (evaluation: one start and goal per episode from
``pairs_per_layout`` pairs per layout, fixed when the env is built, the start heading
down the geodesic field; ``info["shortest"]`` is the pair's geodesic length for SPL,
``info["pair"]`` its index).
"""

from __future__ import annotations

import dataclasses
from functools import cached_property
from typing import ClassVar

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import State
from mujoco import mjx

from envs import render, scene_pool
from envs import robot as rb
from envs.layouts import SceneLayout
from envs.mjx.config import SceneConfig
from envs.mjx.env import MjxSceneEnv, PointTable, SceneArrays, _mjx_promotion, fresh_task
from envs.mjx.geometry import robot_clearance
from envs.mjx.mjcf import GROUP_OBSTACLE

TASKS = ("random-goals", "random-pairs")
DEFAULT_LAYOUTS = {False: 512, True: 128}  # training pool, held-out pool
# The arena and movers of the generated scenes; the boxes come from the pool.
BASE = SceneLayout(name="scene-random", boxes=(), waypoints=((6.0, 6.0),))
BASE_MOVERS = dataclasses.replace(
    BASE, name="scene-random-movers", num_movers=2, mover_starts=((7.6, 4.5), (4.5, 7.6))
)
_CHOICE_SALT = 0x5CE7E  # folds a reset key into the key of its layout (and pair) draw


def _int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


@dataclasses.dataclass(frozen=True)
class RandomSceneConfig(SceneConfig):
    """``SceneConfig`` plus the pool (module docstring). ``layout`` gives the arena and
    movers only (its boxes must be empty: they come from the pool).

    Attributes (beyond ``SceneConfig``'s):
      num_layouts: pool size (None: 512, or 128 with ``held_out``).
      layout_seed: which pool; held_out: draw it from the held-out stream.
      min_boxes, max_boxes, min_side, max_side, clearance: the generator (metres).
      pairs_per_layout, pair_seed, min_pair_distance: the ``random-pairs`` task.
    """

    layout: SceneLayout = dataclasses.field(default_factory=lambda: BASE)
    task: str = "random-goals"
    num_layouts: int | None = None
    layout_seed: int = 0
    held_out: bool = False
    min_boxes: int = 8
    max_boxes: int = 16
    min_side: float = 0.5
    max_side: float = 2.5
    clearance: float = 1.8
    pairs_per_layout: int = 2
    pair_seed: int = 0
    min_pair_distance: float = 2.0
    tasks: ClassVar[tuple[str, ...]] = TASKS

    def __post_init__(self):
        super().__post_init__()
        check = scene_pool_check
        check(not self.layout.boxes, "layout.boxes must be empty: the pool supplies the boxes")
        check(self.num_layouts is None or (_int(self.num_layouts) and self.num_layouts >= 1),
              f"num_layouts must be None or an int >= 1, got {self.num_layouts!r}")  # fmt: skip
        check(_int(self.layout_seed) and self.layout_seed >= 0,
              f"layout_seed must be an int >= 0, got {self.layout_seed!r}")  # fmt: skip
        check(isinstance(self.held_out, bool), f"held_out must be a bool, got {self.held_out!r}")
        ints = _int(self.min_boxes) and _int(self.max_boxes)
        check(ints and 1 <= self.min_boxes <= self.max_boxes <= 32,
              f"need ints 1 <= min_boxes <= max_boxes <= 32, got {self.min_boxes!r}, "
              f"{self.max_boxes!r}")  # fmt: skip
        check(0 < self.min_side <= self.max_side,
              f"need 0 < min_side <= max_side, got {self.min_side}, {self.max_side}")  # fmt: skip
        check(self.clearance > 2 * self.robot.radius,
              f"clearance must exceed the robot's diameter {2 * self.robot.radius} m, "
              f"got {self.clearance}")  # fmt: skip
        check(self.max_side + 2 * self.clearance < self.layout.arena_size,
              f"max_side + 2 clearance must be < the arena ({self.layout.arena_size} m), "
              f"got {self.max_side} + 2 x {self.clearance}")  # fmt: skip
        check(_int(self.pairs_per_layout) and self.pairs_per_layout >= 1,
              f"pairs_per_layout must be an int >= 1, got {self.pairs_per_layout!r}")  # fmt: skip
        check(_int(self.pair_seed) and self.pair_seed >= 0,
              f"pair_seed must be an int >= 0, got {self.pair_seed!r}")  # fmt: skip
        check(self.min_pair_distance >= 0,
              f"min_pair_distance must be >= 0, got {self.min_pair_distance}")  # fmt: skip

    @property
    def pool_size(self) -> int:
        return DEFAULT_LAYOUTS[self.held_out] if self.num_layouts is None else self.num_layouts

    @property
    def num_legs(self) -> int:
        return 1 if self.task == "random-pairs" else self.num_goals

    @property
    def spec(self) -> scene_pool.GeneratorSpec:
        return scene_pool.GeneratorSpec(
            arena_size=float(self.layout.arena_size),
            min_boxes=self.min_boxes,
            max_boxes=self.max_boxes,
            min_side=float(self.min_side),
            max_side=float(self.max_side),
            clearance=float(self.clearance),
            robot_radius=float(self.robot.radius),
            goal_clearance=float(self.goal_clearance),
            mover_clearance=float(self.mover_clearance),
        )


def scene_pool_check(ok: bool, message: str) -> None:
    if not ok:
        raise ValueError(message)


def default_config() -> RandomSceneConfig:
    return RandomSceneConfig()


def default_movers_config() -> RandomSceneConfig:
    return RandomSceneConfig(layout=BASE_MOVERS)


def cast_ranges(pose, angles, box_lo, box_hi, arena_size, max_range, mover_xy, mover_radius):
    """Exact 2-D ranges from ``pose [3]`` along ``pose[2] + angles [S]``: the nearest hit
    of the boxes ``[lo, hi]`` (``[B, 2]`` corners; slab test), the inside of the arena's
    walls and the capsules (circles of ``mover_radius`` at ``mover_xy [M, 2]``), capped
    at ``max_range``. ``[S]`` f32."""
    origin = pose[:2]
    theta = pose[2] + angles
    d = jnp.stack([jnp.cos(theta), jnp.sin(theta)], axis=-1)  # [S, 2]
    tiny = 1e-9
    safe = jnp.where(jnp.abs(d) < tiny, jnp.where(d < 0, -tiny, tiny), d)
    inv = 1.0 / safe
    t1 = (box_lo[None] - origin) * inv[:, None]  # [S, B, 2]
    t2 = (box_hi[None] - origin) * inv[:, None]
    near = jnp.max(jnp.minimum(t1, t2), axis=-1)
    far = jnp.min(jnp.maximum(t1, t2), axis=-1)
    box_t = jnp.where((far >= near) & (near >= 0), near, jnp.inf).min(axis=-1)
    exits = jnp.where(safe > 0, (arena_size - origin) * inv, -origin * inv)  # [S, 2]
    dist = jnp.minimum(box_t, jnp.min(exits, axis=-1))
    if mover_xy.shape[0]:
        oc = origin[None] - mover_xy  # [M, 2]
        b = d @ oc.T  # [S, M]
        c = jnp.sum(oc * oc, axis=-1) - mover_radius**2
        disc = b * b - c[None]
        t = -b - jnp.sqrt(jnp.maximum(disc, 0.0))
        dist = jnp.minimum(dist, jnp.where((disc >= 0) & (t >= 0), t, jnp.inf).min(axis=-1))
    return jnp.minimum(dist, max_range).astype(jnp.float32)


class RandomSceneEnv(MjxSceneEnv):
    """``scene-random`` / ``scene-random-movers`` (module docstring).

    Introspection beyond ``MjxSceneEnv``'s: ``pool`` (``scene_pool.ScenePool``),
    ``pairs`` (``PairTable`` or None), ``num_layouts``, ``scene_layout(k)``, and
    ``ranges_at``, ``mjx_ranges_at``, ``clearance_at``, ``scene_drawing`` on layout ``k``.
    """

    def __init__(self, config: RandomSceneConfig):
        spec = config.spec
        pool = scene_pool.scene_pool(config.pool_size, config.layout_seed, config.held_out, spec)
        self.pool = pool
        template = dataclasses.replace(
            config.layout, boxes=tuple(tuple(b) for b in pool.boxes[0].tolist())
        )
        base = {f.name: getattr(config, f.name) for f in dataclasses.fields(SceneConfig)}
        super().__init__(SceneConfig(**{**base, "layout": template, "task": "random-goals"}))
        self.config = config
        m = self.mj_model
        self._box_geoms = np.asarray([m.geom(f"box{i}").id for i in range(config.max_boxes)])
        obstacles = [
            i
            for i in range(m.ngeom)
            if m.geom_type[i] == mujoco.mjtGeom.mjGEOM_BOX
            and m.geom_group[i] == GROUP_OBSTACLE
            and m.body_mocapid[m.geom_bodyid[i]] < 0
        ]  # the rows of scene_geometry's boxes
        self._geometry_rows = np.asarray([obstacles.index(g) for g in self._box_geoms])
        boxes = pool.boxes.astype(np.float32)
        z = np.full(boxes.shape[:-1] + (1,), config.layout.obstacle_height / 2, np.float32)
        half = np.concatenate([boxes[..., 2:] / 2, z], axis=-1)
        self._pool_pos = jnp.asarray(np.concatenate([boxes[..., :2], z], axis=-1))
        self._pool_half = jnp.asarray(half)
        self._pool_rbound = jnp.asarray(np.linalg.norm(half, axis=-1))
        self._pool_lo = jnp.asarray(boxes[..., :2] - boxes[..., 2:] / 2)
        self._pool_hi = jnp.asarray(boxes[..., :2] + boxes[..., 2:] / 2)
        self._goal_points = jnp.asarray(pool.goal_points)
        self._goal_count = jnp.asarray(pool.goal_count)
        self._mover_points = jnp.asarray(pool.mover_points)
        self._mover_count = jnp.asarray(pool.mover_count)
        self.pairs = None
        if config.task == "random-pairs":
            self.pairs = scene_pool.pair_table(
                pool, spec, config.pairs_per_layout, config.pair_seed, config.min_pair_distance
            )
            self._pairs = jax.tree_util.tree_map(jnp.asarray, self.pairs)

    # -- the pool ----------------------------------------------------------------

    @property
    def num_layouts(self) -> int:
        return int(self.pool.boxes.shape[0])

    def scene_layout(self, k: int) -> SceneLayout:
        """Layout ``k`` of the pool as a ``SceneLayout`` (its real boxes only)."""
        boxes = self.pool.boxes[k, : self.pool.num_boxes[k]]
        return scene_pool.layout_of(boxes, self.config.spec, f"{self.config.layout.name}-{k}")

    # -- per-scene pieces the parent calls ---------------------------------------

    def _scene(self, layout: jax.Array) -> SceneArrays:
        """Layout ``layout`` (``[]`` i32) of the pool as the parent's ``SceneArrays``:
        the base scene with its box slots overwritten by the layout's boxes, and the
        layout's padded point tables."""
        k, base = layout, self._base_scene
        pos, half, rows = self._pool_pos[k], self._pool_half[k], self._geometry_rows
        geometry = base.geometry._replace(
            box_pos=base.geometry.box_pos.at[rows].set(pos),
            box_half=base.geometry.box_half.at[rows].set(half),
        )
        ids, model = self._box_geoms, base.mjx_model
        model = model.replace(
            geom_pos=model.geom_pos.at[ids].set(pos),
            geom_size=model.geom_size.at[ids].set(half),
            geom_rbound=model.geom_rbound.at[ids].set(self._pool_rbound[k]),
        )
        return SceneArrays(
            geometry=geometry,
            mjx_model=model,
            box_lo=self._pool_lo[k],
            box_hi=self._pool_hi[k],
            goal_table=PointTable(self._goal_points[k], self._goal_count[k]),
            mover_table=PointTable(self._mover_points[k], self._mover_count[k]),
        )

    def _ranges(self, scene: SceneArrays, pose: jax.Array, mover_xy: jax.Array) -> jax.Array:
        """Kinematic-mode ranges: ``cast_ranges`` against ``scene``'s boxes (the parent's
        ``mjx.ray`` cast reads a fixed geom frame, which has the base scene's boxes)."""
        robot = self.config.robot
        return cast_ranges(
            pose, self._sensor_offsets, scene.box_lo, scene.box_hi, self.layout.arena_size,
            robot.max_range, mover_xy, self.layout.mover_radius,
        )  # fmt: skip

    def _next_target(self, scene, key, task, pose, standing=None, tour=None):
        if self.config.task == "random-pairs":
            return task.target  # one leg: reaching it ends the episode
        return super()._next_target(scene, key, task, pose, standing, tour=tour)

    def _choice(self, key: jax.Array, layout=None) -> dict:
        """The episode's ``layout`` (and, random-pairs, ``pair`` and ``shortest``) drawn
        from its reset key; a pure function of the key, so ``step`` can redo it."""
        choice = jax.random.fold_in(key, _CHOICE_SALT)
        if layout is None:
            layout = jax.random.randint(choice, (), 0, self.num_layouts, dtype=jnp.int32)
        out = {"layout": jnp.asarray(layout, jnp.int32)}
        if self.pairs is not None:
            pair = jax.random.randint(
                jax.random.fold_in(choice, 1), (), 0, self.config.pairs_per_layout, jnp.int32
            )
            out.update(pair=pair, shortest=self._pairs.shortest[out["layout"], pair])
        return out

    def _episode(self, key, pose=None, movers=None, layout=None):
        """``((robot state, obs, task, movers, physics data or None), choice)``."""
        choice = self._choice(key, layout)
        k = choice["layout"]
        scene = self._scene(k)
        pose_key, heading_key, target_key, mover_key, noise_key = jax.random.split(key, 5)
        config = self.config
        if self.pairs is not None:
            target = self._pairs.targets[k, choice["pair"]]
            if pose is None:
                pose = self._pairs.starts[k, choice["pair"]]
            pose = jnp.asarray(pose, jnp.float32)
        else:
            if pose is None:
                pose = self._random_pose(scene, pose_key, heading_key)
            pose = jnp.asarray(pose, jnp.float32)
            target = self._first_target(scene, target_key, pose)
        movers = self._episode_movers(scene, mover_key, pose, target, movers)
        ranges = self._ranges(scene, pose, movers.pos)
        robot_state, obs = rb.robot_reset(config.robot, pose, target, noise_key, lambda _: ranges)
        task = fresh_task(target, config.num_legs)
        data = self._physics_data(scene, pose, movers) if config.mode == "dynamic" else None
        return (robot_state, obs, task, movers, data), choice

    def _new_episode(self, key, pose=None, movers=None):
        """The parent's fresh episode (used by its auto-reset), on a drawn layout."""
        return self._episode(key, pose, movers)[0]

    # -- brax Env contract -----------------------------------------------------------

    def reset_at(self, rng, pose=None, movers=None, layout=None) -> State:
        """``reset`` on layout ``layout`` (default: drawn), optionally from ``pose [3]``
        and/or a ``MoverState``; later auto-resets draw as usual. (With ``pose`` in the
        random-pairs task, ``info["shortest"]`` is still the pair's start's.)"""
        episode_key, carry_key = jax.random.split(rng)
        fresh, choice = self._episode(episode_key, pose, movers, layout)
        return self._first_state(fresh, carry_key, **choice)

    def step(self, state: State, action: jax.Array) -> State:
        """The parent's step on the episode's layout; an auto-reset draws a new one."""
        info = state.info
        new = self._step_on(self._scene(info["layout"]), state, action)
        if not self.config.auto_reset:
            return new
        # The parent's auto-reset used the 4th split of the key (MjxSceneEnv.step).
        fresh = self._choice(jax.random.split(info["key"], 4)[3])
        done = new.done > 0
        chosen = {name: jnp.where(done, value, info[name]) for name, value in fresh.items()}
        return new.replace(info={**new.info, **chosen})

    # -- introspection (host side) -----------------------------------------------------

    @cached_property
    def _batched(self):
        def ranges(k, pose, m):
            return self._ranges(self._scene(k), pose, m)

        def mjx_ranges(k, pose, m):
            scene = self._scene(k)
            data = mjx.make_data(scene.mjx_model)
            if self.num_movers:
                z = jnp.broadcast_to(scene.geometry.mover_z, (self.num_movers, 1))
                mocap = data.mocap_pos.at[self.mover_mocap].set(jnp.concatenate([m, z], -1))
                data = data.replace(mocap_pos=mocap)
            with _mjx_promotion():
                data = mjx.kinematics(scene.mjx_model, data)
            return self._cast(scene, data, pose)

        def clearance(k, xy, m):
            return robot_clearance(self._scene(k).geometry, xy, m)

        vm = lambda f: jax.jit(jax.vmap(f, in_axes=(None, 0, 0)))
        return {"ranges": vm(ranges), "mjx": vm(mjx_ranges), "clearance": vm(clearance)}

    def _call(self, which, layout, x, width, mover_xy):
        x = jnp.asarray(x, jnp.float32)[..., :width]
        batch = x.shape[:-1]
        out = self._batched[which](
            jnp.int32(layout), x.reshape(-1, width), self._movers_for(mover_xy, batch)
        )
        return out.reshape(batch + out.shape[1:])

    def ranges_at(self, pose, mover_xy=None, layout: int = 0) -> jax.Array:
        """Kinematic-mode ranges (``cast_ranges``) on ``layout``: ``[..., 3] -> [..., S]``."""
        return self._call("ranges", layout, pose, 3, mover_xy)

    def mjx_ranges_at(self, pose, mover_xy=None, layout: int = 0) -> jax.Array:
        """Dynamic-mode ranges (``mjx.ray`` on the layout's model): ``[..., 3] -> [..., S]``."""
        return self._call("mjx", layout, pose, 3, mover_xy)

    def clearance_at(self, xy, mover_xy=None, layout: int = 0) -> jax.Array:
        """Signed robot-surface clearance on layout ``layout``: ``[..., 2|3] -> [...]``."""
        return self._call("clearance", layout, xy, 2, mover_xy)

    def collides_at(self, xy, mover_xy=None, layout: int = 0) -> jax.Array:
        return self.clearance_at(xy, mover_xy, layout) < 0

    def scene_drawing(self, layout: int = 0) -> dict:
        return {
            **render.scene_drawing(self.scene_layout(layout)),
            "goal_radius": self.config.robot.goal_radius,
        }


def make_env(config: RandomSceneConfig) -> RandomSceneEnv:
    """Registry factory: ``RandomSceneConfig -> RandomSceneEnv``."""
    return RandomSceneEnv(config)
