"""Gymnasium adapters of the registered JAX envs: ``make(name)`` and ``make_vec(name, N)``.

This is how users of stable-baselines3, Tianshou or CleanRL (and our benchmarks
against them) drive the grid maps and the MJX scenes. Both adapters step the jitted
JAX env underneath and move only the step's outputs to the host.

- ``make(name, render_mode=None, **overrides) -> GymEnv`` (a ``gymnasium.Env``): one
  env, ``jit(env.step)`` / ``jit(env.reset)``. The JAX env is built with
  ``auto_reset=False``, so the step that ends an episode returns the true last
  observation; stepping again before ``reset()`` raises ``gymnasium.error.ResetNeeded``
  rather than silently continuing a finished episode.
- ``make_vec(name, num_envs, autoreset_mode="NextStep", **overrides) -> GymVectorEnv``
  (a ``gymnasium.vector.VectorEnv``): ``jit(vmap(step))`` over ``num_envs`` with
  gymnasium's own autoreset semantics, ``metadata["autoreset_mode"]``:
  ``NEXT_STEP`` (default, as ``gymnasium.vector.SyncVectorEnv``): the step that ends
  an episode returns its true last observation; the *next* ``step`` ignores that
  env's action, resets it and returns the first observation with reward 0 and
  ``terminated = truncated = False``. ``SAME_STEP``: the ending step already returns
  the next episode's first observation; the true last one is in
  ``info["final_obs"]`` (an object array, ``None`` for envs that did not end, mask
  ``info["_final_obs"]``) and that step's info in ``info["final_info"]``.

Spaces: ``action_space = Discrete(A)`` (A = 5 for the paper's robot);
``observation_space = Box(low, high, (O,), float32)`` with the layout of
``envs/robot.py``: ranges / max range in ``[0, 1]`` (every range frame), target
distance / distance scale in ``[0, scene diagonal / distance scale]`` (the robot and
its targets never leave the scene), ``sin θ'``, ``cos θ'`` in ``[-1, 1]``, previous
``v / v_max`` in ``[0, 1]`` and
``ω / |ω|_max`` in ``[-1, 1]``.

``terminated`` is ``done and not info["truncation"]`` (collision or task done: no
bootstrap); ``truncated`` is the time-out (``RobotConfig.episode_step_limit``;
bootstrap from the returned observation).

Seeding: ``reset(seed=s)`` starts the JAX env from ``seed_key(s)``, which equals
``jax.random.key(s)`` for ``s < 2**32``, so a gymnasium episode can be replayed in
JAX; ``reset()`` without a seed draws the key from ``self.np_random`` (seeded by the
last seeded reset, as gymnasium requires). The vector env gives env ``i`` the seed
``s + i`` (as ``SyncVectorEnv`` does), so its first observations equal ``make``'s for
those seeds; its auto-resets draw keys from a per-env JAX key stream.

A fleet (``e1-fleet``: an observation row per robot) is refused with a pointer to
``envs.gym_fleet``, its own adapter.

``render()`` (``render_mode="rgb_array"``) returns an ``[H, W, 3]`` uint8 top-down
view: the scene of ``env.scene_drawing()``, the episode's path, the robot disc and
its heading, E2's moving cylinders. Host-side matplotlib (Agg), tens of ms a frame.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

import envs as _envs
from envs import robot as rb

RENDER_FPS = 1  # each action is held for 1 s (docs/robot.md)
_RENDER_SIZE_INCHES = (4.0, 4.0)
_RENDER_DPI = 100
_ROBOT_COLOUR = "tab:orange"
_PATH_COLOUR = "tab:blue"


# ---------------------------------------------------------------------------
# Pure helpers
# ---------------------------------------------------------------------------


def seed_key(seed: int) -> jax.Array:
    """A JAX PRNG key from a gymnasium seed in ``[0, 2**64)``.

    ``jax.random.key`` silently drops the high bits of seeds >= 2**32 without x64,
    so distinct large seeds (e.g. numpy-drawn ones) could collide; the two 32-bit
    halves go into the key data instead (equal to ``jax.random.key(seed)`` below
    2**32 for the default threefry keys).
    """
    return seed_keys([seed])[0]


def seed_keys(seeds) -> jax.Array:
    """``[N]`` JAX keys from N gymnasium seeds (``seed_key`` of each)."""
    values = []
    for seed in seeds:
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
            raise ValueError(f"seed must be an int, got {seed!r}")
        if not 0 <= int(seed) < 2**64:
            raise ValueError(f"seed must be in [0, 2**64), got {seed}")
        values.append(int(seed))
    if jax.random.key_data(jax.random.key(0)).shape != (2,):
        # Another key implementation: its own seeding is all we have.
        return jax.vmap(jax.random.key)(np.asarray([v % 2**32 for v in values], np.uint32))
    data = np.asarray([[v >> 32, v & 0xFFFFFFFF] for v in values], dtype=np.uint32)
    return jax.random.wrap_key_data(data.reshape(len(values), 2))


def _scene_diagonal(env) -> float:
    """Largest distance between two points of the scene, metres (inf if unknown)."""
    drawing = env.scene_drawing()
    extent = drawing.get("extent")
    if extent is not None:
        return math.hypot(extent[1] - extent[0], extent[3] - extent[2])
    if drawing.get("occupancy") is not None:
        height, width = np.asarray(drawing["occupancy"]).shape
        return math.hypot(height, width)
    return math.inf


def _scene_bounds(env) -> tuple[float, float, float, float]:
    """``(x_min, x_max, y_min, y_max)`` of the scene, metres (infinite if unknown)."""
    drawing = env.scene_drawing()
    if drawing.get("extent") is not None:
        return tuple(float(v) for v in drawing["extent"])
    if drawing.get("occupancy") is not None:
        height, width = np.asarray(drawing["occupancy"]).shape
        return 0.0, float(width), 0.0, float(height)
    return -math.inf, math.inf, -math.inf, math.inf


def observation_space(env) -> spaces.Box:
    """The ``Box`` of a JAX env's observation (layout: ``envs/robot.py``); module docstring.

    Raises ValueError if the env's observation size is not the robot's ``k S + M + 5``
    (and 4 more with ``observe_pose``).
    """
    robot = env.config.robot
    size = robot.observation_size
    if env.observation_size != size:
        raise ValueError(
            f"observation size {env.observation_size} is not the robot layout's {size}"
        )
    num_ranges, num_rates = robot.num_ranges, robot.num_rates  # k S ranges, M rates
    # A hair above the exact bound: float32 rounding of the distance must stay inside.
    max_distance = _scene_diagonal(env) / robot.distance_scale * (1 + 1e-4)
    low = np.concatenate([np.zeros(num_ranges), -np.ones(num_rates), [0.0, -1.0, -1.0, 0.0, -1.0]])
    high = np.concatenate([np.ones(num_ranges + num_rates), [max_distance, 1.0, 1.0, 1.0, 1.0]])
    if robot.observe_pose:  # x, y over the scene's bounds, then sin and cos of the heading
        x0, x1, y0, y1 = (v / robot.distance_scale for v in _scene_bounds(env))
        margin = 1e-4 * max(1.0, abs(x1 - x0), abs(y1 - y0))
        low = np.concatenate([low, [x0 - margin, y0 - margin, -1.0, -1.0]])
        high = np.concatenate([high, [x1 + margin, y1 + margin, 1.0, 1.0]])
    return spaces.Box(low.astype(np.float32), high.astype(np.float32), (size,), np.float32)


def _jax_env(name: str, overrides: dict[str, Any]):
    if "auto_reset" in overrides:
        raise ValueError(
            "auto_reset is owned by the gymnasium adapter (off in the JAX env; gymnasium "
            "semantics on top); do not pass it"
        )
    return _envs.make(name, auto_reset=False, **overrides)


def _check_jax_env(env) -> None:
    if getattr(env, "num_robots", None) is not None:
        raise ValueError(
            f"a fleet of {env.num_robots} robots has one observation row per robot; use "
            "envs.gym_fleet.make"
        )
    if getattr(env.config, "auto_reset", False):
        raise ValueError("the JAX env must be built with auto_reset=False for the adapter")


def _step_info(metrics: dict, last_pose: np.ndarray) -> dict[str, Any]:
    """Host info of one env's step: each metric a float, ``pose [3]`` f32 (fresh objects)."""
    info: dict[str, Any] = {name: float(value) for name, value in metrics.items()}
    info["pose"] = np.array(last_pose, dtype=np.float32)
    return info


def _robot_drawing(env, state, index: int | None = None) -> dict[str, Any]:
    """What ``render_rgb`` needs from a (batched, when ``index``) JAX state."""
    info = state.info
    take = (lambda x: np.asarray(x)) if index is None else (lambda x: np.asarray(x)[index])
    if getattr(env, "num_maps", 1) > 1:
        drawing = env.scene_drawing(int(take(info["map"])))
    else:
        drawing = env.scene_drawing()
    circles = []
    if getattr(env, "num_movers", 0) and "movers" in info:
        from envs import render

        radius = env.config.layout.mover_radius
        circles = [render.Circle(float(x), float(y), radius) for x, y in take(info["movers"].pos)]
    current_target = None
    if "task" in info:
        current_target = tuple(float(v) for v in take(info["task"].target))
    return {
        "drawing": drawing,
        "pose": take(info["robot"].pose),
        "circles": circles,
        "current_target": current_target,
    }


def render_rgb(
    drawing: dict[str, Any],
    pose: np.ndarray,
    *,
    robot_radius: float,
    path: np.ndarray | None = None,
    circles=(),
    current_target: tuple[float, float] | None = None,
    size_inches: tuple[float, float] = _RENDER_SIZE_INCHES,
    dpi: int = _RENDER_DPI,
) -> np.ndarray:
    """Top-down RGB frame: ``[H, W, 3]`` uint8 (``H, W = size_inches * dpi``).

    Args:
      drawing: ``env.scene_drawing()`` (keyword arguments of ``render.render_topdown``).
      pose: ``[3]`` robot pose; robot_radius: metres.
      path: ``[T, 2]`` positions of the episode so far (drawn as a line).
      circles: extra ``render.Circle`` obstacles (E2's movers).
      current_target: the target the observation describes, ringed.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle as CirclePatch

    from envs import render

    # A bare Figure on its own Agg canvas: no pyplot, no GUI, no global state.
    fig = Figure(figsize=size_inches, dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    occupancy = drawing.get("occupancy")
    render.draw_scene(
        ax,
        occupancy=occupancy,
        boxes=drawing.get("boxes", ()),
        circles=list(circles),
        grid_lines=False,
    )
    start = drawing.get("start")
    if start is not None:
        ax.plot([start[0]], [start[1]], "s", color="tab:green", markersize=6)
    targets = drawing.get("targets", {})
    points = targets.values() if isinstance(targets, dict) else targets
    for point in points:
        ax.plot([point[0]], [point[1]], "*", color="tab:red", markersize=9)
    if current_target is not None:
        ax.add_patch(
            CirclePatch(current_target, drawing.get("goal_radius") or 0.5, fill=False, ec="red")
        )
    if path is not None and len(path) > 1:
        xy = np.asarray(path, dtype=float)
        ax.plot(xy[:, 0], xy[:, 1], "-", color=_PATH_COLOUR, linewidth=1.5)
    x, y, theta = (float(v) for v in np.asarray(pose)[:3])
    ax.add_patch(CirclePatch((x, y), robot_radius, color=_ROBOT_COLOUR, zorder=6))
    ax.plot(
        [x, x + 1.5 * robot_radius * math.cos(theta)],
        [y, y + 1.5 * robot_radius * math.sin(theta)],
        "-",
        color="black",
        linewidth=1.5,
        zorder=7,
    )
    render.set_extent(ax, drawing.get("extent"), occupancy)
    ax.set_axis_off()
    canvas.draw()
    return np.array(canvas.buffer_rgba())[..., :3]


# ---------------------------------------------------------------------------
# One env
# ---------------------------------------------------------------------------


class GymEnv(gymnasium.Env):
    """One JAX env as a ``gymnasium.Env`` (module docstring for the semantics).

    Args:
      env: a JAX env (``GridEnv``, ``MjxSceneEnv``) built with ``auto_reset=False``.
      render_mode: ``None`` or ``"rgb_array"``.
    Info of ``step``: the env's per-step metrics as floats (``success``,
    ``collision``, ``timeout``, reward parts, ...) and ``pose`` ``[3]`` f32.
    Attributes: ``jax_env``, ``state`` (the current JAX ``State``, read-only use).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": RENDER_FPS}

    def __init__(self, env, render_mode: str | None = None):
        _check_jax_env(env)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, "
                f"got {render_mode!r}"
            )
        self.jax_env = env
        self.render_mode = render_mode
        self.observation_space = observation_space(env)
        self.action_space = spaces.Discrete(env.action_size)
        self._reset_fn = jax.jit(env.reset)
        self._step_fn = jax.jit(env.step)
        self.state = None
        self._needs_reset = True
        self._path: list[np.ndarray] = []

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode: ``(obs [O] f32, info)``; ``seed`` as in the module docstring."""
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(0, 2**63))
        self.state = self._reset_fn(seed_key(seed))
        obs, pose = jax.device_get((self.state.obs, self.state.info["robot"].pose))
        self._needs_reset = False
        self._path = [np.array(pose[:2])]
        return np.array(obs, dtype=np.float32), {"pose": np.array(pose, dtype=np.float32)}

    def step(self, action):
        """One 1 s action: ``(obs, reward, terminated, truncated, info)``."""
        if self._needs_reset:
            raise gymnasium.error.ResetNeeded(
                "call reset() before step() (first episode, or the last one has ended)"
            )
        if not self.action_space.contains(action):
            raise ValueError(f"action must be an int in [0, {self.action_space.n}), got {action!r}")
        self.state = self._step_fn(self.state, jnp.asarray(int(action), jnp.int32))
        obs, reward, done, truncation, metrics, pose = jax.device_get(
            (
                self.state.obs,
                self.state.reward,
                self.state.done,
                self.state.info["truncation"],
                self.state.metrics,
                self.state.info["last_pose"],
            )
        )
        truncated = bool(truncation > 0)
        terminated = bool(done > 0) and not truncated
        self._needs_reset = terminated or truncated
        self._path.append(np.array(pose[:2]))
        info = _step_info(metrics, pose)
        return np.array(obs, dtype=np.float32), float(reward), terminated, truncated, info

    def render(self):
        """``[H, W, 3]`` uint8 top-down frame (``render_mode="rgb_array"``), else ``None``."""
        if self.render_mode is None:
            return None
        if self.state is None:
            raise gymnasium.error.ResetNeeded("call reset() before render()")
        return render_rgb(
            **_robot_drawing(self.jax_env, self.state),
            robot_radius=self.jax_env.config.robot.radius,
            path=np.stack(self._path),
        )


def make(name: str, render_mode: str | None = None, **overrides) -> GymEnv:
    """Registered env ``name`` (``envs.list_envs()``) with config ``overrides`` as a
    ``gymnasium.Env``. ``auto_reset`` may not be overridden (the adapter owns it)."""
    return GymEnv(_jax_env(name, overrides), render_mode=render_mode)


# ---------------------------------------------------------------------------
# Many envs
# ---------------------------------------------------------------------------


def _select(mask: jax.Array, a, b):
    """Per-env ``where(mask, a, b)`` over batched pytrees (``mask [N]`` bool)."""
    return jax.vmap(rb.where_done)(mask, a, b)


class GymVectorEnv(gymnasium.vector.VectorEnv):
    """``num_envs`` copies of a JAX env as a ``gymnasium.vector.VectorEnv``.

    One jitted ``vmap`` per call steps every env (module docstring for the autoreset
    modes). ``reset(options={"reset_mask": mask})`` resets only the envs in ``mask``
    (``[N]`` bool). Info of ``step``: each metric as ``[N]`` with its ``_name`` mask
    (False for envs that were being reset in ``NEXT_STEP``) and ``pose [N, 3]``.

    Args:
      env: a JAX env built with ``auto_reset=False``; num_envs: N >= 1;
      autoreset_mode: ``AutoresetMode.NEXT_STEP`` / ``SAME_STEP`` (or their strings);
      render_mode: ``None`` or ``"rgb_array"`` (``render()`` gives one frame per env).
    """

    def __init__(
        self,
        env,
        num_envs: int,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        render_mode: str | None = None,
    ):
        _check_jax_env(env)
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            mode = None
        if mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
            raise ValueError(f"autoreset_mode must be NextStep or SameStep, got {autoreset_mode!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.jax_env = env
        self.num_envs = num_envs
        self.autoreset_mode = mode
        self.render_mode = render_mode
        self.metadata = {
            "autoreset_mode": mode,
            "render_modes": ["rgb_array"],
            "render_fps": RENDER_FPS,
        }
        self.single_observation_space = observation_space(env)
        self.single_action_space = spaces.Discrete(env.action_size)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._reset_fn = jax.jit(self._reset_batch)
        self._step_fn = jax.jit(self._step_batch)
        self.state = None  # batched JAX State
        self._keys = None  # [N] per-env key streams for auto-resets
        self._autoreset = np.zeros(num_envs, bool)

    # -- jitted bodies ------------------------------------------------------

    def _reset_batch(self, keys: jax.Array, mask: jax.Array, state):
        """Reset envs where ``mask [N]``; keys ``[N]`` (state ``None``: all)."""
        fresh = jax.vmap(self.jax_env.reset)(keys)
        # The stream's first key differs from the one the episode started from.
        streams = jax.vmap(lambda k: jax.random.fold_in(k, 1))(keys)
        if state is None:
            return fresh, streams
        return _select(mask, fresh, state), streams

    def _step_batch(self, state, actions: jax.Array, keys: jax.Array, reset_mask: jax.Array):
        """Step all envs, then apply the autoreset mode; returns (state, keys, outputs)."""
        split = jax.vmap(jax.random.split)(keys)
        keys, reset_keys = split[:, 0], split[:, 1]
        stepped = jax.vmap(self.jax_env.step)(state, actions)
        fresh = jax.vmap(self.jax_env.reset)(reset_keys)
        truncated = stepped.info["truncation"] > 0
        terminated = (stepped.done > 0) & ~truncated
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            # Envs whose episode ended last call ignore their action and restart.
            new_state = _select(reset_mask, fresh, stepped)
            out = {
                "obs": new_state.obs,
                "reward": jnp.where(reset_mask, 0.0, stepped.reward),
                "terminated": terminated & ~reset_mask,
                "truncated": truncated & ~reset_mask,
                "metrics": stepped.metrics,
                "pose": jnp.where(
                    reset_mask[:, None], fresh.info["robot"].pose, stepped.info["last_pose"]
                ),
                "has_step": ~reset_mask,
            }
        else:
            done = stepped.done > 0
            new_state = _select(done, fresh, stepped)
            out = {
                "obs": new_state.obs,
                "final_obs": stepped.obs,
                "reward": stepped.reward,
                "terminated": terminated,
                "truncated": truncated,
                "metrics": stepped.metrics,
                "pose": stepped.info["last_pose"],
                "has_step": jnp.ones_like(done),
            }
        return new_state, keys, out

    # -- gymnasium API --------------------------------------------------------

    def _seeds(self, seed) -> list[int]:
        if seed is None:
            return [int(s) for s in self.np_random.integers(0, 2**63, size=self.num_envs)]
        if isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            return [int(seed) + i for i in range(self.num_envs)]
        seeds = list(seed)
        if len(seeds) != self.num_envs:
            raise ValueError(f"need {self.num_envs} seeds, got {len(seeds)}")
        drawn = self.np_random.integers(0, 2**63, size=self.num_envs)
        return [int(d) if s is None else int(s) for s, d in zip(seeds, drawn, strict=True)]

    def reset(self, *, seed=None, options: dict[str, Any] | None = None):
        """Reset (all, or ``options["reset_mask"]``): ``(obs [N, O] f32, info)``.

        ``seed``: ``None``, an int ``s`` (env ``i`` gets ``s + i``) or a list of N.
        """
        if isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            super().reset(seed=int(seed))
        else:
            super().reset(seed=None)
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if mask is not None:
            mask = np.asarray(mask)
            if mask.shape != (self.num_envs,) or mask.dtype != np.bool_ or not mask.any():
                raise ValueError(
                    f"reset_mask must be a bool array of shape ({self.num_envs},) with a True"
                )
            if self.state is None:
                raise ValueError("reset_mask needs a full reset() first")
        keys = seed_keys(self._seeds(seed))
        if mask is None:
            self.state, self._keys = self._reset_fn(keys, jnp.ones(self.num_envs, bool), None)
            self._autoreset = np.zeros(self.num_envs, bool)
        else:
            self.state, streams = self._reset_fn(keys, jnp.asarray(mask), self.state)
            self._keys = jnp.where(jnp.asarray(mask), streams, self._keys)
            self._autoreset = self._autoreset & ~mask
        obs, pose = jax.device_get((self.state.obs, self.state.info["robot"].pose))
        return np.array(obs, dtype=np.float32), {"pose": np.array(pose, dtype=np.float32)}

    def step(self, actions):
        """Step all N envs: ``(obs [N, O], reward [N], terminated [N], truncated [N], info)``."""
        if self.state is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs,) or not np.all(
            (actions >= 0) & (actions < self.single_action_space.n)
        ):
            raise ValueError(
                f"actions must be [{self.num_envs}] ints in [0, {self.single_action_space.n}), "
                f"got {actions!r}"
            )
        self.state, self._keys, out = self._step_fn(
            self.state,
            jnp.asarray(actions, jnp.int32),
            self._keys,
            jnp.asarray(self._autoreset),
        )
        out = jax.device_get(out)
        terminated = np.array(out["terminated"], dtype=bool)
        truncated = np.array(out["truncated"], dtype=bool)
        has_step = np.array(out["has_step"], dtype=bool)
        info: dict[str, Any] = {}
        for name, value in out["metrics"].items():
            info[name] = np.array(value, dtype=np.float32)
            info[f"_{name}"] = has_step.copy()
        info["pose"] = np.array(out["pose"], dtype=np.float32)
        info["_pose"] = np.ones(self.num_envs, bool)
        done = terminated | truncated
        if self.autoreset_mode == AutoresetMode.SAME_STEP and done.any():
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(done):
                final_obs[i] = np.array(out["final_obs"][i], dtype=np.float32)
            info["final_obs"] = final_obs
            info["_final_obs"] = done.copy()
            final_info = {}
            for name, value in out["metrics"].items():
                final_info[name] = np.where(done, np.asarray(value, np.float32), 0.0)
                final_info[f"_{name}"] = done.copy()
            final_info["pose"] = info["pose"].copy()
            final_info["_pose"] = done.copy()
            info["final_info"] = final_info
            info["_final_info"] = done.copy()
        # NEXT_STEP: envs that ended now restart on the next call; SAME_STEP: already did.
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            self._autoreset = done
        else:
            self._autoreset = np.zeros(self.num_envs, bool)
        obs = np.array(out["obs"], dtype=np.float32)
        reward = np.array(out["reward"], dtype=np.float64)
        return obs, reward, terminated, truncated, info

    def render(self):
        """One ``[H, W, 3]`` uint8 frame per env (``render_mode="rgb_array"``), else ``None``."""
        if self.render_mode is None:
            return None
        if self.state is None:
            raise gymnasium.error.ResetNeeded("call reset() before render()")
        radius = self.jax_env.config.robot.radius
        return tuple(
            render_rgb(**_robot_drawing(self.jax_env, self.state, i), robot_radius=radius)
            for i in range(self.num_envs)
        )


def make_vec(
    name: str,
    num_envs: int,
    autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
    render_mode: str | None = None,
    **overrides,
) -> GymVectorEnv:
    """Registered env ``name`` with ``overrides`` as a ``gymnasium.vector.VectorEnv``
    of ``num_envs`` copies (one jitted vmapped step); autoreset modes in the docstring."""
    return GymVectorEnv(
        _jax_env(name, overrides), num_envs, autoreset_mode=autoreset_mode, render_mode=render_mode
    )
