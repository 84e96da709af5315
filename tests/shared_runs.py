"""What the export, replay and TensorBoard tests share, made once per test session.

- `quick_grid_run`: `python -m experiments.grid --quick --tensorboard` in-process
  (about 6 s), made the first time a test asks for it; every later test reads the
  same run directory and must not change its files (adding files, e.g. a policy, is
  fine).
- `shared_env(name)`: one `envs.make(name)` (an MJX scene takes seconds to build).
"""

from __future__ import annotations

from pathlib import Path

import jax

_RUNS: dict[str, Path] = {}
_ENVS: dict[str, object] = {}


def shared_env(name: str):
    """`envs.make(name)`, built once per session; callers must not change it."""
    if name not in _ENVS:
        import envs

        _ENVS[name] = envs.make(name)
    return _ENVS[name]


def quick_grid_run(tmp_path_factory) -> Path:
    """The run directory of a `--quick --tensorboard` NDDQN run on grid10 (seed 0)."""
    if "grid" not in _RUNS:
        from experiments import grid

        out = tmp_path_factory.mktemp("quick-grid") / "run"
        argv = ["--quick", "--no-progress", "--tensorboard", "--out", str(out),
                "--devices", str(jax.local_device_count())]  # fmt: skip
        code = grid.cli(argv)
        assert code == 0, f"the quick grid run failed with exit code {code}"
        _RUNS["grid"] = out
    return _RUNS["grid"]
