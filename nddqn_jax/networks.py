"""Multi-layer perceptrons as plain pytrees of parameters, and the paper's Q-network.

An MLP is a tuple of `Dense` layers, nothing more: it can be jitted, vmapped over
seeds, averaged by `optax.incremental_update` (soft target updates) and saved by
`nddqn_jax.checkpoint` without any framework. The paper (NDDQN, Table 1) uses a
256-256-128 ReLU network with a linear output of one Q-value per action.

Weight initialisation is variance scaling over fan-in with a truncated normal
(`jax.nn.initializers.variance_scaling(scale, "fan_in", "truncated_normal")`), biases
zero. With the default `variance_scale=1.0` this is LeCun normal, exactly flax's
`nn.Dense` default, so results compare with flax-based peers (purejaxrl, Stoix).
`variance_scale=2.0` gives He normal, which keeps the activations' scale through
deep ReLU stacks (ReLU halves the variance); we keep the peers' default so that a
comparison with them differs in the algorithm, not the initialisation.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import operator
from collections.abc import Callable, Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp

PAPER_HIDDEN_SIZES: tuple[int, ...] = (256, 256, 128)

# Names rather than callables in configs, so configs stay hashable, comparable and
# JSON-friendly (they are stored in checkpoint metadata).
ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {
    "relu": jax.nn.relu,
    "tanh": jnp.tanh,
    "elu": jax.nn.elu,
    "gelu": jax.nn.gelu,
    "silu": jax.nn.silu,
}


class Dense(NamedTuple):
    """One affine layer `y = x @ w + b`."""

    w: jax.Array  # [in, out] f32
    b: jax.Array  # [out] f32


MLPParams = tuple[Dense, ...]


def _check_widths(widths: Sequence[int], what: str) -> tuple[int, ...]:
    if isinstance(widths, int) or not isinstance(widths, Sequence):
        raise ValueError(f"{what} must be a sequence of ints, got {widths!r}")
    checked = []
    for i, width in enumerate(widths):
        # bool is an int subclass; True as a layer width is a bug, not a width of 1.
        if isinstance(width, bool):
            raise ValueError(f"{what}[{i}] must be an int, got {width!r}")
        try:
            width = operator.index(width)
        except TypeError:
            raise ValueError(f"{what}[{i}] must be an int, got {width!r}") from None
        if width < 1:
            raise ValueError(f"{what}[{i}] must be >= 1, got {width}")
        checked.append(width)
    return tuple(checked)


def _check_sizes(sizes: Sequence[int]) -> tuple[int, ...]:
    sizes = _check_widths(sizes, "sizes")
    if len(sizes) < 2:
        raise ValueError(f"sizes must list at least an input and an output size, got {sizes!r}")
    return sizes


def init(key: jax.Array, sizes: Sequence[int], *, variance_scale: float = 1.0) -> MLPParams:
    """Initialise an MLP with layer widths `sizes = (in, hidden..., out)`.

    Args:
      key: PRNG key (raw uint32 [2] or typed).
      sizes: all widths including input and output, e.g. `(O, 256, 256, 128, A)`.
      variance_scale: weight variance is `variance_scale / fan_in`; 1.0 is LeCun
        normal (flax default), 2.0 is He normal.

    Returns:
      `len(sizes) - 1` `Dense` layers; layer i has `w: [sizes[i], sizes[i+1]] f32`
      drawn from a normal truncated at two standard deviations and rescaled so that
      its variance is exactly `variance_scale / sizes[i]`, and `b: [sizes[i+1]] f32`
      zeros.
    """
    sizes = _check_sizes(sizes)
    if not (math.isfinite(variance_scale) and variance_scale > 0):
        raise ValueError(f"variance_scale must be finite and > 0, got {variance_scale}")
    return _init(key, sizes, float(variance_scale))


# Jitted with static sizes: run eagerly, the truncated-normal sampler dispatches (and
# compiles) a dozen small ops per layer shape; one compiled program is much faster.
@functools.partial(jax.jit, static_argnums=(1, 2))
def _init(key: jax.Array, sizes: tuple[int, ...], variance_scale: float) -> MLPParams:
    weight_init = jax.nn.initializers.variance_scaling(
        variance_scale, "fan_in", "truncated_normal", dtype=jnp.float32
    )
    keys = jax.random.split(key, len(sizes) - 1)
    return tuple(
        Dense(
            w=weight_init(layer_key, (fan_in, fan_out)),
            b=jnp.zeros((fan_out,), jnp.float32),
        )
        for layer_key, fan_in, fan_out in zip(keys, sizes[:-1], sizes[1:], strict=True)
    )


def apply(
    params: MLPParams,
    x: jax.Array,
    *,
    activation: Callable[[jax.Array], jax.Array] = jax.nn.relu,
) -> jax.Array:
    """Forward pass: `activation` after every layer but the last, which is linear.

    Args:
      params: layers from `init`.
      x: `[..., in] f32`; any number of leading batch dimensions, including none.
      activation: elementwise nonlinearity (pass by keyword; a different function
        is a different jit trace).

    Returns:
      `[..., out] f32`.
    """
    if not params:
        raise ValueError("params must contain at least one Dense layer")
    in_size = params[0].w.shape[0]
    if x.ndim < 1 or x.shape[-1] != in_size:
        raise ValueError(f"x must have shape [..., {in_size}], got {x.shape}")
    # matmul broadcasts over x's leading dimensions, so no vmap is needed for
    # (), [B] or [E, B] inputs.
    for layer in params[:-1]:
        x = activation(x @ layer.w + layer.b)
    last = params[-1]
    return x @ last.w + last.b


def num_params(params: MLPParams) -> int:
    """Total number of scalar parameters (weights and biases)."""
    return sum(int(leaf.size) for leaf in jax.tree_util.tree_leaves(params))


def q_network_sizes(
    obs_size: int, num_actions: int, hidden: Sequence[int] = PAPER_HIDDEN_SIZES
) -> tuple[int, ...]:
    """Layer widths `(obs_size, *hidden, num_actions)`, validated."""
    return _check_sizes((obs_size, *_check_widths(hidden, "hidden"), num_actions))


@dataclasses.dataclass(frozen=True)
class MLPConfig:
    """Architecture of an MLP between a given input and output size.

    Attributes:
      hidden_sizes: hidden widths; the paper's Q-network is (256, 256, 128). May be
        empty (a linear model).
      activation: a key of `ACTIVATIONS`.
      variance_scale: weight variance scale over fan-in (1.0 LeCun, 2.0 He).
    """

    hidden_sizes: tuple[int, ...] = PAPER_HIDDEN_SIZES
    activation: str = "relu"
    variance_scale: float = 1.0

    def __post_init__(self):
        # Stored as a tuple so configs built from lists (e.g. JSON) stay hashable.
        object.__setattr__(self, "hidden_sizes", _check_widths(self.hidden_sizes, "hidden_sizes"))
        if self.activation not in ACTIVATIONS:
            raise ValueError(
                f"activation must be one of {sorted(ACTIVATIONS)}, got {self.activation!r}"
            )
        scale = self.variance_scale
        if isinstance(scale, bool) or not isinstance(scale, int | float):
            raise ValueError(f"variance_scale must be a number, got {scale!r}")
        if not (math.isfinite(scale) and scale > 0):
            raise ValueError(f"variance_scale must be finite and > 0, got {scale}")


class Network(NamedTuple):
    """A network bound to its sizes: `init_fn(key) -> params`, `apply_fn(params, x) -> y`."""

    init_fn: Callable[[jax.Array], MLPParams]
    apply_fn: Callable[[MLPParams, jax.Array], jax.Array]
    sizes: tuple[int, ...]


def make_mlp(config: MLPConfig, input_size: int, output_size: int) -> Network:
    """Bind `init`/`apply` to `config` and the sizes; both returned functions are pure."""
    sizes = _check_sizes((input_size, *config.hidden_sizes, output_size))
    activation = ACTIVATIONS[config.activation]

    def init_fn(key: jax.Array) -> MLPParams:
        return init(key, sizes, variance_scale=config.variance_scale)

    def apply_fn(params: MLPParams, x: jax.Array) -> jax.Array:
        return apply(params, x, activation=activation)

    return Network(init_fn=init_fn, apply_fn=apply_fn, sizes=sizes)


def make_q_network(
    obs_size: int, num_actions: int, config: MLPConfig | None = None, *, dueling: bool = False
) -> Network:
    """The paper's Q-network by default: `obs [..., O] f32 -> q [..., A] f32`.

    `dueling=True`: the last layer has `1 + A` outputs, a state value `V` and one
    advantage per action, and `Q = V + A - mean(A)` (Wang et al., "Dueling network
    architectures for deep reinforcement learning", ICML 2016, eq. 9). Both heads are
    linear on the shared last hidden layer (the paper gives each stream a hidden layer
    of its own), so the params stay an `MLPParams` and `fold_dueling` turns them into
    the plain MLP that computes the same Q: what changes is how the updates spread,
    since every TD error moves `V`, the value shared by all actions.
    """
    config = config if config is not None else MLPConfig()
    if not dueling:
        return make_mlp(config, obs_size, num_actions)
    mlp = make_mlp(config, obs_size, num_actions + 1)

    def apply_fn(params: MLPParams, x: jax.Array) -> jax.Array:
        return dueling_q(mlp.apply_fn(params, x))

    return Network(init_fn=mlp.init_fn, apply_fn=apply_fn, sizes=mlp.sizes)


def dueling_q(heads):
    """`[..., 1 + A]` heads (value first) -> `[..., A]` Q-values `V + A - mean(A)`."""
    value, advantage = heads[..., :1], heads[..., 1:]
    return value + advantage - advantage.mean(axis=-1, keepdims=True)


def fold_dueling(layers):
    """The plain layers computing the Q-values of a dueling network's `layers`.

    `layers`: `Dense` (or `(w, b)`) layers, jax or numpy, any leading axes (seeds); the
    last one has `1 + A` outputs, value first. `Q = V + A - mean(A)` is linear in the
    last layer's outputs, so it folds into that layer: `w_q = w_A - mean_a(w_A) + w_V`
    column by column and `b_q` likewise. Returns the layers as given, the last one
    `[in, A]`.
    """
    *hidden, (w, b) = layers
    if w.shape[-1] < 2:
        raise ValueError(f"a dueling layer has 1 + A >= 2 outputs, got {w.shape[-1]}")
    w, b = dueling_q(w), dueling_q(b)
    return (*hidden, Dense(w, b) if isinstance(layers[-1], Dense) else (w, b))
