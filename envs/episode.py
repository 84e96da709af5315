"""The env-contract side of ``reset`` and ``step``, shared by the grid maps and the MJX scenes.

Once a scene has moved the robot (``robot.robot_step`` or its own transition) and
settled its task, what brax's ``State`` gets is the same for every scene
(docs/env-contract.md):

- ``state.metrics`` (``step_metrics``, ``zero_metrics`` at a reset): the reward's
  parts and the outcome flags of the step, f32;
- ``state.info`` (``episode_info``): the robot's state, the carried PRNG key,
  ``truncation`` (1.0 on a time-out without termination), and the step's own
  episode's last observation, pose and path metrics (``last_obs``, ``last_pose``,
  ``path``: with auto-reset, ``obs`` and ``robot`` already belong to the next
  episode), plus the scene's own entries.

The auto-reset select itself is ``robot.where_done`` over the robot state, the
observation and the scene's entries together.
"""

from __future__ import annotations

from functools import cached_property
from typing import Any

import jax
import jax.numpy as jnp
from brax.envs.base import Env

from envs.reward import RewardParts, check_learner_gamma


class RobotEnv(Env):
    """The brax ``Env`` members the grid maps and the MJX scenes share: the observation
    size (from one traced reset), the action count of the robot's action table and the
    shaped reward's discount check. Subclasses set ``self.config`` (with ``robot`` and
    ``reward``) and ``backend``."""

    @property
    def observation_size(self) -> int:
        return self._observation_size

    @cached_property
    def _observation_size(self) -> int:
        return int(jax.eval_shape(self.reset, jax.random.key(0)).obs.shape[-1])

    @property
    def action_size(self) -> int:
        return self.config.robot.num_actions

    def check_gamma(self, gamma: float) -> None:
        """ValueError when the reward is shaped with another discount than the learner's
        ``gamma`` (the agents' ``make_train`` calls this)."""
        check_learner_gamma(self.config.reward, gamma)


# The keys of ``state.metrics`` every scene reports; a scene may add its own after them.
METRIC_NAMES = (
    "reward_collision",
    "reward_goal",
    "reward_safety",
    "reward_progress",
    "reward_shaping",
    "success",
    "collision",
    "timeout",
)


def zero_metrics(names: tuple[str, ...] = METRIC_NAMES) -> dict[str, jax.Array]:
    """``state.metrics`` after a reset: ``[]`` f32 zeros under ``names``."""
    zero = jnp.zeros((), jnp.float32)
    return {name: zero for name in names}


def step_metrics(
    parts: RewardParts,
    *,
    success: jax.Array,
    collision: jax.Array,
    timeout: jax.Array,
    **more: jax.Array,
) -> dict[str, jax.Array]:
    """``state.metrics`` of one step: the reward ``parts`` (``[]`` f32), then the ``[]``
    bool flags ``success``, ``collision``, ``timeout`` and a scene's ``more`` as 0/1 f32,
    in ``METRIC_NAMES`` order."""
    flags = {"success": success, "collision": collision, "timeout": timeout, **more}
    return {
        "reward_collision": parts.collision,
        "reward_goal": parts.goal,
        "reward_safety": parts.safety,
        "reward_progress": parts.progress,
        "reward_shaping": parts.shaping,
        **{name: flag.astype(jnp.float32) for name, flag in flags.items()},
    }


def episode_info(
    info: dict[str, Any],
    *,
    robot,
    key: jax.Array,
    truncated: jax.Array,
    last_obs: jax.Array,
    last_pose: jax.Array,
    path,
    **entries,
) -> dict[str, Any]:
    """``state.info`` after a reset (``info = {}``) or a step (the incoming info).

    Starts from ``info`` so that keys added by wrappers (brax's ``EpisodeWrapper``:
    ``steps``, ...) survive. ``robot``: the ``RobotState`` the next step starts from;
    ``key``: the carried PRNG key; ``truncated``: ``[]`` bool or f32, stored as
    ``truncation`` f32; ``last_obs`` ``[O]``, ``last_pose`` ``[3]``, ``path``
    (``PathMetrics``): of the step's own episode; ``entries``: the scene's own
    (the grid's ``map``, the MJX scenes' ``task``, ``movers``, ``legs``, ...).
    """
    return {
        **info,
        "robot": robot,
        "key": key,
        "truncation": jnp.asarray(truncated).astype(jnp.float32),
        "last_obs": last_obs,
        "last_pose": last_pose,
        "path": path,
        **entries,
    }
