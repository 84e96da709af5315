"""PPO's hyper-parameters: `PPOConfig`, validated on construction, and why each default is.

Kept apart from the agent (`nddqn_jax.agents.ppo.make_train`) so that a config can be
built, checked and read back from a checkpoint's metadata without the learner, and so
that the defaults' reasons stand in one place.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

from envs import validation as v
from nddqn_jax import networks


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """Hyper-parameters of PPO; validated on construction.

    Defaults, and why:

    * `gamma = 0.95`: the DQN family's discount (paper Table 1) and the envs' default
      `shaping_gamma`, so a default agent and a default env agree; a shaped reward
      must use the learner's own discount, which `make_train` checks
      (`env.check_gamma`; docs/reward.md). The experiments train PPO at 0.99
      (`experiments.agent_options.agent_config` says why) and build the env with it.
    * `gae_lambda = 0.95`, `clip_eps = 0.2`, `vf_coef = 0.5`, `ent_coef = 0.01`,
      `learning_rate = 3e-4`, `max_grad_norm = 0.5`, `update_epochs = 4`,
      `num_minibatches = 4`, `rollout_length = 128`: the common PPO settings (PPO
      paper's Atari table, and the usual open implementations).
    * `value_clip_eps = 0.2`: the value loss is clipped around the rollout's value
      (in scaled-return units); `None` gives the plain squared error.
    * `reward_scale = 0.01`: rewards are multiplied by this before GAE and the
      losses (logged returns stay unscaled). The env pays +-100 at the end of an
      episode, so unscaled value targets are of order 100; their squared error would
      dominate the global gradient norm and, under `max_grad_norm`, shrink the
      policy's gradient to almost nothing. At 0.01 the targets are of order 1.
    * `hidden_sizes = (256, 256, 128)` with `tanh`: the paper's widths, so both
      agents have the same capacity per network; tanh is PPO's usual activation.
    * `num_envs = 16`, `iterations_per_chunk = 2`: 4096 env steps per chunk, about
      the DQN family's 16 x 250.
    * `policy_head_scale = 0.01`: the actor's last layer starts 100x smaller, so the
      first policy is nearly uniform and exploration does not start from an
      arbitrary preference; `normalize_advantages` standardises each minibatch's
      advantages (their scale then follows no reward unit).
    * `lr_schedule = "constant"`; "linear" anneals from `learning_rate` to 0 over
      `lr_decay_steps` env steps (set it to the run's budget).

    Step counts are in environment steps summed over all envs of one seed.
    """

    hidden_sizes: tuple[int, ...] = networks.PAPER_HIDDEN_SIZES
    activation: str = "tanh"
    policy_head_scale: float = 0.01
    learning_rate: float = 3e-4
    lr_schedule: Literal["constant", "linear"] = "constant"
    lr_decay_steps: int = 0
    max_grad_norm: float | None = 0.5
    gamma: float = 0.95
    gae_lambda: float = 0.95
    clip_eps: float = 0.2
    value_clip_eps: float | None = 0.2
    vf_coef: float = 0.5
    ent_coef: float = 0.01
    normalize_advantages: bool = True
    reward_scale: float = 0.01
    rollout_length: int = 128
    update_epochs: int = 4
    num_minibatches: int = 4
    num_envs: int = 16
    iterations_per_chunk: int = 2

    def __post_init__(self):
        v.hidden_sizes_tuple(self)
        v.check(
            isinstance(self.activation, str), f"activation must be a name, got {self.activation!r}"
        )
        networks.MLPConfig(hidden_sizes=self.hidden_sizes, activation=self.activation)
        for name in (
            "rollout_length",
            "update_epochs",
            "num_minibatches",
            "num_envs",
            "iterations_per_chunk",
        ):
            v.int_at_least(self, name, 1)
        v.int_at_least(self, "lr_decay_steps", 0)
        for name in ("learning_rate", "clip_eps", "reward_scale", "policy_head_scale"):
            v.positive(self, name)
        for name in ("max_grad_norm", "value_clip_eps"):
            v.positive(self, name, allow_none=True)
        for name in ("vf_coef", "ent_coef"):
            v.non_negative(self, name)
        for name in ("gamma", "gae_lambda"):
            v.unit_interval(self, name)
        v.boolean(self, "normalize_advantages")
        v.one_of(self, "lr_schedule", ("constant", "linear"))
        v.check(
            self.lr_schedule != "linear" or self.lr_decay_steps >= 1,
            "lr_schedule='linear' needs lr_decay_steps >= 1 (env steps to anneal over), "
            f"got {self.lr_decay_steps}",
        )
        batch = self.num_envs * self.rollout_length
        v.check(
            batch % self.num_minibatches == 0,
            f"num_envs * rollout_length ({batch}) must be divisible by num_minibatches "
            f"({self.num_minibatches})",
        )
        v.check(
            not self.normalize_advantages or batch // self.num_minibatches >= 2,
            f"advantage normalisation needs minibatches of >= 2 samples, got "
            f"{batch // self.num_minibatches}",
        )

    @property
    def algorithm(self) -> str:
        return "ppo"

    @property
    def minibatch_size(self) -> int:
        return self.num_envs * self.rollout_length // self.num_minibatches

    @property
    def steps_per_iteration(self) -> int:
        """Env steps collected per rollout, summed over envs."""
        return self.num_envs * self.rollout_length

    @property
    def steps_per_chunk(self) -> int:
        """Env steps of one `train_chunk`, summed over envs."""
        return self.steps_per_iteration * self.iterations_per_chunk

    @property
    def updates_per_iteration(self) -> int:
        """Gradient updates after each rollout."""
        return self.update_epochs * self.num_minibatches

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields (tuples as lists), so that a dict read back from a
        checkpoint's JSON metadata compares equal; `PPOConfig(**d)` rebuilds it."""
        fields = dataclasses.asdict(self)
        fields["hidden_sizes"] = list(self.hidden_sizes)
        return fields
