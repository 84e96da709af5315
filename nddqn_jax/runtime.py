"""Process-level JAX set-up: compilation cache, host device count, multi-process runs.

These touch global JAX state, so only entry points (experiments, the test conftest)
call them, never library code.
"""

from __future__ import annotations

import os
from pathlib import Path

CACHE_ENV_VAR = "NDDQN_JAX_CACHE_DIR"
CACHE_MIN_COMPILE_S = 0.1  # compilations at least this long go into the persistent cache
COORDINATOR_ENV_VAR = "NDDQN_COORDINATOR"
NUM_PROCESSES_ENV_VAR = "NDDQN_NUM_PROCESSES"
PROCESS_ID_ENV_VAR = "NDDQN_PROCESS_ID"


def default_cache_dir() -> Path:
    """`$NDDQN_JAX_CACHE_DIR`, else `$XDG_CACHE_HOME/nddqn-jax/jax`, else `~/.cache/...`."""
    override = os.environ.get(CACHE_ENV_VAR)
    if override is not None:
        return Path(override).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "nddqn-jax" / "jax"


def enable_compilation_cache(cache_dir: str | os.PathLike | None = None) -> Path | None:
    """Turn on JAX's persistent compilation cache; returns the directory used.

    Setting `NDDQN_JAX_CACHE_DIR` to an empty string disables the cache (returns None).
    Compilations taking longer than `CACHE_MIN_COMPILE_S` are cached: every jitted
    training, evaluation or environment step, and the few small programs each run
    compiles again otherwise (an MJX scene's start ranges, 0.2-0.3 s each, are built
    for every env), while the tiny eager kernels (about 0.01 s each, as fast to
    compile as to read back) stay out of the cache.
    """
    import jax

    path = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    if str(path) in ("", "."):
        return None
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", CACHE_MIN_COMPILE_S)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path


def set_host_device_count(count: int | None = None) -> int:
    """Expose `count` XLA CPU devices (default: the number of cores) before JAX starts.

    XLA runs one computation on about one core; sharding a batch over as many host
    devices as cores puts every core to work (BENCHMARKS.md, "Scaling"). Must run before
    the first JAX computation; raises RuntimeError otherwise.
    """
    if count is None:
        count = os.cpu_count() or 1
    if count < 1:
        raise ValueError(f"host device count must be >= 1, got {count}")
    import sys

    if "jax" in sys.modules:
        import jax

        # Backends initialise lazily; if they already exist the flag has no effect.
        from jax._src import xla_bridge

        if xla_bridge.backends_are_initialized():
            have = jax.local_device_count()
            if have != count and jax.default_backend() == "cpu":
                raise RuntimeError(
                    f"JAX already started with {have} CPU devices; call "
                    "set_host_device_count before any JAX computation"
                )
            return have
    flags = os.environ.get("XLA_FLAGS", "")
    flags = " ".join(
        f for f in flags.split() if not f.startswith("--xla_force_host_platform_device_count")
    )
    os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={count}".strip()
    return count


def init_distributed(
    coordinator: str | None = None,
    num_processes: int | None = None,
    process_id: int | None = None,
    *,
    timeout_s: int = 300,
) -> bool:
    """Join a multi-process JAX run (one process per host); returns whether it did.

    Each argument left None is read from `$NDDQN_COORDINATOR` (`HOST:PORT` of process
    0, which runs the coordinator), `$NDDQN_NUM_PROCESSES` and `$NDDQN_PROCESS_ID`.
    With no coordinator and at most one process this does nothing (returns False).
    `coordinator="auto"` lets `jax.distributed.initialize` detect SLURM, Open MPI or
    a TPU pod from the launcher's environment. On CPU, cross-process collectives use
    gloo. Must run before the first JAX computation; raises RuntimeError otherwise.
    """
    coordinator = coordinator or os.environ.get(COORDINATOR_ENV_VAR) or None
    num_processes = _int_setting("num_processes", num_processes, NUM_PROCESSES_ENV_VAR)
    process_id = _int_setting("process_id", process_id, PROCESS_ID_ENV_VAR)
    if coordinator is None:
        if num_processes is not None and num_processes > 1:
            raise ValueError(f"{num_processes} processes need a coordinator HOST:PORT")
        return False
    if coordinator != "auto":
        host, _, port = coordinator.rpartition(":")
        if not host or not port.isdigit():
            raise ValueError(f"coordinator must be HOST:PORT or 'auto', got {coordinator!r}")
        if num_processes is None or process_id is None:
            raise ValueError("a coordinator needs both num_processes and process_id")
    if num_processes is not None and num_processes < 1:
        raise ValueError(f"num_processes must be >= 1, got {num_processes}")
    if process_id is not None and (
        process_id < 0 or (num_processes is not None and process_id >= num_processes)
    ):
        raise ValueError(f"process_id must be in [0, {num_processes}), got {process_id}")
    import jax
    from jax._src import xla_bridge

    if xla_bridge.backends_are_initialized():
        raise RuntimeError("JAX already started; call init_distributed before any JAX computation")
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(
        coordinator_address=None if coordinator == "auto" else coordinator,
        num_processes=num_processes,
        process_id=process_id,
        initialization_timeout=timeout_s,
    )
    return True


def _int_setting(name: str, value: int | None, env_var: str) -> int | None:
    """`value`, else the integer in `$env_var`, else None; a one-line error if not an int."""
    if value is None:
        text = os.environ.get(env_var, "").strip()
        if not text:
            return None
        try:
            return int(text)
        except ValueError:
            raise ValueError(f"${env_var} must be an int, got {text!r}") from None
    if not isinstance(value, int) or isinstance(value, bool):
        raise ValueError(f"{name} must be an int, got {value!r}")
    return value


def is_main_process() -> bool:
    """True in a single-process run and in process 0 of a multi-process one.

    Only the main process writes files (logs, checkpoints, reports).
    """
    import jax

    return jax.process_index() == 0
