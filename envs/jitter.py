"""Start jitter: a `reset_fn` that starts an env from its first pose moved and turned at random."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def jittered_reset(env, radius: float, max_angle: float):
    """`reset_fn(key)` for `make_evaluate`: the env's first pose, moved by up to `radius`
    metres (uniform over the disc) and turned by up to `max_angle` radians; None for
    envs that cannot start at a given pose (only the MJX scenes have `reset_at(pose)`)."""
    if not hasattr(env, "reset_at") or "pose" not in env.reset_at.__code__.co_varnames:
        return None

    def reset(key):
        key, offset_key = jax.random.split(key)
        start = env.reset(key).info["robot"].pose
        r_key, phi_key, theta_key = jax.random.split(offset_key, 3)
        r = radius * jnp.sqrt(jax.random.uniform(r_key))
        phi = jax.random.uniform(phi_key, minval=-jnp.pi, maxval=jnp.pi)
        turn = jax.random.uniform(theta_key, minval=-max_angle, maxval=max_angle)
        offset = jnp.stack([r * jnp.cos(phi), r * jnp.sin(phi), turn]).astype(start.dtype)
        return env.reset_at(key, pose=start + offset)

    return reset
