"""Seeds over devices: the seed keys, the map over a seed axis, sharding, host copies.

Seed k of a run started with `seed=s` uses `PRNGKey(s + k)`, so it equals a single-seed
run with `seed=s + k`. The seed axis is sharded over `jax.devices()` when the number of
seeds is a multiple of the device count; otherwise the run uses the default device. With
several processes (`nddqn_jax.runtime.init_distributed`) `jax.devices()` lists every
process's devices and each process holds only its own seeds' shards; `to_host` gathers
them to all, `from_main_process` sends process 0's result to the others.
"""

from __future__ import annotations

import functools
import pickle
import warnings
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils


def seed_keys(seed: int, num_seeds: int) -> jax.Array:
    """[S, 2] u32: seed k uses PRNGKey(seed + k)."""
    return jnp.stack([jax.random.PRNGKey(seed + k) for k in range(num_seeds)])


SEED_MAPS = ("loop", "vmap")


def over_seeds(fn: Callable, num_seeds: int, how: str | None = None) -> Callable:
    """`fn` mapped over a leading seed axis, each seed computed as if it ran alone.

    - One seed: `fn` unbatched between a squeeze and an expand of the axis. With a seed
      axis of size 1, vmap turns every matmul into a batched dot with batch size 1,
      which XLA's CPU backend runs slower than the plain matmul (BENCHMARKS.md,
      "Profiling the learner, and what was tried").
    - Several seeds on the CPU: `lax.map`, a loop over the seeds inside the one compiled
      call, for the same reason: vmap makes the learner's matmuls batched dots, and a
      CPU core gains nothing from batching seeds (`experiments.bench train --seed-map
      loop,vmap`; BENCHMARKS.md, "Several seeds: a loop over seeds against vmap").
    - Several seeds on an accelerator: `jax.vmap`, which runs them in parallel.

    `how` ("loop" or "vmap") forces one of the two for several seeds (the benchmark
    compares them); None picks by backend as above.
    """
    if how is not None and how not in SEED_MAPS:
        raise ValueError(f"how must be one of {SEED_MAPS} or None, got {how!r}")
    if num_seeds == 1:

        def single(*args):
            out = fn(*jax.tree.map(lambda x: x[0], args))
            return jax.tree.map(lambda x: jnp.expand_dims(x, 0), out)

        return single
    if how is None:
        how = "loop" if jax.default_backend() == "cpu" else "vmap"
    if how == "loop":
        return lambda *args: jax.lax.map(lambda each: fn(*each), args)
    return jax.vmap(fn)


# XLA compile options of the training programs (`jit_over_seeds`) on the CPU backend.
# Copy insertion with region analysis: without it, XLA copies loop-carried buffers at
# the top of every gradient update before reading them (six of the eight online
# parameter leaves and the 87 463-float sum tree of a 50 000-slot replay), with it they
# are updated in place, which makes the learner and E1's training chunks faster on the
# CPU (`experiments.bench learner`; BENCHMARKS.md, "The learner at its ceiling"). Buffers
# only, so every value is the same (tests/test_train.py).
CPU_COMPILER_OPTIONS = {"xla_cpu_copy_insertion_use_region_analysis": True}


@functools.cache
def compiler_options() -> dict[str, Any]:
    """`CPU_COMPILER_OPTIONS` on the CPU backend, if this jaxlib accepts them (a probe
    compilation, once per process); else {} (other backends, or options unknown)."""
    if jax.default_backend() != "cpu":
        return {}
    try:
        jax.jit(lambda x: x + 1).lower(np.float32(0)).compile(CPU_COMPILER_OPTIONS)
    except Exception as err:  # an option this jaxlib does not know
        message = f"XLA refused {CPU_COMPILER_OPTIONS} ({err}); compiling without them"
        warnings.warn(message, stacklevel=2)
        return {}
    return dict(CPU_COMPILER_OPTIONS)


def jit_over_seeds(
    fn: Callable, num_seeds: int, shardings=None, donate: bool = False, how: str | None = None
):
    """`jax.jit(over_seeds(fn, num_seeds))` for one argument, the stacked state, with
    the training programs' `compiler_options()`.

    `shardings` (from `seed_shardings`; None: one device) splits the seed axis over the
    devices; then each device maps over its own seeds (`jax.shard_map`), because a
    `lax.map` over a sharded axis would gather every seed onto every device. Every
    output keeps the seed axis, sharded the same way. `donate`: donate the state.
    """
    donate_argnums = (0,) if donate else ()
    options = compiler_options()
    if shardings is None:
        return jax.jit(
            over_seeds(fn, num_seeds, how), donate_argnums=donate_argnums, compiler_options=options
        )
    sharding = jax.tree_util.tree_leaves(shardings)[0]
    mesh = sharding.mesh
    local = over_seeds(fn, num_seeds // mesh.size, how)
    spec = jax.sharding.PartitionSpec("d")
    # check_vma=False: the scans inside `fn` carry values that do not vary over "d"
    # next to ones that do, which the check would refuse; every seed is independent.
    mapped = jax.shard_map(local, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False)
    # No in_shardings: XLA may hand back a zero-size leaf (E1's empty mover arrays)
    # replicated rather than split, and a fixed input sharding would then refuse the
    # next chunk's state; shard_map lays every input out by `spec` itself.
    return jax.jit(mapped, donate_argnums=donate_argnums, compiler_options=options)


def seed_shardings(state_shape, num_seeds: int):
    """Per-leaf shardings of the stacked state: the seed axis over all devices.

    None (one device, no sharding) when there is one device or the seed count is
    not a multiple of the device count (an error with several processes, whose
    devices cannot be used otherwise). Seeds are the unit of parallelism: sharding
    the env axis of a single seed is slower than one device on the CPU, because the
    learner, not the env, dominates and the replay add gathers across devices
    (`experiments.bench train`).
    """
    devices = jax.devices()
    if jax.process_count() > 1 and num_seeds % len(devices) != 0:
        raise ValueError(
            f"num_seeds must be a multiple of the {len(devices)} devices of the "
            f"{jax.process_count()} processes, got {num_seeds}"
        )
    if len(devices) == 1:
        return None
    if num_seeds == 1:  # nothing to split: one seed always runs on one device
        return None
    if num_seeds % len(devices) != 0:
        warnings.warn(
            f"{num_seeds} seed(s) do not split over {len(devices)} devices; training on one "
            f"device (use a multiple of {len(devices)} seeds to use them all)",
            stacklevel=2,
        )
        return None
    mesh = jax.sharding.Mesh(np.array(devices), ("d",))
    by_seed = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("d"))
    return jax.tree_util.tree_map(lambda _: by_seed, state_shape)


def make_replicate_fn():
    """A jitted identity whose outputs are whole on every device of every process."""
    mesh = jax.sharding.Mesh(np.array(jax.devices()), ("d",))
    whole = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    return jax.jit(lambda tree: tree, out_shardings=whole)


def to_host(tree, replicate_fn=None):
    """Numpy copies of a pytree of device arrays, on every process.

    One process: `jax.device_get`. Several: `replicate_fn` all-gathers the shards
    across processes (a collective: every process must call it at the same point).
    """
    if replicate_fn is None:
        return jax.device_get(tree)
    whole = replicate_fn(tree)
    return jax.tree_util.tree_map(lambda x: np.asarray(x.addressable_data(0)), whole)


def from_host(tree, shardings):
    """Global arrays from host numpy copies held by every process (its own shards only)."""
    return jax.tree_util.tree_map(
        lambda x, sharding: jax.make_array_from_callback(x.shape, sharding, lambda i: x[i]),
        tree,
        shardings,
    )


def from_main_process(fn: Callable[[], Any]) -> Any:
    """`fn()` run on process 0 only; its result, or its exception, on every process.

    The result goes to the other processes as pickled bytes (these are our own
    processes, and pickling keeps every array bit-exact); a collective.
    """
    if jax.process_count() == 1:
        return fn()
    data = None
    if jax.process_index() == 0:
        try:
            outcome = (True, fn())
        except Exception as err:  # re-raised on every process below
            outcome = (False, err)
        data = np.frombuffer(pickle.dumps(outcome), np.uint8)
    size = multihost_utils.broadcast_one_to_all(np.int32(0 if data is None else data.size))
    if data is None:
        data = np.zeros(int(size), np.uint8)
    data = multihost_utils.broadcast_one_to_all(data)
    ok, value = pickle.loads(np.asarray(data).tobytes())
    if not ok:
        raise value
    return value
