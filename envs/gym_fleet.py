"""A gymnasium adapter of a fleet (`e1-fleet`): ``make(name="e1-fleet", **overrides)``.

The fleet counterpart of ``envs.gym.make``: one ``gymnasium.Env`` whose observation
and action hold every robot of a ``envs.mjx.fleet.FleetEnv`` (docs/fleet.md), stepping
``jit(env.step)`` underneath and moving only the step's outputs to the host.

Spaces: ``observation_space = Box[K, O]`` f32, each robot's row bounded as the single
robot's observation (``envs.gym.observation_space``); ``action_space =
MultiDiscrete([A] * K)``, one action per robot.

Reward: ``reward`` is the sum of the K robots' rewards (gymnasium's reward is one
number); each robot's own is ``info["rewards"] [K]``.

Episodes: the fleet keeps FleetEnv's per-robot episodes. A robot whose episode ends
(success, collision or its own time-out) starts a fresh one inside the same ``step``
while the others drive on, so the fleet as a whole never reaches a terminal state:
``terminated`` is always False. ``truncated`` is True at the step that makes
``max_episode_steps`` fleet steps since ``reset`` (default the robot's
``episode_step_limit``); stepping again before ``reset()`` raises
``gymnasium.error.ResetNeeded``. Each robot's own end is in ``info``:
``robot_terminated [K]`` (collision or task done: do not bootstrap that robot),
``robot_truncated [K]`` (its time-out) and ``final_obs [K, O]``, each robot's true
last observation of the step (the returned ``obs`` row of a robot that ended is
already its fresh episode's first one; the others' rows equal ``obs``).

Info of ``step``, per robot: ``rewards``, ``robot_terminated``, ``robot_truncated``,
``final_obs``, ``pose [K, 3]`` (where the step left each robot, before a restart),
and every metric of the env (``success``, ``collision``, ...) as ``[K]`` f32. Info of
``reset``: ``pose [K, 3]``.

Seeding as ``envs.gym``: ``reset(seed=s)`` starts the JAX env from
``envs.gym.seed_key(s)`` (``jax.random.key(s)`` below 2**32), so an episode can be
replayed in JAX; the restarts draw from the keys the JAX state carries. No
``render_mode`` (the fleet's pictures are ``experiments.fleet_figures``'s).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

import envs as _envs
from envs import gym as single

RENDER_FPS = single.RENDER_FPS


def observation_space(env) -> spaces.Box:
    """``Box[K, O]`` f32 of a fleet env: each robot's row bounded as one robot's."""
    one = single.observation_space(env)
    shape = (int(env.num_robots), one.shape[0])
    low, high = np.broadcast_to(one.low, shape), np.broadcast_to(one.high, shape)
    return spaces.Box(low.copy(), high.copy(), shape, np.float32)


def action_space(env) -> spaces.MultiDiscrete:
    """``MultiDiscrete([A] * K)``: one action of the robot's table per robot."""
    return spaces.MultiDiscrete(np.full(int(env.num_robots), env.action_size, np.int64))


class FleetGymEnv(gymnasium.Env):
    """A fleet JAX env as a ``gymnasium.Env`` (module docstring for the semantics).

    Args:
      env: a fleet env (``num_robots``, e.g. ``envs.make("e1-fleet")``) built with
        ``auto_reset=True``, so that each robot restarts on its own.
      max_episode_steps: fleet steps until ``truncated`` (default: the robot's
        ``episode_step_limit``).
    Attributes: ``jax_env``, ``state`` (the current JAX ``State``, read-only use),
    ``num_robots``, ``max_episode_steps``.
    """

    metadata = {"render_modes": [], "render_fps": RENDER_FPS}

    def __init__(self, env, max_episode_steps: int | None = None):
        if getattr(env, "num_robots", None) is None:
            raise ValueError(
                f"{type(env).__name__} is not a fleet (no num_robots); use envs.gym.make"
            )
        if not getattr(env.config, "auto_reset", False):
            raise ValueError("the fleet env must be built with auto_reset=True (robots restart)")
        limit = (
            env.config.robot.episode_step_limit if max_episode_steps is None else max_episode_steps
        )
        if isinstance(limit, bool) or not isinstance(limit, int | np.integer) or limit < 1:
            raise ValueError(f"max_episode_steps must be an int >= 1, got {max_episode_steps!r}")
        self.jax_env = env
        self.num_robots = int(env.num_robots)
        self.max_episode_steps = int(limit)
        self.render_mode = None
        self.observation_space = observation_space(env)
        self.action_space = action_space(env)
        self._reset_fn = jax.jit(env.reset)
        self._step_fn = jax.jit(env.step)
        self.state = None
        self._steps = 0
        self._needs_reset = True

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start every robot's episode: ``(obs [K, O] f32, {"pose": [K, 3]})``."""
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(0, 2**63))
        self.state = self._reset_fn(single.seed_key(seed))
        obs, pose = jax.device_get((self.state.obs, self.state.info["robot"].pose))
        self._steps = 0
        self._needs_reset = False
        return np.array(obs, dtype=np.float32), {"pose": np.array(pose, dtype=np.float32)}

    def step(self, action):
        """One 1 s action per robot, ``action [K]``: ``(obs [K, O], summed reward,
        terminated (always False), truncated, info)``."""
        if self._needs_reset:
            raise gymnasium.error.ResetNeeded(
                "call reset() before step() (first episode, or the last one was truncated)"
            )
        action = np.asarray(action)
        if not self.action_space.contains(action.astype(np.int64, copy=False)):
            raise ValueError(
                f"action must be {self.num_robots} ints in [0, {self.jax_env.action_size}), "
                f"got {action!r}"
            )
        self.state = self._step_fn(self.state, jnp.asarray(action, jnp.int32))
        info = self.state.info
        obs, reward, done, truncation, metrics, last_obs, pose = jax.device_get(
            (
                self.state.obs,
                self.state.reward,
                self.state.done,
                info["truncation"],
                self.state.metrics,
                info["last_obs"],
                info["last_pose"],
            )
        )
        robot_truncated = np.asarray(truncation) > 0
        rewards = np.array(reward, dtype=np.float32)
        step_info: dict[str, Any] = {
            name: np.array(value, dtype=np.float32) for name, value in metrics.items()
        }
        step_info.update(
            rewards=rewards,
            robot_terminated=(np.asarray(done) > 0) & ~robot_truncated,
            robot_truncated=robot_truncated,
            final_obs=np.array(last_obs, dtype=np.float32),
            pose=np.array(pose, dtype=np.float32),
        )
        self._steps += 1
        truncated = self._steps >= self.max_episode_steps
        self._needs_reset = truncated
        total = float(np.sum(rewards, dtype=np.float64))
        return np.array(obs, dtype=np.float32), total, False, truncated, step_info


def make(name: str = "e1-fleet", max_episode_steps: int | None = None, **overrides) -> FleetGymEnv:
    """Registered fleet env ``name`` with config ``overrides`` (e.g. ``num_robots=8``)
    as a ``gymnasium.Env``. ``auto_reset`` may not be overridden (each robot restarts
    on its own inside the env)."""
    if "auto_reset" in overrides:
        raise ValueError(
            "auto_reset is owned by the fleet adapter (on: each robot restarts inside the "
            "env); do not pass it"
        )
    return FleetGymEnv(_envs.make(name, **overrides), max_episode_steps=max_episode_steps)
