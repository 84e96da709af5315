"""The reward of one step: its config (``RewardConfig``, the presets) and its terms.

``r = collision + goal + safety + progress + shaping`` (``RewardParts``), computed by
``reward_parts`` from per-step flags and distances; ``RewardConfig``'s docstring gives
the default and why, docs/reward.md the whole story. Everything here is a pure function
of arrays and knows nothing about the robot's motion or the world's geometry: the
robot's step (``envs/robot.py`` ``finish_step``) supplies whether it collided, reached
the target, was safe before and after, and its distances to the target, and a scene
that switches targets fixes the shaping term with ``robot.continue_after_waypoint``.
This is the one place to change the reward.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from envs.validation import check, is_number

DISTANCES = ("geodesic", "euclidean")


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    """The reward of one step: ``r = collision + goal + safety + progress + shaping``.

    Attributes:
      collision: paid on the step that collides (the episode ends).
      goal: paid on the step that reaches a target (the last one ends the episode).
      safe_to_safe, safe_to_unsafe, unsafe_to_safe, unsafe_to_unsafe: the safe-distance
        term of the paper's eq. (19) for the transition S/NS -> S/NS (S: the robot's
        surface is at least ``RobotConfig.safe_distance`` from every obstacle).
      progress_gain: ``c`` of the undiscounted progress term ``c * (d_prev - d)`` (the
        previous default's; 0 turns it off).
      shaping_gain: ``k`` of the potential ``Φ(s) = -k d(s)``; the shaping term is
        ``F = shaping_gamma * Φ(s') - Φ(s)`` with ``Φ = 0`` at terminal states
        (collision, the final target). 0 turns it off.
      shaping_gamma: the discount ``γ`` of ``F``. It must be the learner's own
        discount (the agents' ``make_train`` refuses another one); pass it with
        ``envs.make(name, shaping_gamma=agent_gamma)``.
      distance: the distance ``d`` to the current target used by both terms:
        ``"geodesic"`` (the length of the shortest path around the obstacles, inflated
        by the robot radius, from a distance field computed when the env is built; grid
        maps only) or ``"euclidean"`` (a straight line; what the MJX scenes use).

    The default, and why:

    - ``goal = +100``, ``collision = -100``, as in the paper.
    - No step is paid for being safe: ``S -> S = 0``, ``NS -> S = 0``, ``NS -> NS = 0``,
      ``S -> NS = -1``. The paper's ``+5`` per safe step makes idling safely forever
      worth ``5 / (1 - γ) = 100`` at ``γ = 0.95``, as much as the goal, and its
      ``NS -> S = +10`` pays ``+5`` net for every trip in and out of the unsafe band:
      both are loopholes, and DQN and PPO learned to circle. Entering the band costs
      ``-1``, not the paper's ``-5``, because at ``γ = 0.95`` the goal is worth little
      from the start of a long map: the planner's path on grid30 takes 51 steps, so
      the goal is worth ``100 γ^50 ≈ 7.7`` there, and that path enters the band 6
      times (discounted sum 2.6). At ``-5`` an entry, idling somewhere safe forever
      (0) would beat going to the target; at ``-1`` the target is worth 5.1 more. No
      penalty per step spent in the band, for the same reason (15 of that path's
      steps are in it, discounted sum 5.4; the grid's 1 m corridors are all unsafe).
    - Potential-based shaping, ``Φ(s) = -k d(s)`` with ``k = 2`` per metre and
      ``γ`` the learner's (0.95 by default, as ``DQNConfig`` and ``PPOConfig``).
      Shaping ``γ Φ(s') - Φ(s)`` leaves the optimal policy unchanged (Ng, Harada &
      Russell, "Policy invariance under reward transformations: theory and
      application to reward shaping", ICML 1999): its discounted sum over any
      episode telescopes to ``γ^T Φ(s_T) - Φ(s_0)``. Every episode that ends (goal or
      collision, ``Φ = 0`` there) gets exactly ``-Φ(s_0) = k d(s_0)`` from it, and no
      policy gets more, so it cannot be farmed: a closed loop of ``T`` steps gets
      ``(γ^T - 1) Φ(s_0) = (1 - γ^T) k d(s_0)``, less than that. ``Φ = 0`` at
      terminal states is what makes the sum independent of how the episode ends
      (Grześ, "Reward shaping in episodic reinforcement learning", AAMAS 2017); on a
      time-out ``Φ(s')`` is used as usual, the learner bootstraps from ``s'``. At a
      tour's waypoint switch ``Φ(s')`` is the new target's (the state the learner
      goes on from), so the next step is an ordinary one. Per step, a straight step
      at the target earns ``2 k γ 0.8 ≈ 3.0`` more than one away from it. ``k = 2``
      keeps ``k d`` below ``|collision|`` on the built-in maps (grid30's farthest
      geodesic distance is 43 m), so a collision, which pays back ``-Φ(s) = k d``,
      still costs at least 14. Note that idling pays ``(1 - γ) k d > 0`` a step from
      the shaping (the potential's discounting; it sums to ``k d``, no more than any
      other policy gets), so undiscounted episode returns are no longer a measure of
      success: a time-out far from the target logs a large positive return.
    - ``distance = "geodesic"``: on the grid maps the straight line points through
      walls; the shortest path around them does not, so the potential leads along a
      path the robot can drive instead of into a wall between it and the target
      (what the choice changes: docs/reward.md, "What it does, measured").
    - Known limit: being policy-invariant, the shaping cannot make the target worth
      more than the task does, ``100 γ^T`` from ``T`` steps away (7.7 on grid30 at
      ``γ = 0.95``); the previous default's safe-step and progress bonuses did. An
      agent that has never reached a far target is not pulled towards it, which is
      why the grid experiments train from random starts (docs/reward.md, "Why the
      grid maps train from random starts").

    Presets (``envs.make(name, reward=...)``, ``REWARD_PRESETS``): ``"shaped"`` is
    this default, ``"paper"`` the paper's eq. (19)-(20) as printed, ``"progress"``
    the previous default (the paper's terms plus ``5 (d_prev - d)``, Euclidean), kept
    to reproduce older results.
    """

    collision: float = -100.0
    goal: float = 100.0
    safe_to_safe: float = 0.0
    safe_to_unsafe: float = -1.0
    unsafe_to_safe: float = 0.0
    unsafe_to_unsafe: float = 0.0
    progress_gain: float = 0.0
    shaping_gain: float = 2.0
    shaping_gamma: float = 0.95
    distance: str = "geodesic"

    def __post_init__(self):
        for field in dataclasses.fields(self):
            if field.name == "distance":
                continue
            value = getattr(self, field.name)
            check(
                is_number(value),
                f"reward term {field.name} must be a finite number, got {value!r}",
            )
        check(
            isinstance(self.distance, str) and self.distance in DISTANCES,
            f"distance must be one of {DISTANCES}, got {self.distance!r}",
        )
        check(
            0.0 < self.shaping_gamma <= 1.0,
            f"shaping_gamma must be in (0, 1] (the learner's discount), got {self.shaping_gamma}",
        )
        check(
            self.shaping_gain >= 0.0,
            f"shaping_gain must be >= 0 (the potential -gain * d pulls towards the target), "
            f"got {self.shaping_gain}",
        )

    @property
    def shaped(self) -> bool:
        """Whether the potential-based shaping term is on (its γ then matters)."""
        return self.shaping_gain != 0.0

    @property
    def uses_distance(self) -> bool:
        """Whether any term reads the distance to the target."""
        return self.shaping_gain != 0.0 or self.progress_gain != 0.0

    @classmethod
    def paper(cls) -> RewardConfig:
        """The paper's values: eq. (19)-(20); NS->NS (left out by the paper) is 0.

        The text says "the closer the agent is to the target, the higher the reward"
        but gives no coefficient and eq. (20) has no such term, so no progress or
        shaping term.
        """
        return cls(
            safe_to_safe=5.0,
            safe_to_unsafe=-5.0,
            unsafe_to_safe=10.0,
            unsafe_to_unsafe=0.0,
            progress_gain=0.0,
            shaping_gain=0.0,
            distance="euclidean",
        )

    @classmethod
    def progress(cls) -> RewardConfig:
        """The previous default: the paper's terms plus ``5 (d_prev - d)``, Euclidean.

        Kept to reproduce older results. Its ``+5`` per safe step makes circling
        safely forever worth as much as the goal at ``γ = 0.95``, and the progress
        term is not discounted (so not policy-invariant); prefer the default.
        """
        return dataclasses.replace(cls.paper(), progress_gain=5.0)

    @classmethod
    def from_preset(cls, name: str, default: RewardConfig | None = None) -> RewardConfig:
        """The config of a preset name (``REWARD_PRESETS``); ValueError listing them.

        ``default``: the env's own default reward, which ``"shaped"`` means when given
        (the MJX scenes' default is this preset with the Euclidean distance)."""
        if name == "shaped":
            return cls() if default is None else default
        if name == "paper":
            return cls.paper()
        if name == "progress":
            return cls.progress()
        raise ValueError(f"unknown reward preset {name!r}; choose from {list(REWARD_PRESETS)}")


# Preset names of ``RewardConfig.from_preset`` (``envs.make(name, reward=...)``).
REWARD_PRESETS = ("shaped", "paper", "progress")


def check_learner_gamma(reward: RewardConfig, gamma: float) -> None:
    """ValueError when shaping is on and its ``γ`` is not the learner's ``gamma``.

    Potential-based shaping keeps the optimal policy only with the learner's own
    discount: with ``F = γ_env Φ(s') - Φ(s)`` the learner's discounted sum is
    ``-Φ(s_0) + (γ_env - γ_agent) Σ_t γ_agent^(t-1) Φ(s_t)``, and the second part
    depends on the path (with ``γ_env < γ_agent`` and ``Φ <= 0``, staying far from the
    target pays).
    """
    if reward.shaped and not math.isclose(reward.shaping_gamma, gamma, rel_tol=0, abs_tol=1e-12):
        raise ValueError(
            f"the env's reward shaping uses shaping_gamma={reward.shaping_gamma} but the "
            f"agent's gamma is {gamma}: potential-based shaping is policy-invariant only "
            f"with the learner's discount; build the env with "
            f"envs.make(name, shaping_gamma={gamma})"
        )


class RewardParts(NamedTuple):
    """The reward terms of one step, each ``[...]`` f32 (``RewardConfig``)."""

    collision: jax.Array
    goal: jax.Array
    safety: jax.Array
    progress: jax.Array
    shaping: jax.Array

    def total(self) -> jax.Array:
        return self.collision + self.goal + self.safety + self.progress + self.shaping


def safety_reward(reward: RewardConfig, safe_tm1: jax.Array, safe_t: jax.Array) -> jax.Array:
    """Eq. (19) plus the NS->NS case: ``[...]`` bool, ``[...]`` bool -> ``[...]`` f32."""
    from_safe = jnp.where(safe_t, reward.safe_to_safe, reward.safe_to_unsafe)
    from_unsafe = jnp.where(safe_t, reward.unsafe_to_safe, reward.unsafe_to_unsafe)
    return jnp.where(safe_tm1, from_safe, from_unsafe).astype(jnp.float32)


def potential(reward: RewardConfig, distance: jax.Array) -> jax.Array:
    """``Φ = -shaping_gain * d`` of a non-terminal state at ``distance`` ``[...]`` f32."""
    return (-reward.shaping_gain * distance).astype(jnp.float32)


def shaping_reward(
    reward: RewardConfig, distance_tm1: jax.Array, distance_t: jax.Array, terminal: jax.Array
) -> jax.Array:
    """``F = γ Φ(s') - Φ(s)``, with ``Φ(s') = 0`` where ``terminal``. ``[...]`` f32.

    ``distance_tm1``/``distance_t``: distances of ``s``/``s'`` to *their* targets (at a
    waypoint switch, ``s'``'s is the new target's).
    """
    phi_t = jnp.where(terminal, 0.0, potential(reward, distance_t))
    return (reward.shaping_gamma * phi_t - potential(reward, distance_tm1)).astype(jnp.float32)


def reward_parts(
    reward: RewardConfig,
    *,
    collided: jax.Array,
    reached: jax.Array,
    safe_tm1: jax.Array,
    safe_t: jax.Array,
    distance_tm1: jax.Array,
    distance_t: jax.Array,
) -> RewardParts:
    """All terms of one step. Flags ``[...]`` bool, distances ``[...]`` f32 (metres).

    ``collided`` and ``reached`` are exclusive by construction in ``robot_step``; both
    end the episode here (``Φ(s') = 0``). A scene whose target is only a waypoint
    fixes the shaping term with ``continue_after_waypoint``.
    """
    zero = jnp.zeros_like(distance_t, dtype=jnp.float32)
    return RewardParts(
        collision=jnp.where(collided, reward.collision, zero),
        goal=jnp.where(reached, reward.goal, zero),
        safety=safety_reward(reward, safe_tm1, safe_t),
        progress=(reward.progress_gain * (distance_tm1 - distance_t)).astype(jnp.float32),
        shaping=shaping_reward(reward, distance_tm1, distance_t, collided | reached),
    )
