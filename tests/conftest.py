"""Test-wide JAX set-up: persistent compilation cache, strict dtype promotion, and
XLA's backend optimisations off.

The suite's programs are many, small and run briefly, so most of its time went to
compiling them. `JAX_DISABLE_MOST_OPTIMIZATIONS` skips XLA's expensive backend (LLVM)
passes: the same HLO runs, compiled faster and executed a little slower. It is set in
the environment before JAX is imported, so the runs a test starts in a subprocess (the
CLIs, two-process training, notebooks) compile the same way as the test itself.
"""

from __future__ import annotations

import os

os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")
OPTIMISATIONS_OFF = os.environ["JAX_DISABLE_MOST_OPTIMIZATIONS"] == "1"

import jax  # noqa: E402
import pytest  # noqa: E402

from nddqn_jax.runtime import enable_compilation_cache  # noqa: E402

enable_compilation_cache()
jax.config.update("jax_numpy_dtype_promotion", "strict")
# Also when a plugin imported JAX before this file set the variable.
jax.config.update("jax_disable_most_optimizations", OPTIMISATIONS_OFF)


@pytest.fixture
def full_optimisation():
    """XLA's full optimisation for one test, as a user's run compiles: for the claims
    that hold bit for bit only between programs compiled that way."""
    jax.config.update("jax_disable_most_optimizations", False)
    yield
    jax.config.update("jax_disable_most_optimizations", OPTIMISATIONS_OFF)


class TraceCounter:
    """Wraps a function so that each trace (not each call) bumps `count`."""

    def __init__(self, fn):
        self.fn = fn
        self.count = 0

    def __call__(self, *args, **kwargs):
        self.count += 1  # Python side effect: runs only while tracing under jit.
        return self.fn(*args, **kwargs)


@pytest.fixture
def trace_counter():
    """`jitted, counter = trace_counter(fn, **jit_kwargs)`; `counter.count` = traces."""

    def make(fn, **jit_kwargs):
        counter = TraceCounter(fn)
        return jax.jit(counter, **jit_kwargs), counter

    return make
