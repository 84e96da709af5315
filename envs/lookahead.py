"""A privileged look-ahead planner: what a policy could achieve on a scene with movers.

`make_lookahead(env, horizon)` returns `act(state) -> action` for one env state. At
every step it tries every sequence of `horizon` actions (`A ** horizon` of them) by
running the env's own `step` from a copy of the true state, so the robot's arcs, the
sub-step collision test and the movers' real motion (positions and velocities, which
no observation shows) are simulated exactly. A sequence that collides scores below
every safe one (among colliding ones, later collisions score higher); a safe one
scores 1 000 per target reached plus its progress, the drop of the geodesic distance to
the current target over the static layout (`planning.scene_distance_field`, one field
per tour target), so the planner goes around boxes rather than into them. The first
action of the best sequence is taken; the others are planned again at the next step.
With ``progress="euclidean"`` the progress is the drop of the straight-line distance to
the state's own current target instead, so the planner works on any task of the MJX
scenes (random goals too) without distance fields: a short-sighted teacher of
avoidance (``nddqn_jax.teacher``) rather than a tour planner.

It is a cap, not a learner: it knows the movers' states and the future. The tour
success it reaches with the paper's actions is what the E2 learners are measured
against, and the collisions it still suffers are (mostly) ones no policy of that
action set could avoid from where it stood. Deterministic steps are needed
(`range_noise_std = 0`); the planner is for the `tour` task of the MJX scenes, whose
targets are known in advance.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np

from envs import planning
from envs.grid_geometry import field_lookup

GOAL_BONUS = 1_000.0  # score per target reached within the horizon
COLLISION_SCORE = -10_000.0  # score of a colliding sequence (plus the steps it survived)


def is_safe_score(score, horizon: int):
    """Whether a `score` of a `horizon`-action sequence is one that never collides."""
    return score > COLLISION_SCORE + horizon


def tour_fields(env, resolution: float = planning.FIELD_RESOLUTION) -> np.ndarray:
    """``[L, NY, NX]`` f32: the static layout's geodesic field to each tour target."""
    layout, radius = env.config.layout, env.config.robot.radius
    targets = np.asarray(layout.tour, dtype=float)
    return planning.scene_distance_fields(layout, targets, radius=radius, resolution=resolution)


def make_lookahead(
    env,
    horizon: int = 3,
    fields: np.ndarray | None = None,
    resolution: float = planning.FIELD_RESOLUTION,
    progress: str = "geodesic",
):
    """`act(state) -> [] i32` for one (unbatched) state of `env` (an MJX scene on its
    `tour` task, or any task with `progress="euclidean"`); vmap it for a batch.
    `fields`: `tour_fields(env)` (computed if None; geodesic progress only).
    `act.first_action_scores(state) -> [A]` gives the best score after each first
    action (which actions still had a collision-free continuation)."""
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    if progress not in ("geodesic", "euclidean"):
        raise ValueError(f"progress must be 'geodesic' or 'euclidean', got {progress!r}")
    if progress == "geodesic" and getattr(env.config, "task", None) != "tour":
        raise ValueError(
            "the look-ahead planner's geodesic progress needs the tour task (its targets "
            "are known); progress='euclidean' works on any task"
        )
    if env.config.robot.range_noise_std > 0:
        raise ValueError("the look-ahead planner needs deterministic steps (range_noise_std = 0)")
    sequences = jnp.asarray(
        list(itertools.product(range(env.action_size), repeat=horizon)), jnp.int32
    )  # [K, H]

    if progress == "euclidean":

        def distance(state) -> jax.Array:
            pose, target = state.info["robot"].pose, state.info["task"].target
            return jnp.linalg.norm(target - pose[:2])

    else:
        fields = jnp.asarray(tour_fields(env, resolution) if fields is None else fields)
        last_leg = fields.shape[0] - 1

        def distance(state) -> jax.Array:
            leg = jnp.minimum(state.info["task"].leg, last_leg)
            return field_lookup(fields, state.info["robot"].pose[:2], resolution, leg)

    def score(state, sequence) -> jax.Array:
        def body(carry, action):
            current, alive, reached, collided, steps = carry
            nxt = env.step(current, action)
            live = alive.astype(jnp.float32)
            reached = reached + live * (nxt.metrics["reward_goal"] > 0).astype(jnp.float32)
            collided = collided | (alive & (nxt.metrics["collision"] > 0))
            steps = steps + alive.astype(jnp.int32)
            keep = alive & (nxt.done == 0)  # an ended episode keeps its last state
            current = jax.tree_util.tree_map(lambda n, c: jnp.where(keep, n, c), nxt, current)
            return (current, keep, reached, collided, steps), None

        init = (
            state,
            jnp.ones((), bool),
            jnp.zeros(()),
            jnp.zeros((), bool),
            jnp.zeros((), jnp.int32),
        )
        (final, _, reached, collided, steps), _ = jax.lax.scan(body, init, sequence)
        progress = distance(state) - distance(final)
        safe = GOAL_BONUS * reached + jnp.where(reached > 0, 0.0, progress)
        return jnp.where(collided, COLLISION_SCORE + steps.astype(jnp.float32), safe)

    def act(state) -> jax.Array:
        scores = jax.vmap(score, in_axes=(None, 0))(state, sequences)
        return sequences[jnp.argmax(scores), 0]

    def first_action_scores(state) -> jax.Array:
        """``[A]`` f32: the best score of the sequences that start with each action
        (a score >= ``COLLISION_SCORE + horizon`` never collides within the horizon)."""
        scores = jax.vmap(score, in_axes=(None, 0))(state, sequences)
        return jnp.max(scores.reshape(env.action_size, -1), axis=1)

    act.first_action_scores = first_action_scores
    return act
