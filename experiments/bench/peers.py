"""The PyTorch peers of the training bench: stable-baselines3 DQN and Tianshou's DQN.

`python -m experiments.bench train --peers sb3,tianshou` compares our NDDQN with
them on our own envs, driven through the gymnasium adapter (`envs/gym.py`), with the
paper's Q-network (MLP 256-256-128, ReLU) and our experiment defaults
(`experiments/common.py:agent_config`) translated into each library's options:

- **sb3**: stable-baselines3's `DQN` (torch on CPU): n-step returns (`n_steps`), soft
  target update `tau` every env step, our batch, buffer size, γ, learning rate and
  ε-schedule. It has neither double Q-learning nor prioritised replay, so it is the
  nearest *plain* DQN. It always clips the gradient norm; with our `max_grad_norm=None`
  the bound is infinite (no clipping).
- **tianshou**: Tianshou 2.0's `DQN` algorithm with `is_double=True`, a
  `PrioritizedVectorReplayBuffer` (α, β annealed as ours) and `n_step_return_horizon`:
  the nearest PyTorch NDDQN. Tianshou only has hard target updates; ours, a soft update
  with τ every step, is matched by a hard copy every `round(1 / τ)` updates (the
  target's memory has the same time constant).

Each peer is driven one env step at a time; after `learning_starts` env steps each
step is followed by `gradient_steps` updates every `train_freq` steps (1 and 1 for the
throughput comparison). `torch.set_num_threads(torch_threads)`.

Episode outcomes come from the env's own `success` metric at the episode's last step
(`OutcomeLog`), so the moving success rate over the last 100 episodes is the same
statistic as our `nddqn_jax.train` logs.

Everything that needs torch is imported inside the functions: importing this module
(and the bench) works without the `peers` extra; `require()` says what to install.
"""

from __future__ import annotations

import collections
import dataclasses
import importlib.util
import math
import time
from collections.abc import Callable
from typing import Any

import gymnasium

PEERS = ("sb3", "tianshou")
INSTALL_HINT = 'pip install -e ".[peers]"'
_MODULES = {"sb3": ("torch", "stable_baselines3"), "tianshou": ("torch", "tianshou")}


class PeersMissing(RuntimeError):
    """Raised when a requested peer library is not installed."""


def parse_peers(text: str) -> tuple[str, ...]:
    """`"sb3,tianshou"` -> `("sb3", "tianshou")`; ValueError on an unknown name."""
    names = tuple(name.strip() for name in text.split(",") if name.strip())
    if not names:
        raise ValueError(f"--peers must name at least one of {', '.join(PEERS)}, got {text!r}")
    unknown = [name for name in names if name not in PEERS]
    if unknown:
        raise ValueError(f"unknown peer(s) {unknown}; choose from {', '.join(PEERS)}")
    return names


def require(names: tuple[str, ...]) -> None:
    """Raise PeersMissing (one line, with the install command) if a peer is not installed."""
    missing = sorted(
        {module for name in names for module in _MODULES[name] if not _installed(module)}
    )
    if missing:
        raise PeersMissing(
            f"the peer benchmark needs {', '.join(missing)}: install the extra with {INSTALL_HINT}"
        )


def _installed(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


@dataclasses.dataclass(frozen=True)
class PeerSettings:
    """One agent's hyperparameters, in our units (from a `DQNConfig` by `from_config`).

    `epsilon_decay_steps`, `beta_steps` and `learning_starts` count env steps;
    `train_freq` env steps between update rounds of `gradient_steps` updates.
    """

    hidden_sizes: tuple[int, ...] = (256, 256, 128)
    batch_size: int = 64
    capacity: int = 50_000
    gamma: float = 0.95
    learning_rate: float = 5e-4
    n_step: int = 3
    tau: float = 0.001
    max_grad_norm: float | None = None
    alpha: float = 0.6
    beta_start: float = 0.4
    beta_final: float = 1.0
    beta_steps: int = 200_000
    priority_eps: float = 1e-6
    epsilon_start: float = 1.0
    epsilon_end: float = 0.05
    epsilon_decay_steps: int = 50_000
    learning_starts: int = 500
    train_freq: int = 1
    gradient_steps: int = 1
    torch_threads: int = 2

    def __post_init__(self):
        for name in ("batch_size", "capacity", "n_step", "train_freq", "gradient_steps"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be an int >= 1, got {value!r}")
        if not 0 < self.tau <= 1:
            raise ValueError(f"tau must be in (0, 1], got {self.tau}")

    @property
    def hard_target_interval(self) -> int:
        """Updates between hard target copies with the soft update's time constant."""
        return max(1, round(1 / self.tau))

    def epsilon(self, env_steps: int) -> float:
        """Linear ε from `epsilon_start` to `epsilon_end` over `epsilon_decay_steps`."""
        frac = min(1.0, env_steps / max(1, self.epsilon_decay_steps))
        return self.epsilon_start + frac * (self.epsilon_end - self.epsilon_start)

    def beta(self, env_steps: int) -> float:
        """Linear PER β from `beta_start` to `beta_final` over `beta_steps`."""
        frac = min(1.0, env_steps / max(1, self.beta_steps))
        return self.beta_start + frac * (self.beta_final - self.beta_start)


def settings_from_config(config, **overrides) -> PeerSettings:
    """The `PeerSettings` of one of our `DQNConfig`s (plus `overrides`)."""
    fields = {
        "hidden_sizes": tuple(config.hidden_sizes),
        "batch_size": config.batch_size,
        "capacity": config.capacity,
        "gamma": config.gamma,
        "learning_rate": config.learning_rate,
        "n_step": config.n_step,
        "tau": config.tau,
        "max_grad_norm": config.max_grad_norm,
        "alpha": config.alpha,
        "beta_start": config.beta0,
        "beta_final": config.beta_final,
        "beta_steps": config.beta_steps,
        "priority_eps": config.priority_eps,
        "epsilon_start": config.epsilon_start,
        "epsilon_end": config.epsilon_end,
        "epsilon_decay_steps": config.epsilon_decay_steps,
        "learning_starts": config.learning_starts,
    }
    return PeerSettings(**{**fields, **overrides})


class OutcomeLog(gymnasium.Wrapper):
    """Records each finished episode's success (the env's `success` metric) and step count.

    `outcomes` is a list of `(env_steps_so_far, success)`; `env_steps` counts every step.
    """

    def __init__(self, env: gymnasium.Env):
        super().__init__(env)
        self.outcomes: list[tuple[int, bool]] = []
        self.env_steps = 0

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.env_steps += 1
        if terminated or truncated:
            self.outcomes.append((self.env_steps, bool(info.get("success", 0.0) > 0)))
        return obs, reward, terminated, truncated, info


def make_env(env_name: str, overrides: dict[str, Any] | None = None) -> OutcomeLog:
    """Our registered env `env_name` through the gymnasium adapter, outcomes recorded."""
    from envs import gym as envs_gym

    return OutcomeLog(envs_gym.make(env_name, **(overrides or {})))


class _Clock:
    """The host-side stop rule and timeline shared by both peers' training loops.

    Called after every env step with the step count; returns True to stop. Records the
    wall-clock (and `count_updates()`) at the `marks` step counts, and the first step
    and time at which the moving success rate over the last `window` episodes is
    >= `threshold` (window full).
    """

    def __init__(
        self,
        env: OutcomeLog,
        *,
        total_steps: int,
        marks: tuple[int, ...] = (),
        threshold: float | None = None,
        window: int = 100,
        time_cap_s: float | None = None,
        count_updates: Callable[[], int] | None = None,
    ):
        self.env = env
        self.count_updates = count_updates
        self.mark_updates: dict[int, int] = {}
        self.total_steps = total_steps
        self.marks = set(marks)
        self.mark_times: dict[int, float] = {}
        self.threshold = threshold
        self.recent: collections.deque[bool] = collections.deque(maxlen=window)
        self.seen = 0
        self.time_cap_s = time_cap_s
        self.start = time.perf_counter()
        self.reached: dict[str, Any] | None = None
        self.capped = False

    def __call__(self, env_steps: int) -> bool:
        now = time.perf_counter()
        if env_steps in self.marks:
            self.mark_times[env_steps] = now
            if self.count_updates is not None:
                self.mark_updates[env_steps] = self.count_updates()
        outcomes = self.env.outcomes
        while self.seen < len(outcomes):
            self.recent.append(outcomes[self.seen][1])
            self.seen += 1
            if (
                self.threshold is not None
                and self.reached is None
                and len(self.recent) == self.recent.maxlen
                and sum(self.recent) / len(self.recent) >= self.threshold
            ):
                self.reached = {
                    "env_steps": env_steps,
                    "episodes": self.seen,
                    "wall_s": now - self.start,
                }
        if self.reached is not None:
            return True
        if self.time_cap_s is not None and now - self.start >= self.time_cap_s:
            self.capped = True
            return True
        return env_steps >= self.total_steps


# ---------------------------------------------------------------------------
# The peers
# ---------------------------------------------------------------------------


class Peer:
    """A built peer: `network` (the torch Q-network), `train(clock)`, `num_updates`."""

    name = ""

    def __init__(self, env: OutcomeLog, settings: PeerSettings, seed: int):
        self.env = env
        self.settings = settings
        self.seed = seed

    @property
    def network(self):
        raise NotImplementedError

    @property
    def num_updates(self) -> int:
        raise NotImplementedError

    def train(self, clock: _Clock) -> int:
        """Train until `clock(env_steps)` says stop; returns the env steps taken."""
        raise NotImplementedError


def _set_threads(settings: PeerSettings) -> None:
    import torch

    torch.set_num_threads(settings.torch_threads)


class SB3Peer(Peer):
    """stable-baselines3 DQN (module docstring for the mapping of our settings)."""

    name = "sb3"

    def __init__(self, env: OutcomeLog, settings: PeerSettings, seed: int, budget: int):
        super().__init__(env, settings, seed)
        import torch
        from stable_baselines3 import DQN

        _set_threads(settings)
        self.model = DQN(
            "MlpPolicy",
            env,
            learning_rate=settings.learning_rate,
            buffer_size=settings.capacity,
            learning_starts=settings.learning_starts,
            batch_size=settings.batch_size,
            tau=settings.tau,
            gamma=settings.gamma,
            train_freq=settings.train_freq,
            gradient_steps=settings.gradient_steps,
            n_steps=settings.n_step,
            target_update_interval=1,
            # SB3's schedule is a fraction of the `learn` budget.
            exploration_fraction=min(1.0, settings.epsilon_decay_steps / budget),
            exploration_initial_eps=settings.epsilon_start,
            exploration_final_eps=settings.epsilon_end,
            max_grad_norm=(math.inf if settings.max_grad_norm is None else settings.max_grad_norm),
            policy_kwargs={
                "net_arch": list(settings.hidden_sizes),
                "activation_fn": torch.nn.ReLU,
            },
            seed=seed,
            device="cpu",
            verbose=0,
        )
        self.budget = budget

    @property
    def network(self):
        return self.model.q_net.q_net

    @property
    def num_updates(self) -> int:
        return int(self.model._n_updates)

    def train(self, clock: _Clock) -> int:
        from stable_baselines3.common.callbacks import BaseCallback

        class _Stop(BaseCallback):
            def _on_step(self) -> bool:
                return not clock(self.num_timesteps)

        clock.start = time.perf_counter()
        self.model.learn(total_timesteps=self.budget, callback=_Stop(), progress_bar=False)
        return int(self.model.num_timesteps)


class TianshouPeer(Peer):
    """Tianshou 2.0 DQN, double Q + prioritised replay + n-step (module docstring)."""

    name = "tianshou"

    def __init__(self, env: OutcomeLog, settings: PeerSettings, seed: int):
        super().__init__(env, settings, seed)
        import numpy as np
        import torch
        from tianshou.algorithm import DQN
        from tianshou.algorithm.modelfree.dqn import DiscreteQLearningPolicy
        from tianshou.algorithm.optim import AdamOptimizerFactory
        from tianshou.data import Collector, PrioritizedVectorReplayBuffer
        from tianshou.env import DummyVectorEnv
        from tianshou.utils.net.common import Net

        _set_threads(settings)
        torch.manual_seed(seed)
        np.random.seed(seed)
        self.env.reset(seed=seed)
        self.env.action_space.seed(seed)
        obs_shape = env.observation_space.shape
        net = Net(
            state_shape=obs_shape,
            action_shape=env.action_space.n,
            hidden_sizes=list(settings.hidden_sizes),
            activation=torch.nn.ReLU,
        )
        self.policy = DiscreteQLearningPolicy(
            model=net,
            action_space=env.action_space,
            observation_space=env.observation_space,
            eps_training=settings.epsilon_start,
            eps_inference=0.0,
        )
        self.algorithm = DQN(
            policy=self.policy,
            optim=AdamOptimizerFactory(lr=settings.learning_rate),
            gamma=settings.gamma,
            n_step_return_horizon=settings.n_step,
            target_update_freq=settings.hard_target_interval,
            is_double=True,
        )
        self.buffer = PrioritizedVectorReplayBuffer(
            settings.capacity, 1, alpha=settings.alpha, beta=settings.beta_start
        )
        # One env in this process (what Collector would wrap a bare env in anyway).
        self.collector = Collector(
            self.algorithm,
            DummyVectorEnv([lambda: env]),
            self.buffer,
            exploration_noise=True,
            raise_on_nan_in_buffer=False,
        )
        self._net = net
        self._updates = 0

    @property
    def network(self):
        return self._net

    @property
    def num_updates(self) -> int:
        return self._updates

    def train(self, clock: _Clock) -> int:
        from tianshou.utils.torch_utils import policy_within_training_step

        settings = self.settings
        self.collector.reset(reset_buffer=True, gym_reset_kwargs={"seed": self.seed})
        env_steps = 0
        clock.start = time.perf_counter()
        with policy_within_training_step(self.policy):
            while True:
                self.policy.set_eps_training(settings.epsilon(env_steps))
                self.collector.collect(n_step=1)
                env_steps += 1
                if env_steps >= settings.learning_starts and env_steps % settings.train_freq == 0:
                    self.buffer.set_beta(settings.beta(env_steps))
                    for _ in range(settings.gradient_steps):
                        self.algorithm.update(sample_size=settings.batch_size, buffer=self.buffer)
                        self._updates += 1
                if clock(env_steps):
                    return env_steps


def make_peer(
    name: str, env_name: str, settings: PeerSettings, *, seed: int = 0, budget: int = 10**7,
    env_overrides: dict[str, Any] | None = None,
) -> Peer:  # fmt: skip
    """Build peer `name` ("sb3" or "tianshou") on `env_name`; `budget` caps its env steps."""
    require((name,))
    env = make_env(env_name, env_overrides)
    if name == "sb3":
        return SB3Peer(env, settings, seed, budget)
    if name == "tianshou":
        return TianshouPeer(env, settings, seed)
    raise ValueError(f"unknown peer {name!r}; choose from {', '.join(PEERS)}")


def count_params(module) -> int:
    """Scalar parameters of a torch module."""
    return sum(int(p.numel()) for p in module.parameters())


def linear_shapes(module) -> list[tuple[int, int]]:
    """`(in, out)` of each `torch.nn.Linear` in order."""
    import torch

    return [
        (layer.in_features, layer.out_features)
        for layer in module.modules()
        if isinstance(layer, torch.nn.Linear)
    ]


# ---------------------------------------------------------------------------
# The two measurements
# ---------------------------------------------------------------------------


def throughput(
    name: str,
    env_name: str,
    settings: PeerSettings,
    *,
    steps: int,
    repeats: int,
    seed: int = 0,
    env_overrides: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Env-steps/s and updates/s of one peer, `repeats` segments of `steps` env steps.

    The segments follow a warm-up of `learning_starts + steps` env steps (so every
    timed step also trains) within the same training run.
    """
    warmup = settings.learning_starts + steps
    marks = tuple(warmup + k * steps for k in range(repeats + 1))
    total = marks[-1]
    peer = make_peer(name, env_name, settings, seed=seed, budget=total, env_overrides=env_overrides)
    clock = _Clock(peer.env, total_steps=total, marks=marks, count_updates=lambda: peer.num_updates)
    peer.train(clock)
    seconds = [
        clock.mark_times[b] - clock.mark_times[a]
        for a, b in zip(marks[:-1], marks[1:], strict=True)
    ]
    counts = [
        clock.mark_updates[b] - clock.mark_updates[a]
        for a, b in zip(marks[:-1], marks[1:], strict=True)
    ]
    return summarise(seconds, steps, counts) | {
        "peer": name,
        "env": env_name,
        "steps_per_repeat": steps,
        "train_freq": settings.train_freq,
        "gradient_steps": settings.gradient_steps,
    }


def summarise(seconds: list[float], steps: int, updates: list[int]) -> dict[str, Any]:
    """Median and spread of env-steps/s and updates/s over timed segments."""
    import statistics

    env_rates = sorted(steps / s for s in seconds)
    update_rates = sorted(u / s for u, s in zip(updates, seconds, strict=True))
    return {
        "repeats": len(seconds),
        "segment_s": seconds,
        "segment_updates": list(updates),
        "env_steps_per_s": statistics.median(env_rates),
        "env_steps_per_s_min": env_rates[0],
        "env_steps_per_s_max": env_rates[-1],
        "updates_per_s": statistics.median(update_rates),
        "updates_per_s_min": update_rates[0],
        "updates_per_s_max": update_rates[-1],
    }


def time_to_threshold(
    name: str,
    env_name: str,
    settings: PeerSettings,
    *,
    threshold: float,
    time_cap_s: float,
    budget: int,
    seed: int = 0,
    env_overrides: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Wall-clock (and env steps) until the moving success rate reaches `threshold`.

    Training stops at the threshold, after `time_cap_s` seconds or `budget` env steps.
    `reached` is None when it stopped for another reason.
    """
    peer = make_peer(
        name, env_name, settings, seed=seed, budget=budget, env_overrides=env_overrides
    )
    clock = _Clock(peer.env, total_steps=budget, threshold=threshold, time_cap_s=time_cap_s)
    env_steps = peer.train(clock)
    wall_s = time.perf_counter() - clock.start
    recent = list(clock.recent)
    return {
        "peer": name,
        "env": env_name,
        "seed": seed,
        "threshold": threshold,
        "time_cap_s": time_cap_s,
        "reached": clock.reached,
        "stopped_by": "threshold" if clock.reached else ("cap" if clock.capped else "budget"),
        "env_steps": env_steps,
        "num_updates": peer.num_updates,
        "episodes": len(peer.env.outcomes),
        "final_moving_success": sum(recent) / len(recent) if recent else None,
        "wall_s": wall_s,
        "train_freq": settings.train_freq,
        "gradient_steps": settings.gradient_steps,
    }
