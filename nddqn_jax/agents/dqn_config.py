"""The DQN family's hyper-parameters: `DQNConfig`, its presets, and which fields a sweep may trace.

`DQNConfig` holds every switch, size, schedule end-point and step count of
`nddqn_jax.agents.dqn.make_train` and validates them on construction; `preset(name)`
builds the paper's named configurations (`nddqn_jax.presets.PRESETS`) with field
overrides on top. `TRACEABLE_FIELDS` and `traced_values` say which fields a sweep
(`nddqn_jax.sweep`) reads from the training state instead of compiling them in, and
the float32 values it reads. The config lives apart from the agent so that the
learner's set-up reads as one program and the config can be built and checked
without it.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

import numpy as np

from envs import validation as v
from nddqn_jax import networks
from nddqn_jax.presets import PRESETS, SWITCH_NAMES


@dataclasses.dataclass(frozen=True)
class DQNConfig:
    """Hyper-parameters of the DQN family; defaults are NDDQN (docs/training.md).

    Step counts (`epsilon_decay_steps`, `beta_steps`, `learning_starts`,
    `learning_rate_decay_steps`) are in environment steps summed over all envs of one
    seed.

    `learning_rate_end` (None: a constant rate) anneals Adam's rate linearly from
    `learning_rate` to it over `learning_rate_decay_steps`, then holds it.

    `dueling` gives the Q-network dueling heads (`networks.make_q_network`): a state
    value and one advantage per action on the last hidden layer.

    The `teacher_*` fields add the privileged teacher (`nddqn_jax.teacher`): with
    `teacher_weight > 0`, each iteration labels the `teacher_envs` most threatened envs
    with the look-ahead planner over `teacher_horizon` actions, keeps the labels in a
    ring of `teacher_capacity`, and every gradient update adds `teacher_weight` times
    DQfD's margin loss (margin `teacher_margin`) over `teacher_batch` of them. 0 (the
    default) leaves the learner's program exactly as without these fields.

    The `shield_*` fields put the sensor-only tracking safety layer into training
    (`nddqn_jax.shield_training`, speed cap `shield_speed`, computed for the
    `shield_envs` most threatened envs per iteration): `shield_act` executes its
    choice where it blocks the proposed action, `shield_penalty` (<= 0, with
    `shield_act`) is added to the reward of such a step, and `shield_weight > 0` adds
    DQfD's margin loss on its choices where they differ from the greedy action (in the
    teacher's ring: `teacher_margin`, `teacher_batch`, `teacher_capacity`; not with the
    teacher). All off (the default) leaves the program exactly as without them.
    """

    double: bool = True
    prioritized: bool = True
    n_step: int = 3
    hidden_sizes: tuple[int, ...] = networks.PAPER_HIDDEN_SIZES
    dueling: bool = False
    learning_rate: float = 5e-4
    learning_rate_end: float | None = None
    learning_rate_decay_steps: int = 1_000_000
    max_grad_norm: float | None = None
    loss: Literal["mse", "huber"] = "mse"
    huber_delta: float = 1.0
    batch_size: int = 64
    gamma: float = 0.95
    tau: float = 0.001
    capacity: int = 50_000
    alpha: float = 0.6
    beta0: float = 0.4
    beta_final: float = 1.0
    beta_steps: int = 200_000
    priority_eps: float = 1e-6
    epsilon_start: float = 1.0
    epsilon_end: float = 0.05
    epsilon_decay_steps: int = 50_000
    num_envs: int = 16
    updates_per_iteration: int = 4
    learning_starts: int = 1_000
    iterations_per_chunk: int = 250
    teacher_weight: float = 0.0
    teacher_envs: int = 4
    teacher_horizon: int = 2
    teacher_margin: float = 5.0
    teacher_batch: int = 32
    teacher_capacity: int = 100_000
    shield_act: bool = False
    shield_penalty: float = 0.0
    shield_weight: float = 0.0
    shield_speed: float = 0.4
    shield_envs: int = 16

    def __post_init__(self):
        v.hidden_sizes_tuple(self)
        networks.MLPConfig(hidden_sizes=self.hidden_sizes)  # validates the widths
        for name in ("double", "prioritized", "dueling"):
            v.boolean(self, name)
        for name in ("n_step", "batch_size", "capacity", "num_envs", "iterations_per_chunk"):
            v.int_at_least(self, name, 1)
        for name in ("beta_steps", "epsilon_decay_steps", "updates_per_iteration"):
            v.int_at_least(self, name, 0)
        v.int_at_least(self, "learning_starts", 0)
        v.positive(self, "learning_rate")
        v.positive(self, "learning_rate_end", allow_none=True)
        v.int_at_least(self, "learning_rate_decay_steps", 1)
        v.positive(self, "max_grad_norm", allow_none=True)
        v.positive(self, "huber_delta")
        # Zero-priority items are never sampled, so the offset must be positive.
        v.positive(self, "priority_eps")
        v.one_of(self, "loss", ("mse", "huber"))
        v.unit_interval(self, "gamma", low_open=True)
        v.unit_interval(self, "tau", low_open=True)
        for name in ("alpha", "beta0", "beta_final", "epsilon_start", "epsilon_end"):
            v.unit_interval(self, name)
        v.check(
            self.batch_size <= self.capacity,
            f"batch_size ({self.batch_size}) must be <= capacity ({self.capacity})",
        )
        v.check(
            self.num_envs <= self.capacity,
            f"num_envs ({self.num_envs}) must be <= capacity ({self.capacity})",
        )
        self._check_teacher()
        self._check_shield()

    def _check_teacher(self) -> None:
        v.check(
            v.is_number(self.teacher_weight) and self.teacher_weight >= 0,
            f"teacher_weight must be a number >= 0, got {self.teacher_weight!r}",
        )
        v.check(
            v.is_number(self.teacher_margin) and self.teacher_margin >= 0,
            f"teacher_margin must be a number >= 0, got {self.teacher_margin!r}",
        )
        for name in ("teacher_envs", "teacher_horizon", "teacher_batch", "teacher_capacity"):
            v.int_at_least(self, name, 1)
        v.check(
            self.teacher_weight == 0 or self.teacher_envs <= self.num_envs,
            f"teacher_envs ({self.teacher_envs}) must be <= num_envs ({self.num_envs})",
        )
        v.check(
            self.teacher_batch <= self.teacher_capacity,
            f"teacher_batch ({self.teacher_batch}) must be <= teacher_capacity "
            f"({self.teacher_capacity})",
        )

    def _check_shield(self) -> None:
        v.boolean(self, "shield_act")
        v.non_negative(self, "shield_weight")
        v.non_negative(self, "shield_speed")
        v.int_at_least(self, "shield_envs", 1)
        v.check(
            v.is_number(self.shield_penalty) and self.shield_penalty <= 0,
            f"shield_penalty must be a number <= 0, got {self.shield_penalty!r}",
        )
        v.check(
            self.shield_penalty == 0 or self.shield_act,
            "shield_penalty punishes the layer's replacements: it needs shield_act",
        )
        v.check(
            self.shield_weight == 0 or self.teacher_weight == 0,
            "shield_weight and teacher_weight share one label ring: use one of them",
        )
        v.check(
            not self.shielded or self.shield_envs <= self.num_envs,
            f"shield_envs ({self.shield_envs}) must be <= num_envs ({self.num_envs})",
        )

    @property
    def shielded(self) -> bool:
        """Whether the safety layer runs inside training (`shield_act` or labels)."""
        return self.shield_act or self.shield_weight > 0

    @property
    def learning_rate_decay_updates(self) -> int:
        """`learning_rate_decay_steps` as gradient updates (Adam counts updates)."""
        iterations = max(1, self.learning_rate_decay_steps // self.num_envs)
        return max(1, iterations * max(self.updates_per_iteration, 1))

    @property
    def steps_per_chunk(self) -> int:
        """Env steps of one `train_chunk` call, summed over envs."""
        return self.num_envs * self.iterations_per_chunk

    @property
    def algorithm(self) -> str:
        """The preset name these switches correspond to, or "custom"."""
        switches = (self.double, self.prioritized, self.n_step > 1)
        return SWITCH_NAMES.get(switches, "custom")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def preset(name: str, **overrides: Any) -> DQNConfig:
    """`DQNConfig` of a named preset, with field overrides on top."""
    if name not in PRESETS:
        raise ValueError(f"unknown DQN preset {name!r}; choose one of {sorted(PRESETS)}")
    fields = {f.name for f in dataclasses.fields(DQNConfig)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(f"unknown DQNConfig field(s) {unknown}; valid fields: {sorted(fields)}")
    return DQNConfig(**{**PRESETS[name], **overrides})


# The fields `make_train(config, env, traced=...)` reads from the training state instead
# of compiling them in as constants, so that one compiled call trains several values of
# them (`nddqn_jax.sweep`). Every other field is a switch, a shape or a step count.
TRACEABLE_FIELDS = (
    "learning_rate",
    "gamma",
    "tau",
    "epsilon_start",
    "epsilon_end",
    "alpha",
    "beta0",
    "beta_final",
    "max_grad_norm",
)


def traced_values(config: DQNConfig, fields) -> dict[str, np.float32]:
    """{name: f32} of `config` that `make_train(..., traced=fields)` reads from the state.

    Derived constants (1 - tau, the schedules' spans) are computed here in float64 and
    rounded to float32 once, as Python constants are in the untraced program, so that a
    traced value computes the same numbers as the constant would.
    """
    fields = set(fields)
    unknown = sorted(fields - set(TRACEABLE_FIELDS))
    if unknown:
        raise ValueError(f"cannot trace {unknown}; traceable fields: {', '.join(TRACEABLE_FIELDS)}")
    values: dict[str, float] = {}
    for name in ("learning_rate", "gamma", "alpha"):
        if name in fields:
            values[name] = getattr(config, name)
    if "tau" in fields:
        values.update(tau=config.tau, one_minus_tau=1.0 - config.tau)
    if fields & {"epsilon_start", "epsilon_end"}:
        values.update(
            epsilon_span=config.epsilon_start - config.epsilon_end, epsilon_end=config.epsilon_end
        )
    if fields & {"beta0", "beta_final"}:
        values.update(beta_span=config.beta0 - config.beta_final, beta_final=config.beta_final)
    if "max_grad_norm" in fields:
        if config.max_grad_norm is None:
            raise ValueError("a traced max_grad_norm needs a number, not None")
        values["max_grad_norm"] = config.max_grad_norm
    return {name: np.float32(value) for name, value in values.items()}
