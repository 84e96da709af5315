"""A K-robot env seen by the learners as K single-robot rows: `[E, K, ...] <-> [E K, ...]`.

The agents (`agents/dqn.py`, `agents/ppo.py`) step `num_envs` environments in lock
step through `batched(env)`: `(reset(keys [N]), step(state, action [N]))`, every leaf
of the state with a leading `[N]` axis. For a one-robot env that is `jax.vmap` of its
`reset` and `step`. For a fleet (`envs.mjx.fleet.FleetEnv`: `obs [K, O]`, `action
[K]`, `reward`, `done`, every metric and every `info` leaf with the robot axis first)
`FleetRows(env)` gives the same contract over rows: N = E x K rows, row `e K + k`
being robot `k` of fleet env `e`. Its step unflattens the state and the actions to
`[E, K, ...]`, runs `vmap(env.step)` and flattens the result back, so every row is one
robot with its own observation, reward, episode end, time-out and `last_obs`. The
learner, the n-step accumulator (one window per row, since `done` is per row) and
replay (one robot's transition per row) are unchanged, and one set of parameters acts
for every robot (shared parameters).

A row is a robot, so `num_envs` counts rows (fleet envs times robots) and the
learners' `env_steps` count robot steps.

No import from `envs`: anything with `num_robots` and the brax `Env` contract (with the
robot axis first on every state leaf) works, e.g. the tests' scripted fleets.
"""

from __future__ import annotations

from typing import Any

import jax


def is_fleet(env: Any) -> bool:
    """Whether `env` steps several robots at once (it has `num_robots`)."""
    return hasattr(env, "num_robots")


def flatten_rows(tree: Any) -> Any:
    """Every leaf `[E, K, ...]` -> `[E K, ...]` (row `e K + k` is robot `k` of env `e`)."""
    return jax.tree.map(lambda x: x.reshape((x.shape[0] * x.shape[1], *x.shape[2:])), tree)


def unflatten_rows(tree: Any, num_robots: int) -> Any:
    """`flatten_rows`'s inverse: every leaf `[E K, ...]` -> `[E, K, ...]`."""

    def one(x):
        rows = x.shape[0]
        if rows % num_robots:
            raise ValueError(f"{rows} rows are not a whole number of {num_robots}-robot envs")
        return x.reshape((rows // num_robots, num_robots, *x.shape[1:]))

    return jax.tree.map(one, tree)


class FleetRows:
    """A fleet env as `E x K` single-robot rows (module docstring).

    `reset(keys [N])` starts `N / K` fleet envs (one PRNG key each: the first key of
    each group of K rows) and `step(state, action [N])` steps them; both take and
    return states whose every leaf has the leading `[N]` row axis. `observation_size`
    and `action_size` are one robot's. Any other attribute is the fleet env's.
    """

    def __init__(self, env: Any):
        if not is_fleet(env):
            raise ValueError(f"FleetRows needs a fleet env (with num_robots), got {env!r}")
        self.env = env
        self.num_robots = int(env.num_robots)
        self._reset = jax.vmap(env.reset)
        self._step = jax.vmap(env.step)

    def __getattr__(self, name: str) -> Any:
        # Only reached for names this class does not define: the env's introspection
        # (observation_size, action_size, check_gamma, config, ...).
        if name == "env":  # not set yet (copy, unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.env, name)

    def num_fleets(self, num_rows: int) -> int:
        """Fleet envs for `num_rows` rows; ValueError unless K divides it."""
        if num_rows < 1 or num_rows % self.num_robots:
            raise ValueError(
                f"a fleet of {self.num_robots} robots needs num_envs (rows: envs x robots) "
                f"to be a positive multiple of {self.num_robots}, got {num_rows}"
            )
        return num_rows // self.num_robots

    def reset(self, keys: jax.Array):
        """`keys [N]` (raw or typed PRNG keys) -> the state of `N / K` fresh fleet envs
        as `N` rows."""
        self.num_fleets(keys.shape[0])
        return flatten_rows(self._reset(keys[:: self.num_robots]))

    def step(self, state, action: jax.Array):
        """`state` and `action [N]` as rows -> the next state as rows."""
        fleet_state = unflatten_rows(state, self.num_robots)
        fleet_action = unflatten_rows(action, self.num_robots)
        return flatten_rows(self._step(fleet_state, fleet_action))


def batched(env: Any, num_envs: int):
    """`(reset, step)` of `num_envs` envs in lock step, over a leading env axis: a
    fleet's `FleetRows` rows (`num_envs` rows; ValueError unless K divides it), or
    `jax.vmap` of a one-robot env's own `reset` and `step`."""
    if is_fleet(env):
        rows = env if isinstance(env, FleetRows) else FleetRows(env)
        rows.num_fleets(num_envs)
        return rows.reset, rows.step
    return jax.vmap(env.reset), jax.vmap(env.step)
